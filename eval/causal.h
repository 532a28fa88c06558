// Causal-intervention protocols of Appendix H: (1) single-group intervention -> response matrix M
// with Diag and Leakage, (3) the group-swap sweep. (Cross-R^2, protocol (2), is in cross_r2.h.)
// The protocols see a model only through CausalSubject, so a hand-built model whose groups are
// disjoint by construction can check them (tests/test_eval_causal.cpp).
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "eval/device_reads.h"          // DeviceReads
#include "model/latent_action_model.h"  // LatentActionModel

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

/// What ModelSubject's gates are: "model" (the model's own, N >= 2), or for a monolithic code
/// (Appendix H) "fixed half split" or "half split of the decoder's attention to the code".
std::string GateKind(const model::LatentActionModel& m);

/// A model of any family on the batch whose current states are `frame` [B, P, F] (GDLAM: the
/// compressed tokens c_t). Monolithic models (N = 1) are split in half (Appendix H): units
/// [0, U/2) and [U/2, U) are the two "groups", and their gates are the fixed left and right
/// halves of the token grid, each weighted by the code's decoder attention map where the
/// family's decoder attends to the code (LatentActionModel::CodeAttention).
CausalSubject ModelSubject(model::LatentActionModel& m, const torch::Tensor& frame);
/// The code a [B, N, tau, d] in the subject's [B, N', U'] layout (the half split for N = 1).
torch::Tensor SubjectCode(const torch::Tensor& a);

/// Sums over samples of M_ij (row i = responding group, column j = intervened group), in two
/// readings of Appendix H (1) (DESIGN 8):
///  - literal: D(z, a') - D(z, a), a' the code re-encoded from the intervened prediction and a the
///    code of the true pair. With no intervention at all it is not 0 but the round-trip error
///    || D(z, E(z, D(z, a))) - D(z, a) ||, the same for every j: the "floor".
///  - from the round trip: D(z, a') - D(z, a'_0), a'_0 = E(z, D(z, a)) the unintervened code
///    through the same decode and re-encode, so that no intervention gives M = 0.
struct ResponseSums {
  int groups = 0;
  std::vector<double> sum;     // [N * N] row-major, literal
  std::vector<double> sum_rt;  // [N * N] row-major, from the round trip
  std::vector<double> count;   // [N] samples accumulated per column j
  std::vector<double> floor;   // [N] round-trip error per responding group i, summed per call
  double floor_count = 0;      // samples in `floor` (every call adds its batch)
  explicit ResponseSums(int n = 0)
      : groups(n), sum(size_t(n) * size_t(n), 0.0), sum_rt(sum), count(size_t(n), 0.0), floor(size_t(n), 0.0) {}
  double M(int i, int j) const { return Mean(sum, i, j); }
  double MFromRoundTrip(int i, int j) const { return Mean(sum_rt, i, j); }
  /// Diag = (1/N) sum_j M_jj; Leakage = 1/(N(N-1)) sum_{i != j} M_ij (Appendix H (1)).
  double Diag() const { return DiagOf(sum); }
  double Leakage() const { return LeakageOf(sum); }
  double DiagFromRoundTrip() const { return DiagOf(sum_rt); }
  double LeakageFromRoundTrip() const { return LeakageOf(sum_rt); }
  std::vector<double> Matrix() const { return MatrixOf(sum); }  // [N * N] means
  std::vector<double> MatrixFromRoundTrip() const { return MatrixOf(sum_rt); }
  std::vector<double> Floor() const;  // [N] mean round-trip error per responding group

 private:
  double Mean(const std::vector<double>& s, int i, int j) const {
    return count[size_t(j)] > 0 ? s[size_t(i * groups + j)] / count[size_t(j)] : 0.0;
  }
  double DiagOf(const std::vector<double>& s) const;
  double LeakageOf(const std::vector<double>& s) const;
  std::vector<double> MatrixOf(const std::vector<double>& s) const;
};

/// Appendix H (1): for code a [B, N, U] and its intervened copy a_j (group j changed), re-encode
/// the prediction of a_j and accumulate, per sample and responding group i,
///   M_ij = || Gate^(i) (.) (D(z, a') - D(z, a)) ||_2 / (|| Gate^(i) (.) D(z, a) ||_2 + eps0),
/// Gate^(i) from the unperturbed code, broadcast over features; the same with D(z, a'_0) in place
/// of D(z, a) (from the round trip), and the floor with D(z, a'_0) in place of D(z, a').
/// The sums land in `out` through `reads` (at once on the CPU, at reads->Wait() on a GPU).
void AccumulateResponse(const CausalSubject& s, const torch::Tensor& a, const torch::Tensor& a_j, int j, double eps0,
                        ResponseSums* out, DeviceReads* reads);

/// a with group j replaced by project(a_j + sigma * noise) (noise [B, U] standard normal).
torch::Tensor NoiseIntervention(const CausalSubject& s, const torch::Tensor& a, int j, double sigma,
                                const torch::Tensor& noise);
/// a with group j taken from `donor` [B, N, U] (resampling from the marginal, or a swap).
torch::Tensor SpliceGroup(const torch::Tensor& a, const torch::Tensor& donor, int j);

/// Per-group standard deviation of codes [M, N, U]: sqrt of the mean over units of the variance.
std::vector<double> GroupStd(const torch::Tensor& codes);

}  // namespace gdlam::eval
