// The interface every latent action model family implements (DESIGN 5, "Model families"): the
// trainer, eval, encode and precompute see a model only through it, so GDLAM and the baselines
// of Table 1 are trained and scored by the same code. One file per family (model/gdlam_model.h,
// model/univla_lam.h); model/family.h builds the one a config names.
#pragma once

#include <torch/torch.h>

#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "model/losses.h"  // LossWeights

namespace gdlam::model {

using NamedScalars = std::vector<std::pair<std::string, torch::Tensor>>;
using NamedTensors = std::vector<std::pair<std::string, torch::Tensor>>;

/// The code's layout: N groups of tau tokens of width d. A monolithic code has N = 1.
struct CodeShape {
  int64_t groups = 1, tokens = 1, dim = 1;
  int64_t units() const { return groups * tokens * dim; }
};

/// One pair as a family sees it at evaluation (no noise; quantised where the code is discrete).
struct PairEncoding {
  torch::Tensor frame;   // [B, P, F] the current frame's state the predictor reads (GDLAM: c_t)
  torch::Tensor future;  // [B, P, F] the next frame's state in the same space: the prediction target
  torch::Tensor code;    // [B, N, tau, d]
};

/// A pair's code for export: mu and logvar [B, N, tau, d] of a variational family's posterior,
/// undefined for a deterministic one.
struct PairCode {
  torch::Tensor code, mu, logvar;
};

/// The randomness of one step, drawn per sample by the caller so that a sample's noise does not
/// depend on which worker or micro-batch it lands in (data-parallel runs then match a single
/// process). Undefined tensors: drawn from LibTorch's global generator.
struct StepNoise {
  torch::Tensor eps;        // [B, NoiseShape()...] standard normal (GDLAM: the reparameterisation)
  torch::Tensor anti_leak;  // [B] uniform in [0, 1): sample b is anti-leaked when below p
  torch::Tensor oracle;     // [B, K] diagnostic (train.oracle_code, GDLAM): replaces the code
};

/// One training forward's inputs. u_t, u_t1: the frozen tokenizer's tokens [B, P, D] from the
/// feature cache (data.feature_cache), or undefined (the tokenizer runs).
struct TrainInputs {
  torch::Tensor x_t, x_t1;  // [B, 3, H, W]
  torch::Tensor u_t, u_t1;
  LossWeights weights;      // the coordinator's annealed weights (GDLAM's; others read what they use)
  double anti_leak_p = 0;
  StepNoise noise;
};

struct TrainOutputs {
  torch::Tensor total;         // the objective (0-d, differentiable)
  NamedScalars terms;          // logged as loss/<name> (0-d); "total" among them
  torch::Tensor kl_per_group;  // [N] logged as loss/kl_group<k>, or undefined
  NamedScalars diagnostics;    // logged as diag/<name> (0-d, no gradient)
  torch::Tensor code_usage;    // [K] codebook choices of the batch (discrete codes), or undefined
};

class LatentActionModel : public torch::nn::Module {
 public:
  /// The config's name of the family (pb::ModelConfig::Family): "GDLAM", "UNIVLA".
  virtual std::string family() const = 0;
  /// How reports name the model when the user gives no name.
  virtual std::string display_name() const { return family(); }
  virtual CodeShape code_shape() const = 0;
  /// Whether EncodeCode gives a posterior (mu, logvar) beside the code.
  virtual bool variational() const { return false; }
  /// The group trained to carry the static part (GDLAM's sc), or -1.
  virtual int static_group() const { return -1; }
  /// Side of the token grid: P = grid^2 tokens per frame; D, the tokenizer's token width.
  virtual int64_t grid() const = 0;
  virtual int64_t token_width() const = 0;

  /// The frozen tokenizer: x [B, 3, H, W] normalised pixels -> [B, P, D] (no gradient).
  virtual torch::Tensor Tokenize(const torch::Tensor& x) = 0;
  /// "crc32c:XXXXXXXX" over the frozen tokenizer's tensors: the identity of a feature cache.
  virtual std::string TokenizerHash() = 0;

  /// The pair's states and code (eval mode).
  virtual PairEncoding EncodePair(const torch::Tensor& x_t, const torch::Tensor& x_t1) = 0;
  /// The code alone (and the posterior where there is one): what `gdlam encode` exports.
  virtual PairCode EncodeCode(const torch::Tensor& x_t, const torch::Tensor& x_t1) {
    return {EncodePair(x_t, x_t1).code, {}, {}};
  }
  /// A sample of the posterior from standard-normal eps (GDLAM: renormalised onto the sphere).
  virtual torch::Tensor PosteriorSample(const torch::Tensor& mu, const torch::Tensor& logvar, const torch::Tensor& eps) {
    return mu + torch::exp(0.5 * logvar) * eps;
  }
  /// The predicted next state [B, P, F] of `frame` under `code` [B, N, tau, d].
  virtual torch::Tensor PredictNext(const torch::Tensor& frame, const torch::Tensor& code) = 0;
  /// The code re-inferred from a current state and a (predicted) next state.
  virtual torch::Tensor Reencode(const torch::Tensor& frame, const torch::Tensor& future) = 0;
  /// A perturbed code mapped back onto the model's code space (GDLAM: the sphere; VQ: the codebook).
  virtual torch::Tensor ProjectCode(const torch::Tensor& code) = 0;
  /// The model's own gate maps [B, N, P] of `code`, or undefined when the family has none.
  virtual torch::Tensor Gates(const torch::Tensor& frame, const torch::Tensor& code) = 0;
  /// The code's decoder attention map [B, P]: the attention mass each output token puts on the
  /// code's tokens, averaged over heads and layers (Appendix H's gate of a monolithic baseline);
  /// undefined when the decoder does not attend to the code (it adds it to every token).
  virtual torch::Tensor CodeAttention(const torch::Tensor& /*frame*/, const torch::Tensor& /*code*/) { return {}; }
  virtual bool has_code_attention() const { return false; }
  virtual bool has_gates() const { return false; }
  /// A predicted state in the frozen tokenizer's space [B, P, D] (Appendix C: a prediction in
  /// another space is decoded and re-embedded), to compare with Tokenize(x_t1).
  virtual torch::Tensor TokenizerSpace(const torch::Tensor& predicted) = 0;

  /// Shape of one sample's noise eps (empty: the family draws none).
  virtual std::vector<int64_t> NoiseShape() const { return {}; }
  virtual TrainOutputs TrainForward(const TrainInputs& in) = 0;
  /// After an applied step, with code_usage summed over the batch of every worker: what the
  /// family does between steps (VQ code restart). Identical on every worker.
  virtual void AfterStep(int64_t /*step*/, uint64_t /*seed*/, const torch::Tensor& /*usage*/) {}
  /// Tensors besides the parameters that AfterStep carries from step to step (LAPA's code-use
  /// counts): saved in model.h5 as "state:<name>" and restored on resume, so a resumed run goes
  /// on as the uninterrupted one. Not trained; evaluation does not need them.
  virtual NamedTensors StepState() { return {}; }
};

using LatentActionModelPtr = std::shared_ptr<LatentActionModel>;

}  // namespace gdlam::model
