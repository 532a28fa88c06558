// Linear probe NMSE (Appendix B, "Linear probing"): PCA to 128 components on the train split, one
// affine layer a^ = W z + b by least squares, NMSE = E||a - a^||^2 / Var(a) on a held-out split.
// The fitted probe is an object so the same PCA and weights can score a second (OOD) dataset.
#pragma once

#include <Eigen/Core>

#include "eval/split.h"  // Matrix

namespace gdlam::eval {

struct LinearProbe {
  Eigen::RowVectorXd mean;  // [C] train mean of z (PCA centre)
  Matrix components;        // [C, d] principal directions, by decreasing train variance
  Matrix weight;            // [d, A] affine map on the PCA scores
  Eigen::RowVectorXd bias;  // [A]

  /// z_train [N, C], a_train [N, A]; d = Components(components, N, C).
  static LinearProbe Fit(const Matrix& z_train, const Matrix& a_train, int components = 128);

  /// The PCA size used: min(requested, C, max(1, floor(N / 4))). Appendix B's 128 needs at least
  /// 512 train pairs; with fewer, a least-squares fit of d + 1 coefficients per action dim on
  /// barely more samples interpolates the train split, and its held-out NMSE amplifies rounding
  /// (measured: OOD NMSE in the hundreds, moved by 1e-2 by last-bit changes of the codes). Four
  /// samples per coefficient keeps the estimate a measurement; the report says when it applied.
  static int Components(int requested, int64_t train_rows, int64_t units);

  /// a^ [N, A] for z [N, C] (C as at Fit, else a UserError).
  Matrix Predict(const Matrix& z) const;

  int num_components() const { return int(components.cols()); }
};

/// sum over samples and action dims of (a - a^)^2 / N, divided by the sum of the per-dimension
/// population variances of THIS split's a; predicting this split's mean gives exactly 1.
double Nmse(const LinearProbe& probe, const Matrix& z, const Matrix& a);

}  // namespace gdlam::eval
