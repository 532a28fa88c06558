// Building blocks shared by the GDLAM modules: multi-head attention (fused, or written with
// matmul and softmax for checks), the GELU MLP, LayerScale, and fixed sinusoidal 2-D positions.
#pragma once

// <torch/torch.h> comes from the shared precompiled header (cmake/Torch.cmake).
#include <torch/torch.h>

namespace gdlam::model {

struct AttentionOptions {
  AttentionOptions(int64_t dim, int64_t heads) : dim_(dim), heads_(heads) {}
  TORCH_ARG(int64_t, dim);
  TORCH_ARG(int64_t, heads);
  TORCH_ARG(int64_t, kv_dim) = 0;  // width of keys/values input; 0 = dim
};

/// How attention is computed (model.attention). kFused: at::scaled_dot_product_attention, which
/// picks a fused kernel (flash on the CPU; flash, memory-efficient or cuDNN on a GPU) and never
/// materialises the [Lq, Lk] weights for backward. kMath: matmul, softmax, matmul, for checks.
enum class AttentionKind { kFused, kMath };

/// Base of every module that computes attention, so that one call sets the kind on a whole model.
struct AttentionUser {
  virtual ~AttentionUser() = default;
  AttentionKind attention_kind = AttentionKind::kFused;
};
/// Sets `kind` on `root` and every submodule that computes attention.
void SetAttentionKind(torch::nn::Module& root, AttentionKind kind);

/// softmax(q k^T / sqrt(dh)) v. q: [..., Lq, dh], k, v: [..., Lk, dh] (same leading dims) ->
/// [..., Lq, dh].
torch::Tensor ScaledDotProductAttention(const torch::Tensor& q, const torch::Tensor& k, const torch::Tensor& v,
                                        AttentionKind kind);

/// Per head. q: [B, Lq, H, dh], k, v: [B, Lk, H, dh] -> [B, Lq, H*dh].
torch::Tensor MultiHeadAttention(const torch::Tensor& q, const torch::Tensor& k, const torch::Tensor& v,
                                 AttentionKind kind);

/// Attention of x ([B, Lq, dim]) into kv ([B, Lk, kv_dim]); kv = x gives self-attention.
class AttentionImpl : public torch::nn::Module, public AttentionUser {
 public:
  explicit AttentionImpl(const AttentionOptions& o);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& kv);
  /// The attention weights softmax(q k^T / sqrt(dh)) [B, H, Lq, Lk] of forward(x, kv), written
  /// out (evaluation: where the queries look; forward never materialises them when fused).
  torch::Tensor Weights(const torch::Tensor& x, const torch::Tensor& kv);
  AttentionOptions options;
  torch::nn::Linear query{nullptr}, key{nullptr}, value{nullptr}, out{nullptr};
};
TORCH_MODULE(Attention);

/// Linear - GELU - Linear.
class MlpImpl : public torch::nn::Module {
 public:
  MlpImpl(int64_t dim, int64_t hidden);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::Linear fc1{nullptr}, fc2{nullptr};
};
TORCH_MODULE(Mlp);

/// Fixed 2-D sinusoidal position embedding for a grid_h x grid_w token grid: [grid_h*grid_w, dim].
/// Half of the channels encode the row, half the column (sin/cos at geometric frequencies).
torch::Tensor Sinusoidal2d(int64_t grid_h, int64_t grid_w, int64_t dim);

/// x * (1 + scale) + shift, the AdaLN modulation (DiT).
inline torch::Tensor Modulate(const torch::Tensor& x, const torch::Tensor& shift, const torch::Tensor& scale) {
  return x * (1 + scale) + shift;
}

/// U(-1/sqrt(fan_in), 1/sqrt(fan_in)), LibTorch's Linear initialisation, for batched per-group weights.
torch::Tensor UniformInit(std::vector<int64_t> shape, int64_t fan_in);

/// Number of parameters of a module (all, or only those that require grad).
int64_t CountParameters(const torch::nn::Module& m, bool trainable_only);

}  // namespace gdlam::model
