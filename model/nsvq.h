// Noise-substitution vector quantisation (NSVQ; Vali and Backstrom 2022, as LAPA's
// laq/laq_model/nsvq.py uses it). Each token z takes its nearest codebook vector e; in training
// the quantisation error is simulated instead of taken: q = z + (||z - e|| / ||v|| + 1e-12) v
// with v ~ N(0, I), so q lies as far from z as e does, in a random direction, and both z and the
// chosen codes get a gradient (the codes through ||z - e||). No codebook or commitment term.
// At evaluation the code is e itself.
#pragma once

#include <torch/torch.h>

#include <cstdint>

namespace gdlam::model {

struct NoiseSubstituted {
  torch::Tensor q;        // [..., C] z + (||z - e|| / ||v|| + 1e-12) v, differentiable in z and e
  torch::Tensor indices;  // [...] long: the chosen codes
  torch::Tensor usage;    // [K] float: how many tokens chose each code (no gradient)
};

/// Steps after which LAPA replaces dead codes (laq_model/latent_action_quantization.py): the
/// 0-based step s is one when s is 10, 20, ..., 90, 100, 200, ..., 900, 1000, 1500, ..., 4500.
bool LapaReplacementStep(int64_t step);

class NoiseSubstitutionVqImpl : public torch::nn::Module {
 public:
  /// K codes of width C, initialised N(0, 1) (nsvq.py's "normal" initialisation).
  NoiseSubstitutionVqImpl(int64_t codes, int64_t dim);
  /// z [..., C] and standard-normal v of the same shape.
  NoiseSubstituted forward(const torch::Tensor& z, const torch::Tensor& v);
  /// The nearest codebook vectors of z, without gradient (the evaluation code).
  torch::Tensor Project(const torch::Tensor& z);

  /// Adds one step to the count of steps in which each code was chosen (usage [K] > 0: chosen by
  /// some token of the step's global batch; nsvq.py counts batches the same way).
  void CountUse(const torch::Tensor& usage);
  /// nsvq.py replace_unused_codebooks: codes chosen in fewer than `below` counted steps take the
  /// values of the chosen ones (in index order; when fewer than the dead, repeated and shuffled
  /// with `seed`) plus 1e-12 N(0, 1); then the counts restart. When no code was chosen enough, nothing is copied
  /// and the noise is added to every code. Returns how many codes were replaced.
  int64_t ReplaceDead(double below, uint64_t seed);

  int64_t codes() const { return codebook.size(0); }
  torch::Tensor codebook;  // [K, C]
  torch::Tensor uses;      // [K] steps in which each code was chosen since the last replacement
};
TORCH_MODULE(NoiseSubstitutionVq);

}  // namespace gdlam::model
