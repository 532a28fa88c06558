// Delta encoder and latent compressor (section "Tokenizer as a Stable Perceptual Space",
// DESIGN 5.2). Each layer: LN + self-attention over the grid, LN + cross-attention (queries: the
// current stream, keys/values: the frozen u_t), LN + MLP, all with LayerScale residuals. FiLM
// fusion with a zero-initialised projection: z_t = LN(u_t * (1 + gamma) + beta), so the encoder
// starts as LN(u_t). The compressor (attention + conv) maps each token to d, l2-normalised.
#pragma once

#include <torch/torch.h>

#include "model/checkpointing.h"  // BlockFn, Checkpointed
#include "model/layers.h"      // Attention, Mlp
#include "model/tokenizer.h"   // LayerScale

namespace gdlam::model {

struct DeltaEncoderOptions {
  DeltaEncoderOptions(int64_t dim, int64_t latent_dim, int64_t grid) : dim_(dim), latent_dim_(latent_dim), grid_(grid) {}
  TORCH_ARG(int64_t, dim);         // D, the tokenizer width
  TORCH_ARG(int64_t, latent_dim);  // d
  TORCH_ARG(int64_t, grid);        // token grid side (P = grid^2)
  TORCH_ARG(int64_t, depth) = 6;
  TORCH_ARG(int64_t, heads) = 16;
  TORCH_ARG(double, mlp_ratio) = 4;
  TORCH_ARG(double, layer_scale_init) = 1e-5;
  TORCH_ARG(bool, checkpoint) = false;  // train.activation_checkpointing: recompute layers in backward
};

class DeltaEncoderLayerImpl : public torch::nn::Module {
 public:
  explicit DeltaEncoderLayerImpl(const DeltaEncoderOptions& o);
  /// h: [B, P, D] stream, u: [B, P, D] frozen tokens.
  torch::Tensor forward(torch::Tensor h, const torch::Tensor& u);
  torch::nn::LayerNorm norm1{nullptr}, norm2{nullptr}, norm3{nullptr};
  Attention self_attn{nullptr}, cross_attn{nullptr};
  Mlp mlp{nullptr};
  LayerScale ls1{nullptr}, ls2{nullptr}, ls3{nullptr};
};
TORCH_MODULE(DeltaEncoderLayer);

struct DeltaEncoding {
  torch::Tensor z;  // [B, P, D] FiLM-fused tokens z_t
  torch::Tensor c;  // [B, P, d] compressed, unit-norm tokens (what the encoder and predictor see)
};

class DeltaEncoderImpl : public torch::nn::Module {
 public:
  explicit DeltaEncoderImpl(const DeltaEncoderOptions& o);
  /// u: [B, P, D] frozen tokens -> z: [B, P, D] (FiLM) and c: [B, P, d] (compressed).
  DeltaEncoding forward(const torch::Tensor& u);
  /// The FiLM-fused tokens only (the "identity at initialisation" check).
  torch::Tensor Fuse(const torch::Tensor& u);
  /// The latent compressor only: z [B, P, D] -> c [B, P, d], unit norm per token.
  torch::Tensor Compress(const torch::Tensor& z);

  DeltaEncoderOptions options;
  torch::nn::ModuleList layers{nullptr};
  torch::nn::LayerNorm film_norm{nullptr}, out_norm{nullptr}, compress_norm{nullptr};
  torch::nn::Linear film{nullptr};  // zero-initialised: gamma = beta = 0 at step 0
  Attention compress_attn{nullptr};
  torch::nn::Conv2d compress_conv{nullptr};

 private:
  std::vector<BlockFn> layer_fns_;  // [layer] what Checkpointed recomputes
};
TORCH_MODULE(DeltaEncoder);

}  // namespace gdlam::model
