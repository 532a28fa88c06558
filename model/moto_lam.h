// The Moto family (Table 1's discrete feature-to-pixel baseline; TencentARC/Moto
// latent_motion_tokenizer/src/models/): frozen tokenizer features of both frames, with learned
// motion queries and a separator, form one sequence (learned positions) through a transformer,
// the M-Former (m_former.py); its query outputs, resampled down (Linear-Tanh-Linear) and
// vector-quantised, are the code [B, 1, Q, C]. The decoder (latent_motion_decoder.py, fusion
// "add") resamples the code up, pools its Q tokens into one vector with a Linear, adds it to
// every pixel-patch embedding of the current frame, and regresses the next frame's pixels.
#pragma once

#include <torch/torch.h>

#include "model/latent_action_model.h"  // LatentActionModel
#include "model/space_time.h"           // SpaceTimeBlock, Patchify
#include "model/tokenizer.h"            // Tokenizer, TokenizerArch
#include "model/vector_quantizer.h"     // VectorQuantizer
#include "proto/config.pb.h"            // pb::Config

namespace gdlam::model {

class MotoLamImpl : public LatentActionModel {
 public:
  MotoLamImpl(const pb::Config& cfg, const std::string& weights = "");

  std::string family() const override { return "MOTO"; }
  CodeShape code_shape() const override;
  /// The decoder's pixel-patch grid.
  int64_t grid() const override { return cfg_.data().image_size() / cfg_.model().moto().patch_size(); }
  int64_t token_width() const override { return arch_.hidden; }
  torch::Tensor Tokenize(const torch::Tensor& x) override { return tokenizer(x); }
  std::string TokenizerHash() override { return TokenizerHashOf(*tokenizer); }
  /// frame, future: the frames' pixel patches (the loader's normalisation) [B, P, p * p * 3];
  /// code: the quantised motion tokens. Re-encoding a predicted future tokenises its pixels.
  PairEncoding EncodePair(const torch::Tensor& x_t, const torch::Tensor& x_t1) override;
  torch::Tensor PredictNext(const torch::Tensor& frame, const torch::Tensor& code) override;
  torch::Tensor Reencode(const torch::Tensor& frame, const torch::Tensor& future) override;
  torch::Tensor ProjectCode(const torch::Tensor& code) override { return vq->Project(code); }
  torch::Tensor Gates(const torch::Tensor&, const torch::Tensor&) override { return {}; }
  torch::Tensor TokenizerSpace(const torch::Tensor& predicted) override;
  TrainOutputs TrainForward(const TrainInputs& in) override;
  void AfterStep(int64_t step, uint64_t seed, const torch::Tensor& usage) override;

  /// The M-Former's continuous code [B, Q, C] (after the down-resampler) of two token maps.
  torch::Tensor EncodeContinuous(const torch::Tensor& u_t, const torch::Tensor& u_t1);
  /// Next-frame pixel patches of `frame` under quantised tokens z_q [B, Q, C].
  torch::Tensor Decode(const torch::Tensor& frame, const torch::Tensor& z_q);

  pb::Config cfg_;
  TokenizerArch arch_;
  Tokenizer tokenizer{nullptr};
  torch::Tensor queries, sep, pos, token_type;  // [Q, H], [H], [Q + 2P + 1, H], [H]
  torch::Tensor dec_pos;                        // [P', Hd]
  torch::nn::Linear projection{nullptr}, patch_embed{nullptr}, pool{nullptr}, dec_out{nullptr};
  torch::nn::Sequential down{nullptr}, up{nullptr};
  torch::nn::ModuleList enc_blocks{nullptr}, dec_blocks{nullptr};
  torch::nn::LayerNorm enc_norm{nullptr}, dec_norm{nullptr};
  VectorQuantizer vq{nullptr};
};
TORCH_MODULE(MotoLam);

}  // namespace gdlam::model
