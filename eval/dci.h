// DCI: Disentanglement, Completeness, Informativeness (Appendix A, "DCI"; Eastwood & Williams
// 2018) from per-factor gradient-boosted trees (XGBoost C API) on the full code.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <functional>
#include <vector>

#include "eval/split.h"  // Matrix

namespace gdlam::eval {

/// Appendix A: "500 trees, max depth 6, 80/20 train/test split of the probing set".
struct DciOptions {
  int trees = 500;
  int max_depth = 6;
  double learning_rate = 0.1;   // XGBoost eta (not given in the paper)
  double train_fraction = 0.8;  // rest is the test split for Informativeness
  uint64_t seed = 0;            // the split and XGBoost's seed
  int threads = 0;              // 0 = XGBoost's default (all cores)
  std::function<void(int trees_done, int trees_total)> progress;  // optional, after every tree
};

/// D and C from an importance matrix alone (no trees), so the formulas are testable by hand.
struct DciScores {
  double disentanglement = 0;  // D: importance-weighted mean of per_unit
  double completeness = 0;     // C: importance-weighted mean of per_factor
  Eigen::VectorXd per_unit;    // [rows of R] D_i (0 for a unit with no importance)
  Eigen::VectorXd per_factor;  // [K] C_k (0 for a factor with no importance)
};

/// R [C, K] non-negative (columns normalised or zero). Conventions: K = 1 gives D = 0 (log K = 0;
/// one factor cannot be disentangled from others); C = 1 unit gives C_k = 1.
DciScores DisentanglementCompleteness(const Matrix& R);

struct DciResult {
  Matrix importance;                        // [C, K] R_ik: total gain of unit i for factor k, columns sum to 1
  double disentanglement = 0;               // D over units
  double completeness = 0;                  // C
  double group_disentanglement = 0;         // D with rows of R pooled (summed) within each group
  double informativeness_r2 = 0;            // mean test R^2 over factors with test variance > 0
  double informativeness_nmse = 0;          // mean test MSE / test variance (= 1 - R^2 per factor)
  Eigen::VectorXd per_unit_d;               // [C] D_i
  Eigen::VectorXd per_group_d;              // [G] D_g
  Eigen::VectorXd per_factor_c;             // [K] C_k
  Eigen::VectorXd per_factor_r2;            // [K] test R^2 (NaN when the factor is constant on the test split)
  Eigen::VectorXd per_factor_nmse;          // [K]
  std::vector<int> factors_without_splits;  // factors whose trees never split: zero column of R
};

/// codes [N, C], factors [N, K], group_sizes summing to C (empty = one group).
DciResult Dci(const Matrix& codes, const Matrix& factors, const std::vector<int>& group_sizes,
              const DciOptions& options = {});

}  // namespace gdlam::eval
