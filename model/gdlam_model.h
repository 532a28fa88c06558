// The whole GDLAM model (section "Method", DESIGN 5): frozen tokenizer -> delta encoder and
// compressor -> grouped action encoder -> gated grouped predictor, plus the auxiliary pixel
// decoder, and the objective of section "Disentanglement Objectives". The GDLAM family of
// model/latent_action_model.h; its own parts (Encode, Predict, Decode, Forward) serve diagnose
// and the tests.
#pragma once

#include <torch/torch.h>

#include <string>

#include "model/delta_encoder.h"      // DeltaEncoder, DeltaEncoding
#include "model/grouped_encoder.h"    // GroupedEncoder, GroupLatents
#include "model/grouped_predictor.h"  // GroupedPredictor, Prediction
#include "model/latent_action_model.h" // LatentActionModel, StepNoise
#include "model/losses.h"             // LossWeights, LossTerms
#include "model/lpips.h"              // Lpips
#include "model/pixel_decoder.h"      // PixelDecoder
#include "model/tokenizer.h"          // Tokenizer, TokenizerArch
#include "proto/config.pb.h"          // pb::Config

namespace gdlam::model {

/// Everything one training forward produces.
struct StepOutputs {
  LossTerms loss;
  GroupLatents latents;   // a, mu, logvar [B, N, tau, d]
  Prediction prediction;  // z [B, P, d], gates [B, N, P]
  torch::Tensor c_t, c_t1;            // [B, P, d] compressed tokens of both frames
  torch::Tensor anti_leak;            // [B] bool: samples whose predictor input was sg[c_t1]
};

/// Scalars that say whether the code collapses (no gradient): code spread 1 - |E_batch a|^2 per
/// group averaged (0 = one code for the whole batch), mean |mu| and sigma. Batch means.
std::vector<std::pair<std::string, double>> CodeDiagnostics(const GroupLatents& l);
/// The same as 0-d tensors on the latents' device (no host read).
std::vector<std::pair<std::string, torch::Tensor>> CodeDiagnosticTensors(const GroupLatents& l);

/// The oracle code (train.oracle_code): values [B, K] (true actions or factors) standardised
/// over the batch, times a fixed random [K, N * tau * d] matrix, renormalised per group token.
torch::Tensor OracleCode(const torch::Tensor& values, int64_t groups, int64_t tokens_per_group, int64_t latent_dim);

class GdlamModelImpl : public LatentActionModel {
 public:
  /// Builds the model of `cfg`; `weights` (or model.tokenizer.weights) loads the tokenizer.
  explicit GdlamModelImpl(const pb::Config& cfg, const std::string& weights = "");

  /// x: [B, 3, H, W] normalised pixels -> u: [B, P, D] (frozen, no grad).
  torch::Tensor Tokenize(const torch::Tensor& x) override;
  /// Both frames through the delta encoder and compressor in one batched call. u_t, u_t1 [B, P, D]:
  /// the tokenizer's output for x_t, x_t1 from the feature cache (data.feature_cache), so the
  /// tokenizer is skipped; undefined: the tokenizer runs.
  std::pair<DeltaEncoding, DeltaEncoding> EncodeFrames(const torch::Tensor& x_t, const torch::Tensor& x_t1,
                                                       const torch::Tensor& u_t = {}, const torch::Tensor& u_t1 = {});
  /// The pair's group latents (eval mode: a = renorm(mu)).
  GroupLatents Encode(const torch::Tensor& x_t, const torch::Tensor& x_t1);
  /// c_t: [B, P, d] tokens, a: [B, N, tau, d] -> predicted future tokens and gates.
  Prediction Predict(const torch::Tensor& c_t, const torch::Tensor& a);
  /// Gate maps [B, N, P] of group latents a on current tokens c_t [B, P, d] (read only by
  /// model.predictor.gate_reads_tokens).
  torch::Tensor Gates(const torch::Tensor& c_t, const torch::Tensor& a) override;
  /// Tokens [B, P, d] -> pixels [B, 3, H, W].
  torch::Tensor Decode(const torch::Tensor& c);
  /// One training forward with every loss term; anti_leak_p from the step's plan.
  /// u_t, u_t1: cached tokenizer tokens, as in EncodeFrames.
  StepOutputs Forward(const torch::Tensor& x_t, const torch::Tensor& x_t1, const LossWeights& w, double anti_leak_p,
                      const StepNoise& noise = {}, const torch::Tensor& u_t = {}, const torch::Tensor& u_t1 = {});
  /// "crc32c:XXXXXXXX" over the frozen tokenizer's tensors (names, shapes and values): the
  /// identity a feature cache is checked against.
  std::string TokenizerHash() override;

  // LatentActionModel: frame = c_t, future = c_{t+1} (compressed tokens), code = a.
  std::string family() const override { return "GDLAM"; }
  std::string display_name() const override { return "GDLAM (ours)"; }
  CodeShape code_shape() const override;
  bool variational() const override { return true; }
  bool has_gates() const override { return true; }
  int static_group() const override { return int(cfg_.model().static_group()); }
  PairEncoding EncodePair(const torch::Tensor& x_t, const torch::Tensor& x_t1) override;
  PairCode EncodeCode(const torch::Tensor& x_t, const torch::Tensor& x_t1) override {
    auto l = Encode(x_t, x_t1);
    return {l.a, l.mu, l.logvar};
  }
  torch::Tensor PredictNext(const torch::Tensor& c_t, const torch::Tensor& a) override { return Predict(c_t, a).z; }
  torch::Tensor Reencode(const torch::Tensor& c_t, const torch::Tensor& future) override;
  torch::Tensor PosteriorSample(const torch::Tensor& mu, const torch::Tensor& logvar, const torch::Tensor& eps) override {
    return ProjectCode(mu + torch::exp(0.5 * logvar) * eps);
  }
  torch::Tensor ProjectCode(const torch::Tensor& a) override;  // renorm onto the sphere per token
  torch::Tensor TokenizerSpace(const torch::Tensor& z) override { return Tokenize(Decode(z)); }
  std::vector<int64_t> NoiseShape() const override;
  TrainOutputs TrainForward(const TrainInputs& in) override;

  const TokenizerArch& arch() const { return arch_; }
  int64_t grid() const override { return arch_.grid(); }
  int64_t token_width() const override { return arch_.hidden; }
  bool has_lpips() const { return !lpips.is_empty(); }

  TokenizerArch arch_;
  pb::Config cfg_;
  Tokenizer tokenizer{nullptr};
  DeltaEncoder delta_encoder{nullptr};
  GroupedEncoder grouped_encoder{nullptr};
  GroupedPredictor predictor{nullptr};
  PixelDecoder pixel_decoder{nullptr};
  Lpips lpips{nullptr};
};
TORCH_MODULE(GdlamModel);

/// Pixels in the loader's normalisation -> [-1, 1] (what LPIPS expects).
torch::Tensor ToSignedUnit(const torch::Tensor& x, bool imagenet);

}  // namespace gdlam::model
