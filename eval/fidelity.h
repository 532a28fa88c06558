// Next-frame fidelity (Appendix C, Table "Next-frame prediction error"): the predicted future
// against the true one, as MSE and cosine, in two spaces: the frozen tokenizer's (the paper's
// yardstick: the predicted tokens are decoded to pixels and re-embedded by the same frozen
// tokenizer, as the paper does for pixel-decoding baselines) and the compressed token space the
// predictor works in.
#pragma once

#include <torch/torch.h>

#include "eval/device_reads.h"          // DeviceReads
#include "model/latent_action_model.h"  // LatentActionModel

namespace gdlam::eval {

struct FidelitySums {
  double tokenizer_mse = 0, tokenizer_cos = 0;  // sums over samples of per-sample means
  double latent_mse = 0, latent_cos = 0;
  double copy_mse = 0, copy_cos = 0;  // the current frame's tokens as the prediction (no model)
  double count = 0;
};

/// MSE = mean over tokens and channels of (pred - true)^2; cosine = mean over tokens.
/// x_t, x_t1 [B, 3, H, W]; `pair` the model's states and eval-mode code of the pairs. "latent" is the
/// family's own prediction space (GDLAM: the compressed tokens; feature-space families: the
/// tokenizer's, where both readings agree). "copy": Tokenize(x_t) against Tokenize(x_t1), the
/// error of predicting no change, which a model's prediction has to beat to say anything.
/// The sums land in `out` through `reads` (at once on the CPU, at reads->Wait() on a GPU).
void AccumulateFidelity(model::LatentActionModel& m, const torch::Tensor& x_t, const torch::Tensor& x_t1,
                        const model::PairEncoding& pair, FidelitySums* out, DeviceReads* reads);

/// Per-sample MSE and cosine of token maps [B, P, D] (exposed for tests).
std::pair<torch::Tensor, torch::Tensor> TokenMseCos(const torch::Tensor& pred, const torch::Tensor& target);

}  // namespace gdlam::eval
