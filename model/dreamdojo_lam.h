// The DreamDojo family (Table 1's continuous pixel baseline; NVIDIA/DreamDojo
// external/lam_project/lam/modules/lam.py LatentActionModel): both frames' pixel patches, each
// with the same learned action prompt in front, pass a spatio-temporal transformer (temporal
// attention not causal); the second frame's prompt gives a Gaussian [mu, logvar] of a 32-d code
// (the code [B, 1, 1, 32], monolithic; mu at evaluation). The decoder adds the projected code to
// every patch embedding of the current frame, a spatial transformer and a sigmoid give the next
// frame in [0, 1]; pixel MSE + beta KL (lam/model.py).
#pragma once

#include <torch/torch.h>

#include "model/latent_action_model.h"  // LatentActionModel
#include "model/space_time.h"           // SpaceTimeBlock, InProjection, Patchify
#include "model/tokenizer.h"            // Tokenizer, TokenizerArch
#include "proto/config.pb.h"            // pb::Config

namespace gdlam::model {

class DreamdojoLamImpl : public LatentActionModel {
 public:
  DreamdojoLamImpl(const pb::Config& cfg, const std::string& weights = "");

  std::string family() const override { return "DREAMDOJO"; }
  CodeShape code_shape() const override { return {1, 1, cfg_.model().dreamdojo().latent_dim()}; }
  bool variational() const override { return true; }
  /// The patch grid (the pixel patches the model reads, not the tokenizer's).
  int64_t grid() const override { return cfg_.data().image_size() / cfg_.model().dreamdojo().patch_size(); }
  int64_t token_width() const override { return arch_.hidden; }
  /// The frozen tokenizer: not part of the model; fidelity re-embeds predicted frames with it.
  torch::Tensor Tokenize(const torch::Tensor& x) override { return tokenizer(x); }
  std::string TokenizerHash() override { return TokenizerHashOf(*tokenizer); }
  /// frame, future: the frames' patches in [0, 1] [B, P, p * p * 3]; code: mu.
  PairEncoding EncodePair(const torch::Tensor& x_t, const torch::Tensor& x_t1) override;
  PairCode EncodeCode(const torch::Tensor& x_t, const torch::Tensor& x_t1) override;
  torch::Tensor PredictNext(const torch::Tensor& frame, const torch::Tensor& code) override;
  torch::Tensor Reencode(const torch::Tensor& frame, const torch::Tensor& future) override;
  torch::Tensor ProjectCode(const torch::Tensor& code) override { return code; }  // any vector is a code
  torch::Tensor Gates(const torch::Tensor&, const torch::Tensor&) override { return {}; }
  /// Predicted patches -> the frame in the loader's normalisation -> the tokenizer (Appendix C).
  torch::Tensor TokenizerSpace(const torch::Tensor& predicted) override;
  std::vector<int64_t> NoiseShape() const override { return {1, 1, cfg_.model().dreamdojo().latent_dim()}; }
  TrainOutputs TrainForward(const TrainInputs& in) override;

  /// Frames in the loader's normalisation <-> [0, 1] (DreamDojo works in [0, 1]).
  torch::Tensor ToUnit(const torch::Tensor& x) const;
  torch::Tensor FromUnit(const torch::Tensor& x) const;
  /// mu, logvar [B, L] of the patch pair.
  std::pair<torch::Tensor, torch::Tensor> Moments(const torch::Tensor& frame, const torch::Tensor& future);
  /// Next-frame patches in [0, 1] of `frame` under the code z [B, L].
  torch::Tensor Decode(const torch::Tensor& frame, const torch::Tensor& z);

  pb::Config cfg_;
  TokenizerArch arch_;
  Tokenizer tokenizer{nullptr};
  torch::Tensor prompt;  // [p * p * 3] learned action prompt, U(-1, 1)
  torch::nn::Sequential enc_in{nullptr}, dec_in{nullptr};
  torch::Tensor pos;     // buffer [1 + P, W]
  torch::nn::ModuleList enc_blocks{nullptr}, dec_blocks{nullptr};
  torch::nn::Linear enc_out{nullptr}, fc{nullptr}, patch_up{nullptr}, action_up{nullptr}, dec_out{nullptr};
};
TORCH_MODULE(DreamdojoLam);

}  // namespace gdlam::model
