// The whole GDLAM model (section "Method", DESIGN 5): frozen tokenizer -> delta encoder and
// compressor -> grouped action encoder -> gated grouped predictor, plus the auxiliary pixel
// decoder, and the objective of section "Disentanglement Objectives". The interfaces later work
// needs are batched: Tokenize, Encode (pair -> group latents), Predict, Gates, Decode.
#pragma once

#include <torch/torch.h>

#include <string>

#include "model/delta_encoder.h"      // DeltaEncoder, DeltaEncoding
#include "model/grouped_encoder.h"    // GroupedEncoder, GroupLatents
#include "model/grouped_predictor.h"  // GroupedPredictor, Prediction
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

/// The randomness of one step, drawn per sample by the caller so that a sample's noise does not
/// depend on which worker or micro-batch it lands in (data-parallel runs then match a single
/// process). Undefined tensors: drawn from LibTorch's global generator.
struct StepNoise {
  torch::Tensor eps;        // [B, N, tau, d] standard normal, the reparameterisation noise
  torch::Tensor anti_leak;  // [B] uniform in [0, 1): sample b is anti-leaked when below p
  torch::Tensor oracle;     // [B, K] diagnostic (train.oracle_code): replaces the code a
};

/// The oracle code (train.oracle_code): values [B, K] (true actions or factors) standardised
/// over the batch, times a fixed random [K, N * tau * d] matrix, renormalised per group token.
torch::Tensor OracleCode(const torch::Tensor& values, int64_t groups, int64_t tokens_per_group, int64_t latent_dim);

class GdlamModelImpl : public torch::nn::Module {
 public:
  /// Builds the model of `cfg`; `weights` (or model.tokenizer.weights) loads the tokenizer.
  explicit GdlamModelImpl(const pb::Config& cfg, const std::string& weights = "");

  /// x: [B, 3, H, W] normalised pixels -> u: [B, P, D] (frozen, no grad).
  torch::Tensor Tokenize(const torch::Tensor& x);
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
  torch::Tensor Gates(const torch::Tensor& c_t, const torch::Tensor& a);
  /// Tokens [B, P, d] -> pixels [B, 3, H, W].
  torch::Tensor Decode(const torch::Tensor& c);
  /// One training forward with every loss term; anti_leak_p from the step's plan.
  /// u_t, u_t1: cached tokenizer tokens, as in EncodeFrames.
  StepOutputs Forward(const torch::Tensor& x_t, const torch::Tensor& x_t1, const LossWeights& w, double anti_leak_p,
                      const StepNoise& noise = {}, const torch::Tensor& u_t = {}, const torch::Tensor& u_t1 = {});
  /// "crc32c:XXXXXXXX" over the frozen tokenizer's tensors (names, shapes and values): the
  /// identity a feature cache is checked against.
  std::string TokenizerHash();

  const TokenizerArch& arch() const { return arch_; }
  int64_t grid() const { return arch_.grid(); }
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
