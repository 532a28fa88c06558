// The frozen tokenizer (section "Tokenizer as a Stable Perceptual Space", DESIGN 5.1): a
// DINOv2-with-registers ViT whose class and register tokens are dropped, or a frozen random linear
// patch embedding (`patch`, for quick synthetic runs). Submodule names repeat the Hugging Face
// names (embeddings.patch_embeddings.projection, encoder.layer.{i}.norm1, layer_scale1.lambda1,
// ...) so loading model.safetensors is a plain name match.
#pragma once

#include <torch/torch.h>

#include <string>
#include <utility>
#include <vector>

#include "model/layers.h"      // AttentionUser
#include "proto/config.pb.h"  // pb::TokenizerConfig

namespace gdlam::model {

/// The architecture actually built: the project config, overridden by Hugging Face's
/// config.json when one sits beside the weights (every mismatch is logged once).
struct TokenizerArch {
  pb::TokenizerConfig::Kind kind = pb::TokenizerConfig::DINOV2;
  int64_t hidden = 1024, layers = 24, heads = 16, patch = 14, registers = 4, pretrained_grid = 37;
  double mlp_ratio = 4, eps = 1e-6;
  bool swiglu = false;
  int64_t image_size = 224;  // input side in pixels
  int64_t grid() const { return image_size / patch; }
};

/// Reads the arch from the config and, if present, `<dir of weights>/config.json`.
TokenizerArch ResolveTokenizerArch(const pb::TokenizerConfig& cfg, int image_size, const std::string& weights);

class LayerScaleImpl : public torch::nn::Module {
 public:
  explicit LayerScaleImpl(int64_t dim, double init = 1.0);
  torch::Tensor forward(const torch::Tensor& x) { return x * lambda1; }
  torch::Tensor lambda1;
};
TORCH_MODULE(LayerScale);

/// One ViT block: x + ls1 * attn(norm1(x)); x + ls2 * mlp(norm2(x)).
class VitLayerImpl : public torch::nn::Module, public AttentionUser {
 public:
  explicit VitLayerImpl(const TokenizerArch& a);
  torch::Tensor forward(torch::Tensor x);

 private:
  int64_t heads_;
  bool swiglu_;
  torch::nn::LayerNorm norm1{nullptr}, norm2{nullptr};
  torch::nn::Linear query{nullptr}, key{nullptr}, value{nullptr}, dense{nullptr};
  torch::nn::Linear fc1{nullptr}, fc2{nullptr};  // GELU MLP (S/B/L) or SwiGLU weights_in/out (g)
  LayerScale layer_scale1{nullptr}, layer_scale2{nullptr};
};
TORCH_MODULE(VitLayer);

class TokenizerImpl : public torch::nn::Module {
 public:
  explicit TokenizerImpl(const TokenizerArch& arch);
  /// x: [B, 3, H, W] normalised pixels -> u: [B, P, D] patch tokens (no gradient, eval mode).
  torch::Tensor forward(const torch::Tensor& x);
  /// Loads Hugging Face weights; every missing, unexpected or mis-shaped tensor is named in one
  /// UserError. Floating dtypes F32/F16/BF16/F64 are converted.
  void LoadSafetensors(const std::string& path);
  /// Frozen: train() always keeps eval mode and no parameter requires grad.
  void train(bool on = true) override;
  const TokenizerArch& arch() const { return arch_; }

 private:
  torch::Tensor PositionEmbeddings(int64_t gh, int64_t gw);
  TokenizerArch arch_;
  torch::Tensor cls_token, mask_token, register_tokens, position_embeddings;
  torch::nn::Conv2d projection{nullptr};
  std::vector<VitLayer> layers_;
  torch::nn::LayerNorm layernorm{nullptr};
};
TORCH_MODULE(Tokenizer);

/// The frozen tokenizer every family reads (model.tokenizer; weights: `weights`, else
/// model.tokenizer.weights; none: random DINOv2-shaped weights, logged). `arch` gets what was built.
Tokenizer BuildFrozenTokenizer(const pb::Config& cfg, const std::string& weights, TokenizerArch* arch);
/// The frozen tokens [B, P, D] of a pair: u_t, u_t1 as given (the feature cache), else both
/// frames through the tokenizer in one batch.
std::pair<torch::Tensor, torch::Tensor> PairTokens(TokenizerImpl& t, const torch::Tensor& x_t, const torch::Tensor& x_t1,
                                                   const torch::Tensor& u_t = {}, const torch::Tensor& u_t1 = {});
/// "crc32c:XXXXXXXX" over the tokenizer's tensors (names, shapes and values): the identity a
/// feature cache is checked against.
std::string TokenizerHashOf(TokenizerImpl& t);

}  // namespace gdlam::model
