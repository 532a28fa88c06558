#include "eval/modularity.h"

#include <cmath>
#include <cstdint>

#include "common/error.h"  // GDLAM_CHECK, GDLAM_ASSERT

namespace gdlam::eval {

namespace {
constexpr double kEps = 1e-12;  // Appendix A: "a small epsilon for numerical stability"
}  // namespace

// Appendix A, Modularity, eq. for Mod_i.
double ModularityOfProfile(const Eigen::VectorXd& m_i) {
  const Eigen::Index K = m_i.size();
  GDLAM_ASSERT(K >= 1, "an MI profile needs at least one factor");
  Eigen::Index k_star = 0;
  const double top = m_i.maxCoeff(&k_star);
  // Convention: a unit that carries no information about any factor is not "about one factor";
  // the bare formula would give 1 - 0 / eps = 1 and reward dead units.
  if (!(top > 0)) return 0;
  // Convention: K = 1 makes the denominator 0 * top^2 + eps; one factor is trivially "at most one".
  if (K == 1) return 1;
  double off = 0;  // sum over k != k* of m_ik^2 (a loop, not |m|^2 - top^2, which can cancel below 0)
  for (Eigen::Index k = 0; k < K; ++k)
    if (k != k_star) off += m_i[k] * m_i[k];
  return 1 - off / (double(K - 1) * top * top + kEps);
}

Matrix PoolRows(const Matrix& m, const std::vector<int>& group_sizes) {
  const std::vector<int> sizes = group_sizes.empty() ? std::vector<int>{int(m.rows())} : group_sizes;
  int64_t sum = 0;
  for (int s : sizes) {
    GDLAM_CHECK(s > 0, "group sizes must be positive, found {}", s);
    sum += s;
  }
  GDLAM_CHECK(sum == m.rows(), "group sizes sum to {}, but the code has C = {} units", sum, m.rows());
  Matrix pooled = Matrix::Zero(Eigen::Index(sizes.size()), m.cols());
  Eigen::Index row = 0;
  for (size_t g = 0; g < sizes.size(); ++g) {
    pooled.row(Eigen::Index(g)) = m.middleRows(row, sizes[g]).colwise().sum();
    row += sizes[g];
  }
  return pooled;
}

// Appendix A, Modularity: Mod = (1/C) sum_i Mod_i, and the group-level version that "first pools
// m_ik within each group". We pool by summing: the group is read as one unit whose MI profile is
// the total of its units' profiles, so every unit's information counts. Mod_i is invariant to
// scaling a profile, so a mean would give the same score; a max would let one unit speak for the
// whole group and hide a second factor carried by its other units.
ModularityResult Modularity(const Matrix& m, const std::vector<int>& group_sizes) {
  GDLAM_CHECK(m.rows() > 0 && m.cols() > 0, "modularity: the MI matrix is empty ({} x {})", m.rows(), m.cols());
  ModularityResult r;
  r.per_unit.resize(m.rows());
  for (Eigen::Index i = 0; i < m.rows(); ++i) r.per_unit[i] = ModularityOfProfile(m.row(i).transpose());
  r.unit_score = r.per_unit.mean();
  const Matrix pooled = PoolRows(m, group_sizes);
  r.per_group.resize(pooled.rows());
  for (Eigen::Index g = 0; g < pooled.rows(); ++g) r.per_group[g] = ModularityOfProfile(pooled.row(g).transpose());
  r.group_score = r.per_group.mean();
  return r;
}

}  // namespace gdlam::eval
