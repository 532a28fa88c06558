// The spatial gate of section "Spatially Gated Routing Predictor" (Fig. overview (e)): per group,
// pool a_g, map it through Linear-GELU-Linear-GELU-Linear to a gate_grid x gate_grid mask,
// sigmoid, bilinear upsampling to the token grid: Gate^(g) in [0, 1]^P.
// DESIGN 5: "zero-initialised final layer, so every gate starts closed" cannot hold literally
// (sigmoid(0) = 0.5): the last layer has zero weights and bias gate_init_bias (-4, gate ~0.018).
#pragma once

#include <torch/torch.h>

namespace gdlam::model {

struct SpatialGateOptions {
  SpatialGateOptions(int64_t groups, int64_t latent_dim, int64_t grid) : groups_(groups), latent_dim_(latent_dim), grid_(grid) {}
  TORCH_ARG(int64_t, groups);
  TORCH_ARG(int64_t, latent_dim);
  TORCH_ARG(int64_t, grid);              // token grid side
  TORCH_ARG(int64_t, gate_grid) = 14;    // the paper's 14 x 14 mask
  TORCH_ARG(int64_t, hidden) = 256;
  TORCH_ARG(double, init_bias) = -4;
  TORCH_ARG(bool, nonzero_init) = false;  // ablation: random final layer, bias 0
  TORCH_ARG(bool, uniform) = false;       // ablation: every gate is exactly 1
  // Not the paper (model.predictor.gate_competition): per mask cell, a softmax over the N groups'
  // logits and one fixed "no group" logit 0 replaces the independent sigmoids, so the groups
  // compete for each region; with the final bias -4 every gate still starts near closed.
  TORCH_ARG(bool, compete) = false;
  // Not the paper (model.predictor.gate_reads_tokens): each group's logit also gets a per-group
  // linear read of the predictor's input token at that position, w_g . z_p, so a gate can follow
  // what it sees (the gripper, wherever it is) instead of what its pooled latent encodes. w_g
  // starts at zero; the code's mask logits are then upsampled before the sigmoid.
  TORCH_ARG(bool, reads_tokens) = false;
  // train.deterministic: the bilinear upsampling as R m R^T with a fixed interpolation matrix R
  // (model/precision.h), the same values to float rounding, with a deterministic backward on a GPU.
  TORCH_ARG(bool, matmul_upsample) = false;
};

class SpatialGateImpl : public torch::nn::Module {
 public:
  explicit SpatialGateImpl(const SpatialGateOptions& o);
  /// a: [B, N, tau, d] group latents, z: [B, P, d] the predictor's input tokens (read only with
  /// reads_tokens) -> gates [B, N, P].
  torch::Tensor forward(const torch::Tensor& a, const torch::Tensor& z);

  SpatialGateOptions options;
  // Per-group MLP weights, batched over groups: [N, in, out] and [N, out].
  torch::Tensor w1, b1, w2, b2, w3, b3;
  torch::Tensor wz;  // [N, d], only with reads_tokens
  torch::Tensor upsample_matrix;  // [grid, gate_grid] buffer, only with matmul_upsample
};
TORCH_MODULE(SpatialGate);

}  // namespace gdlam::model
