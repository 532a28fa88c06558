// Modularity (Appendix A, "Modularity"; Ridgeway & Mozer 2018): is each code unit informative
// about at most one factor? Unit level, and group level for grouped codes (the Table 1 number).
#pragma once

#include <Eigen/Core>
#include <vector>

#include "eval/split.h"  // Matrix

namespace gdlam::eval {

struct ModularityResult {
  double unit_score = 0;      // Mod: mean of per_unit
  double group_score = 0;     // mean of per_group
  Eigen::VectorXd per_unit;   // [C] Mod_i
  Eigen::VectorXd per_group;  // [G] Mod_g on the pooled MI profile of group g
};

/// Mod_i = 1 - sum_{k != k*} m_ik^2 / ((K - 1) m_ik*^2 + eps) for one MI profile m_i [K].
/// Conventions: a profile whose largest MI is 0 scores 0; with K = 1 a profile scores 1 when
/// its MI is > 0 (it is trivially about one factor), else 0.
double ModularityOfProfile(const Eigen::VectorXd& m_i);

/// m [C, K] (m_ik = I(z_i; f_k), any unit), group_sizes summing to C (empty = one group).
ModularityResult Modularity(const Matrix& m, const std::vector<int>& group_sizes);

/// Rows of m [C, K] summed within each group: [G, K]. Shared with DCI's group-level D.
Matrix PoolRows(const Matrix& m, const std::vector<int>& group_sizes);

}  // namespace gdlam::eval
