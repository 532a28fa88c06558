// What every evaluation estimator shares: the sample matrix type and seeded splits of the
// held-out samples (Appendix A: 80/20 for DCI; Appendix B: train / validation / test).
#pragma once

#include <Eigen/Core>

#include <cstdint>
#include <string>
#include <vector>

namespace gdlam::eval {

/// Samples in rows: codes [N, C], factors [N, K].
using Matrix = Eigen::MatrixXd;

struct Split {
  std::vector<int> train, val, test;  // row indices, each sorted ascending
};

/// A seeded permutation of 0..n-1 (own Fisher-Yates over mt19937_64, so the same seed gives the
/// same order with any standard library).
std::vector<int> Permutation(int n, uint64_t seed);

/// Splits n rows into train / validation / test by fractions (test = the rest). Each part must
/// get at least `min_per_part` rows, else a UserError naming `what` and the counts.
Split RandomSplit(int n, double train_fraction, double val_fraction, uint64_t seed, const std::string& what,
                  int min_per_part = 2);

/// The rows `idx` of m.
Matrix Rows(const Matrix& m, const std::vector<int>& idx);

/// [rows, cols] of N(0, 1) from `seed`, the same with any standard library (Box-Muller over
/// mt19937_64's raw bits).
Matrix GaussianMatrix(Eigen::Index rows, Eigen::Index cols, uint64_t seed);

/// A 0/1 mask [n] of the rows in `idx` (for report files that let others reproduce a split).
std::vector<float> Mask(int n, const std::vector<int>& idx);

}  // namespace gdlam::eval
