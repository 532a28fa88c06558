// Grouped action encoder with isolated bottlenecks (section "Grouped Action Encoder with
// Isolated Bottlenecks", Appendix D, DESIGN 5.3). N x tau learnable queries, each group's seeded
// with its own prefix embedding, read a memory of both frames' tokens (+ sinusoidal 2-D position
// + learned temporal embedding) through a perceiver trunk; then each group's own linear
// variational head gives [mu_g, logvar_g], logvar is clamped, the sample is drawn in fp32 and
// renormalised onto the sphere.
#pragma once

#include <torch/torch.h>

#include <limits>

#include "model/layers.h"  // Attention, Mlp

namespace gdlam::model {

struct GroupedEncoderOptions {
  GroupedEncoderOptions(int64_t latent_dim, int64_t groups, int64_t grid)
      : latent_dim_(latent_dim), groups_(groups), grid_(grid) {}
  TORCH_ARG(int64_t, latent_dim);      // d
  TORCH_ARG(int64_t, groups);          // N
  TORCH_ARG(int64_t, grid);            // token grid side
  TORCH_ARG(int64_t, tokens_per_group) = 1;  // tau
  TORCH_ARG(int64_t, width) = 512;
  TORCH_ARG(int64_t, depth) = 6;
  TORCH_ARG(int64_t, heads) = 8;
  TORCH_ARG(double, mlp_ratio) = 4;
  TORCH_ARG(double, logvar_min) = -8;
  TORCH_ARG(double, logvar_max) = 4;
  TORCH_ARG(bool, shared_bottleneck) = false;  // ablation: one head for all groups, split post hoc
  TORCH_ARG(bool, difference_memory) = false;  // the memory also holds c_{t+1} - c_t
  TORCH_ARG(double, logvar_init) = std::numeric_limits<double>::quiet_NaN();  // NaN: default init
};

/// LN + SA among the queries, LN + CA into the memory, LN + MLP.
class PerceiverLayerImpl : public torch::nn::Module {
 public:
  PerceiverLayerImpl(int64_t width, int64_t heads, double mlp_ratio);
  torch::Tensor forward(torch::Tensor q, const torch::Tensor& memory);
  torch::nn::LayerNorm norm1{nullptr}, norm2{nullptr}, norm3{nullptr};
  Attention self_attn{nullptr}, cross_attn{nullptr};
  Mlp mlp{nullptr};
};
TORCH_MODULE(PerceiverLayer);

/// Per group g: a [B, N, tau, d] sample on the sphere, mu and logvar (clamped) [B, N, tau, d].
struct GroupLatents {
  torch::Tensor a, mu, logvar;
};

class GroupedEncoderImpl : public torch::nn::Module {
 public:
  explicit GroupedEncoderImpl(const GroupedEncoderOptions& o);
  /// c_t, c_t1: [B, P, d] compressed tokens of both frames. Samples in training mode (with the
  /// given standard-normal `eps` [B, N, tau, d], or fresh noise when undefined); in eval mode
  /// a = renorm(mu).
  GroupLatents forward(const torch::Tensor& c_t, const torch::Tensor& c_t1, const torch::Tensor& eps = {});
  /// The trunk's output queries [B, N*tau, width] (before the variational heads).
  torch::Tensor Trunk(const torch::Tensor& c_t, const torch::Tensor& c_t1);

  GroupedEncoderOptions options;
  torch::nn::Linear in_proj{nullptr};
  torch::Tensor pos2d;      // buffer [P, width]
  torch::Tensor temporal;   // [2 or 3, width] learned embedding of frame t, t+1 (and the difference)
  torch::Tensor queries;    // [N*tau, width]
  torch::Tensor prefix;     // [N, width] per-group prefix embedding
  torch::nn::LayerNorm memory_norm{nullptr}, out_norm{nullptr};
  torch::nn::ModuleList layers{nullptr};
  torch::Tensor head_weight, head_bias;         // isolated heads: [N, width, 2d], [N, 2d]
  torch::nn::Linear shared_head{nullptr};       // shared-bottleneck ablation
};
TORCH_MODULE(GroupedEncoder);

}  // namespace gdlam::model
