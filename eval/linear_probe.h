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

  /// z_train [N, C], a_train [N, A]; d = min(components, C, N - 1).
  static LinearProbe Fit(const Matrix& z_train, const Matrix& a_train, int components = 128);

  /// a^ [N, A] for z [N, C] (C as at Fit, else a UserError).
  Matrix Predict(const Matrix& z) const;

  int num_components() const { return int(components.cols()); }
};

/// sum over samples and action dims of (a - a^)^2 / N, divided by the sum of the per-dimension
/// population variances of THIS split's a; predicting this split's mean gives exactly 1.
double Nmse(const LinearProbe& probe, const Matrix& z, const Matrix& a);

}  // namespace gdlam::eval
