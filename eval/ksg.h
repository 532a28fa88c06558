// KSG mutual information (Appendix B, "MI via three complementary estimators", (i); Kraskov,
// Stoegbauer & Grassberger 2004, algorithm 1) between latent actions z and net actions a, in bits.
#pragma once

#include <Eigen/Core>
#include <cstdint>

#include "eval/split.h"  // Matrix

namespace gdlam::eval {

/// How neighbours are found. kAuto: nanoflann k-d trees for spaces of at most kKdTreeMaxDim
/// dimensions, brute force over a contiguous float buffer above (where k-d trees degrade).
enum class KsgSearch { kAuto, kBruteForce, kKdTree };

struct KsgOptions {
  int k = 5;                 // Appendix B: "k = 5 neighbors throughout"
  int projection_dim = 256;  // Appendix B: z~ = W z in R^256
  uint64_t seed = 0;         // seeds W
  KsgSearch search = KsgSearch::kAuto;
};

/// What KsgPrepare hands to the estimator, and what the report saves.
struct KsgInputs {
  Matrix z;           // [N, D or C] standardised (projected and re-standardised when `projected`)
  Matrix a;           // [N, A] standardised
  Matrix projection;  // [C, D] W used (z~ = z_std W); empty when not projected
  bool projected = false;
};

/// Appendix B preprocessing: per-dimension standardisation of z and a (a constant column becomes
/// 0); when C > projection_dim, a seeded Gaussian W [C, D], W_ij ~ N(0, 1/D), then the projected
/// columns are re-standardised; when C <= projection_dim, no projection (it could only lose
/// information and would not lower the dimension).
KsgInputs KsgPrepare(const Matrix& z, const Matrix& a, const KsgOptions& options = {});

/// KSG algorithm 1 on already prepared x [N, dx], y [N, dy], max-norm, in bits:
/// psi(k) + psi(N) - <psi(n_x + 1) + psi(n_y + 1)>, n_x = #{j != i : |x_j - x_i|_inf < eps_i},
/// eps_i = the distance to the k-th joint neighbour. No clipping at 0, no jitter.
double KsgMutualInformation(const Matrix& x, const Matrix& y, int k = 5, KsgSearch search = KsgSearch::kAuto);

struct KsgResult {
  double mi_bits = 0;
  KsgInputs inputs;  // for saving W and checking what was estimated on
};

/// KsgPrepare then KsgMutualInformation: z [N, C], a [N, A].
KsgResult Ksg(const Matrix& z, const Matrix& a, const KsgOptions& options = {});

/// The digamma function psi(x) for x > 0 (recurrence up to x >= 10, then the asymptotic series).
double Digamma(double x);

/// Dimension up to which kAuto uses a k-d tree. Measured at N = 5000 (whole estimate, x and a of
/// d dims each, one core): k-d tree 0.14 s vs brute 0.52 s at d = 3, 0.41 vs 0.56 at d = 4,
/// 0.69 vs 0.62 at d = 5, 0.90 vs 0.63 at d = 6; 8.1 s vs 2.4 s for a 256-D code and 7-D a.
constexpr int kKdTreeMaxDim = 8;

}  // namespace gdlam::eval
