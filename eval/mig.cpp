#include "eval/mig.h"

#include <algorithm>
#include <functional>
#include <limits>
#include <vector>

#include "common/error.h"  // GDLAM_CHECK

namespace gdlam::eval {

// Appendix A, MIG: MIG_k = (m_(1)k - m_(2)k) / H(f_k), MIG = (1/K) sum_k MIG_k.
MigResult Mig(const Matrix& m, const Eigen::VectorXd& factor_entropy) {
  GDLAM_CHECK(m.rows() > 0 && m.cols() > 0, "MIG: the MI matrix is empty ({} x {})", m.rows(), m.cols());
  GDLAM_CHECK(factor_entropy.size() == m.cols(), "MIG: {} factor entropies for an MI matrix of {} factors",
              factor_entropy.size(), m.cols());
  MigResult r;
  r.per_factor = Eigen::VectorXd::Constant(m.cols(), std::numeric_limits<double>::quiet_NaN());
  double sum = 0;
  int scored = 0;
  for (Eigen::Index k = 0; k < m.cols(); ++k) {
    // A constant factor has nothing to encode and MIG_k = 0 / 0: skip it (listed for the report)
    // rather than count it as 0 or 1.
    if (!(factor_entropy[k] > 0)) {
      r.skipped.push_back(int(k));
      continue;
    }
    std::vector<double> col(m.col(k).data(), m.col(k).data() + m.rows());
    std::partial_sort(col.begin(), col.begin() + std::min<size_t>(2, col.size()), col.end(), std::greater<double>());
    const double first = col[0];
    const double second = col.size() > 1 ? col[1] : 0.0;  // one unit: no runner-up
    r.per_factor[k] = (first - second) / factor_entropy[k];
    sum += r.per_factor[k];
    ++scored;
  }
  GDLAM_CHECK(scored > 0, "MIG: all {} factors are constant on the probing set (H(f_k) = 0); nothing to score",
              m.cols());
  r.score = sum / scored;
  return r;
}

}  // namespace gdlam::eval
