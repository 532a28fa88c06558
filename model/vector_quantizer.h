// Vector quantisation of the discrete baseline families (VQ-VAE, van den Oord et al. 2017, as
// UniVLA's latent_action_model/genie/modules/blocks.py VectorQuantizer uses it): each token z
// takes its nearest codebook vector e (squared Euclidean distance, ties to the lower index);
// the forward value is e, the gradient reaches z unchanged (straight through); the objective
// adds ||sg[z] - e||^2 (moves the codebook) + beta ||z - sg[e]||^2 (commits the encoder).
#pragma once

#include <torch/torch.h>

#include <string>
#include <utility>
#include <vector>

namespace gdlam::model {

struct Quantized {
  torch::Tensor z_q;         // [..., C] value e, gradient to z: z + sg[e - z]
  torch::Tensor indices;     // [...] long: the chosen codes
  torch::Tensor codebook_loss;    // mean over elements of (sg[z] - e)^2
  torch::Tensor commitment_loss;  // mean over elements of (z - sg[e])^2
  torch::Tensor usage;       // [K] float: how many tokens chose each code (no gradient)
};

/// Indices [...] of the nearest rows of codebook [K, C] to z [..., C]: exact squared distances
/// (not |z|^2 - 2 z.e + |e|^2, whose rounding can reorder near ties), ties to the lower index.
torch::Tensor NearestCode(const torch::Tensor& z, const torch::Tensor& codebook);

class VectorQuantizerImpl : public torch::nn::Module {
 public:
  /// K codes of width C, initialised U(-1/K, 1/K) (UniVLA's VectorQuantizer).
  VectorQuantizerImpl(int64_t codes, int64_t dim);
  Quantized forward(const torch::Tensor& z);
  /// Indices [...] of the nearest codes of z [..., C].
  torch::Tensor Nearest(const torch::Tensor& z);
  /// The nearest codebook vectors of z, without gradient: a code mapped back onto the codebook.
  torch::Tensor Project(const torch::Tensor& z);
  /// Codes whose `usage` [K] is 0 take the value of a used code drawn with `seed`, plus noise of
  /// 1% of the codebook's standard deviation (so that the copy and its source part). The same on
  /// every worker given the same codebook, usage and seed. Returns how many were restarted.
  int64_t Restart(const torch::Tensor& usage, uint64_t seed);

  int64_t codes() const { return codebook.size(0); }
  torch::Tensor codebook;  // [K, C]
};
TORCH_MODULE(VectorQuantizer);

/// For the training log: codes the batch used, and the perplexity exp(H) of their distribution.
std::vector<std::pair<std::string, torch::Tensor>> UsageDiagnostics(const torch::Tensor& usage);
/// After step `step` (0-based): every `every` steps (0 = never) Restart with a seed derived from
/// (seed, step), logged when a code moved.
void RestartOnSchedule(VectorQuantizerImpl& vq, int64_t every, int64_t step, uint64_t seed, const torch::Tensor& usage);

}  // namespace gdlam::model
