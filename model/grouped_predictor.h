// Spatially gated routing predictor (section "Spatially Gated Routing Predictor", DESIGN 5.4):
// `depth` grouped DiT blocks over the tokens of z_t. Each block: (i) global AdaLN from a_gc
// around LN+SA and LN+MLP; (ii) per-group cross-attention as one batched attention over the N
// groups, each stream attending only to its own group; (iii) per-group shift/scale of that
// output; (iv) spatial gate weighting before the sum into the stream. The output projection is
// zero-initialised: prediction = renorm(z_t + Delta), the identity at step 0.
#pragma once

#include <torch/torch.h>

#include "model/layers.h"        // Attention, Mlp
#include "model/checkpointing.h"  // BlockFn, Checkpointed
#include "model/spatial_gate.h"  // SpatialGate

namespace gdlam::model {

struct GroupedPredictorOptions {
  /// What a_gc reads (model.predictor.global_condition): the concatenated groups, their mean,
  /// or nothing (a learned vector).
  enum class GlobalCondition { kConcat, kMean, kCodeFree };
  GroupedPredictorOptions(int64_t latent_dim, int64_t groups, int64_t grid)
      : latent_dim_(latent_dim), groups_(groups), grid_(grid) {}
  TORCH_ARG(int64_t, latent_dim);
  TORCH_ARG(int64_t, groups);
  TORCH_ARG(int64_t, grid);
  TORCH_ARG(int64_t, tokens_per_group) = 1;
  TORCH_ARG(int64_t, width) = 512;
  TORCH_ARG(int64_t, depth) = 12;
  TORCH_ARG(int64_t, heads) = 8;
  TORCH_ARG(double, mlp_ratio) = 4;
  TORCH_ARG(GlobalCondition, global_condition) = GlobalCondition::kConcat;
  TORCH_ARG(SpatialGateOptions, gate) = SpatialGateOptions(1, 1, 1);
  TORCH_ARG(bool, checkpoint) = false;  // train.activation_checkpointing: recompute blocks in backward
};

/// Per-group cross-attention of the stream into each group's own latent tokens, all groups in
/// one batched matmul. x: [B, P, W] (normalised stream), a: [B, N, tau, d] -> [B, N, P, W].
/// With tau = 1 (the paper's setting) the softmax over a single key is identically 1: the output
/// is out(V_g a_g) at every token and no query or key can change it, so those projections are
/// not built (they would be parameters without gradient); tau > 1 builds the full attention.
class GroupCrossAttentionImpl : public torch::nn::Module, public AttentionUser {
 public:
  GroupCrossAttentionImpl(int64_t width, int64_t heads, int64_t groups, int64_t latent_dim, int64_t tokens_per_group);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& a);
  /// tau = 1: the one output row of each group, [B, N, W] (forward's [B, N, P, W] is it expanded).
  torch::Tensor GroupRows(const torch::Tensor& a);
  int64_t heads, tokens;
  torch::nn::Linear query{nullptr}, out{nullptr};
  torch::Tensor wk, wv, bv;  // dedicated per-group key/value projections [N, d, W] (+ value bias [N, W])
};
TORCH_MODULE(GroupCrossAttention);

class GroupedDiTBlockImpl : public torch::nn::Module {
 public:
  GroupedDiTBlockImpl(int64_t width, int64_t heads, double mlp_ratio, int64_t groups, int64_t latent_dim,
                      int64_t tokens_per_group);
  /// x: [B, P, W], a_gc: [B, W], a: [B, N, tau, d], gates: [B, N, P] -> [B, P, W]
  torch::Tensor forward(torch::Tensor x, const torch::Tensor& a_gc, const torch::Tensor& a, const torch::Tensor& gates);
  torch::nn::LayerNorm norm1{nullptr}, norm2{nullptr}, norm_cross{nullptr};
  Attention self_attn{nullptr};
  Mlp mlp{nullptr};
  torch::nn::Linear ada_ln{nullptr};   // a_gc -> 6 modulation vectors
  GroupCrossAttention cross{nullptr};
  torch::Tensor group_mod_w, group_mod_b;  // per-group shift/scale from a_g: [N, d, 2W], [N, 2W]
};
TORCH_MODULE(GroupedDiTBlock);

struct Prediction {
  torch::Tensor z;      // [B, P, d] predicted future tokens, unit norm
  torch::Tensor gates;  // [B, N, P]
};

class GroupedPredictorImpl : public torch::nn::Module {
 public:
  explicit GroupedPredictorImpl(const GroupedPredictorOptions& o);
  /// z: [B, P, d] current tokens (unit norm), a: [B, N, tau, d] group latents.
  Prediction forward(const torch::Tensor& z, const torch::Tensor& a);

  GroupedPredictorOptions options;
  torch::nn::Linear in_proj{nullptr}, agc_proj{nullptr}, out_proj{nullptr};
  torch::Tensor pos2d;  // buffer [P, W]
  torch::Tensor agc_const;  // [W]: a_gc when global_condition is kCodeFree (no agc_proj then)
  torch::nn::ModuleList blocks{nullptr};
  torch::nn::LayerNorm out_norm{nullptr};
  SpatialGate gate{nullptr};

 private:
  std::vector<BlockFn> block_fns_;  // [block] what Checkpointed recomputes (lives as long as the module)
};
TORCH_MODULE(GroupedPredictor);

}  // namespace gdlam::model
