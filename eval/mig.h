// Mutual Information Gap (Appendix A, "Mutual Information Gap (MIG)"; Chen et al. 2018): per
// factor, how far the most informative code unit stands above the runner-up, in units of H(f_k).
#pragma once

#include <Eigen/Core>
#include <vector>

#include "eval/split.h"  // Matrix

namespace gdlam::eval {

struct MigResult {
  double score = 0;            // mean of per_factor over the factors not skipped
  Eigen::VectorXd per_factor;  // [K] MIG_k; NaN for a skipped factor
  std::vector<int> skipped;    // factors with H(f_k) = 0 (constant on the probing set)
};

/// m [C, K] in nats (MutualInformationMatrix), factor_entropy [K] in nats (FactorEntropies).
/// With one unit the runner-up is 0. A UserError if every factor is constant.
MigResult Mig(const Matrix& m, const Eigen::VectorXd& factor_entropy);

}  // namespace gdlam::eval
