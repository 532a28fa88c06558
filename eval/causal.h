// Causal-intervention protocols of Appendix H: (1) single-group intervention -> response matrix M
// with Diag and Leakage, (3) the group-swap sweep. (Cross-R^2, protocol (2), is in cross_r2.h.)
// The protocols see a model only through CausalSubject, so a hand-built model whose groups are
// disjoint by construction can check them (tests/test_eval_causal.cpp).
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <functional>
#include <vector>

#include "model/gdlam_model.h"  // GdlamModel

namespace gdlam::eval {

/// One batch of held-out pairs as the protocols see it. Codes are [B, N, U]: N groups of U units.
struct CausalSubject {
  int groups = 0;
  /// D_theta(z_t, a): the predicted future feature map [B, P, F] of code a.
  std::function<torch::Tensor(const torch::Tensor& a)> decode;
  /// The code re-inferred from the pair (z_t, predicted future) [B, N, U].
  std::function<torch::Tensor(const torch::Tensor& future)> reencode;
  /// Gate_t^(i) [B, N, P] of code a.
  std::function<torch::Tensor(const torch::Tensor& a)> gates;
  /// Maps a perturbed code back onto the model's code space (GDLAM: renorm onto the sphere).
  std::function<torch::Tensor(const torch::Tensor& a)> project;
};

/// The GDLAM model on the batch whose compressed tokens are c_t [B, P, d]. Monolithic models
/// (N = 1) are split in half (Appendix H): units [0, U/2) and [U/2, U) are the two "groups", and
/// their gates are the fixed left and right halves of the token grid.
CausalSubject GdlamSubject(model::GdlamModel& m, const torch::Tensor& c_t);
/// The code a [B, N, tau, d] in the subject's [B, N', U'] layout (the half split for N = 1).
torch::Tensor SubjectCode(const torch::Tensor& a);

/// Sums over samples of M_ij (row i = responding group, column j = intervened group).
struct ResponseSums {
  int groups = 0;
  std::vector<double> sum;  // [N * N] row-major
  std::vector<double> count;  // [N] samples accumulated per column j
  explicit ResponseSums(int n = 0) : groups(n), sum(size_t(n) * size_t(n), 0.0), count(size_t(n), 0.0) {}
  double M(int i, int j) const { return count[size_t(j)] > 0 ? sum[size_t(i * groups + j)] / count[size_t(j)] : 0.0; }
  /// Diag = (1/N) sum_j M_jj; Leakage = 1/(N(N-1)) sum_{i != j} M_ij (Appendix H (1)).
  double Diag() const;
  double Leakage() const;
  std::vector<double> Matrix() const;  // [N * N] means
};

/// Appendix H (1): for code a [B, N, U] and its intervened copy a_j (group j changed), re-encode
/// the prediction of a_j and accumulate, per sample and responding group i,
///   M_ij = || Gate^(i) (.) (D(z, a') - D(z, a)) ||_2 / (|| Gate^(i) (.) D(z, a) ||_2 + eps0),
/// Gate^(i) from the unperturbed code, broadcast over features.
void AccumulateResponse(const CausalSubject& s, const torch::Tensor& a, const torch::Tensor& a_j, int j, double eps0,
                        ResponseSums* out);

/// a with group j replaced by project(a_j + sigma * noise) (noise [B, U] standard normal).
torch::Tensor NoiseIntervention(const CausalSubject& s, const torch::Tensor& a, int j, double sigma,
                                const torch::Tensor& noise);
/// a with group j taken from `donor` [B, N, U] (resampling from the marginal, or a swap).
torch::Tensor SpliceGroup(const torch::Tensor& a, const torch::Tensor& donor, int j);

/// Per-group standard deviation of codes [M, N, U]: sqrt of the mean over units of the variance.
std::vector<double> GroupStd(const torch::Tensor& codes);

}  // namespace gdlam::eval
