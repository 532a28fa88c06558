// The LAPA family (Table 1's discrete pixel baseline; LatentActionPretraining/LAPA laq/laq_model/
// latent_action_quantization.py, "LAQ"). Both frames' pixel patches, embedded alike, pass a
// spatial transformer (per frame) and then a temporal one (per patch position, not causal); the
// latent is the next frame's encoding minus the current one's, each pooled by two convolutions
// to a 2 x 2 grid of code tokens, quantised by noise substitution (model/nsvq.h; codebook 8 x 32,
// dead codes replaced). The code is [B, 1, 4, 32] (one block: a monolithic code). The decoder
// reads the current frame's patch embeddings (stop-gradient), cross-attends to the action tokens
// and regresses the next frame's pixels in [0, 1]; pixel MSE is the whole objective.
#pragma once

#include <torch/torch.h>

#include "model/latent_action_model.h"  // LatentActionModel
#include "model/layers.h"               // Attention, Mlp
#include "model/nsvq.h"                 // NoiseSubstitutionVq
#include "model/tokenizer.h"            // Tokenizer, TokenizerArch
#include "proto/config.pb.h"            // pb::Config

namespace gdlam::model {

/// One LAPA transformer layer over tokens [B, T, S, W] on a grid x grid patch grid: the position
/// generator (a depthwise 3x3x3 convolution, causal in time, added), pre-norm self-attention along
/// the patches of each frame (`temporal` false) or along the frames at each patch (true), in the
/// decoder cross-attention to a context, then the MLP.
class LapaBlockImpl : public torch::nn::Module {
 public:
  LapaBlockImpl(int64_t width, int64_t heads, int64_t grid, bool temporal, bool cross);
  /// context [B, L, W]: the action tokens (cross-attention layers only). `context_mass`
  /// (optional, cross-attention layers): receives the mass [B, S] each query puts on the L action
  /// tokens (the null tokens take the rest), averaged over heads.
  torch::Tensor forward(torch::Tensor x, const torch::Tensor& context = {}, torch::Tensor* context_mass = nullptr);
  torch::nn::Conv3d peg{nullptr};
  torch::nn::LayerNorm norm1{nullptr}, norm_context{nullptr}, norm2{nullptr}, norm3{nullptr};
  Attention self{nullptr}, cross{nullptr};
  torch::Tensor null_context;  // [2, W] learned context tokens every query may attend to
  Mlp mlp{nullptr};
  int64_t grid = 1;
  bool temporal = false;
};
TORCH_MODULE(LapaBlock);

class LapaLamImpl : public LatentActionModel {
 public:
  LapaLamImpl(const pb::Config& cfg, const std::string& weights = "");

  std::string family() const override { return "LAPA"; }
  CodeShape code_shape() const override { return {1, code_tokens_, cfg_.model().lapa().code_dim()}; }
  /// The patch grid (the pixel patches the model reads, not the tokenizer's).
  int64_t grid() const override { return cfg_.data().image_size() / cfg_.model().lapa().patch_size(); }
  int64_t token_width() const override { return arch_.hidden; }
  /// The frozen tokenizer: not part of the model; fidelity re-embeds predicted frames with it.
  torch::Tensor Tokenize(const torch::Tensor& x) override { return tokenizer(x); }
  std::string TokenizerHash() override { return TokenizerHashOf(*tokenizer); }
  /// frame, future: the frames' patches in [0, 1] [B, P, p * p * 3]; code: the nearest codes.
  PairEncoding EncodePair(const torch::Tensor& x_t, const torch::Tensor& x_t1) override;
  torch::Tensor PredictNext(const torch::Tensor& frame, const torch::Tensor& code) override;
  torch::Tensor Reencode(const torch::Tensor& frame, const torch::Tensor& future) override;
  torch::Tensor ProjectCode(const torch::Tensor& code) override { return vq->Project(code); }
  torch::Tensor Gates(const torch::Tensor&, const torch::Tensor&) override { return {}; }
  /// The decoder's cross-attention mass from each patch query onto the 4 action tokens.
  torch::Tensor CodeAttention(const torch::Tensor& frame, const torch::Tensor& code) override;
  bool has_code_attention() const override { return true; }
  /// Predicted patches -> the frame in the loader's normalisation -> the tokenizer (Appendix C).
  torch::Tensor TokenizerSpace(const torch::Tensor& predicted) override;
  /// v of the noise substitution, per code token.
  std::vector<int64_t> NoiseShape() const override { return {code_tokens_, cfg_.model().lapa().code_dim()}; }
  TrainOutputs TrainForward(const TrainInputs& in) override;
  /// Counts the codes the step's global batch chose; on LAPA's schedule replaces the dead ones.
  void AfterStep(int64_t step, uint64_t seed, const torch::Tensor& usage) override;
  /// The use counts since the last replacement: a resumed run replaces the same codes.
  NamedTensors StepState() override { return {{"vq.uses", vq->uses}}; }

  /// Frames in the loader's normalisation -> patches in [0, 1] [B, P, p * p * 3] (LAPA's space).
  torch::Tensor UnitPatches(const torch::Tensor& x) const;
  bool imagenet() const;  // data.normalize is IMAGENET
  /// The continuous latent [B, 4, C]: pooled encoding of `future` minus that of `frame` (patches).
  torch::Tensor Encode(const torch::Tensor& frame, const torch::Tensor& future);
  /// Encoder tokens [B, P, W] -> code tokens [B, 4, C] (nsvq.py encode: Linear, two convolutions).
  torch::Tensor Pool(const torch::Tensor& tokens);
  /// Next-frame patches in [0, 1] of `frame` under quantised tokens z_q [B, 4, C]; `code_mass`
  /// (optional) receives CodeAttention's map [B, P].
  torch::Tensor Decode(const torch::Tensor& frame, const torch::Tensor& z_q, torch::Tensor* code_mass = nullptr);

  pb::Config cfg_;
  TokenizerArch arch_;
  Tokenizer tokenizer{nullptr};
  int64_t code_tokens_ = 4;
  torch::nn::Sequential patch_embed{nullptr};  // LN - Linear - LN
  torch::Tensor pos;                           // buffer [P, W]
  torch::nn::ModuleList spatial{nullptr}, temporal{nullptr}, decoder{nullptr};
  torch::nn::LayerNorm spatial_norm{nullptr}, temporal_norm{nullptr}, decoder_norm{nullptr};
  torch::nn::Linear project_in{nullptr}, project_out{nullptr}, dec_out{nullptr};
  torch::nn::Conv2d down1{nullptr}, down2{nullptr};
  NoiseSubstitutionVq vq{nullptr};
};
TORCH_MODULE(LapaLam);

}  // namespace gdlam::model
