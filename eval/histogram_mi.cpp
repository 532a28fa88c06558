#include "eval/histogram_mi.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <string>
#include <unordered_map>

#include "common/error.h"  // GDLAM_CHECK, GDLAM_ASSERT

namespace gdlam::eval {

namespace {

// Dense ids 0..n-1 for arbitrary integer labels, and the number of distinct labels.
std::vector<int> Densify(const std::vector<int>& labels, int* distinct) {
  std::vector<int> values = labels;
  std::sort(values.begin(), values.end());
  values.erase(std::unique(values.begin(), values.end()), values.end());
  std::vector<int> ids(labels.size());
  for (size_t i = 0; i < labels.size(); ++i)
    ids[i] = int(std::lower_bound(values.begin(), values.end(), labels[i]) - values.begin());
  *distinct = int(values.size());
  return ids;
}

// -sum (c/N) log(c/N) over the counts of a sorted key sequence.
template <typename T>
double EntropyOfSorted(const std::vector<T>& sorted) {
  const double n = double(sorted.size());
  double h = 0;
  for (size_t i = 0; i < sorted.size();) {
    size_t j = i;
    while (j < sorted.size() && sorted[j] == sorted[i]) ++j;
    const double p = double(j - i) / n;
    h -= p * std::log(p);
    i = j;
  }
  return h;
}

void CheckSameRows(const Matrix& codes, const Matrix& factors) {
  GDLAM_CHECK(codes.rows() == factors.rows() && codes.rows() > 0,
              "codes have {} samples but factors have {}; expected the same positive number", codes.rows(),
              factors.rows());
}

}  // namespace

// Appendix A: "20 equal-frequency bins per continuous variable"; few-valued variables (the
// gripper factor) are kept categorical, since rank-binning a binary variable would only relabel it.
std::vector<int> Discretize(const Eigen::VectorXd& x, int bins) {
  GDLAM_CHECK(bins >= 2, "histogram bins = {}, expected >= 2", bins);
  const int n = int(x.size());
  for (int i = 0; i < n; ++i)
    GDLAM_CHECK(std::isfinite(x[i]), "value {} at sample {} is not finite; cannot discretise it", x[i], i);
  std::vector<int> order(static_cast<size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) { return x[a] < x[b]; });

  int distinct = 0;
  for (int r = 0; r < n; ++r)
    if (r == 0 || x[order[size_t(r)]] != x[order[size_t(r - 1)]]) ++distinct;

  std::vector<int> labels(static_cast<size_t>(n));
  int block_start = 0;  // sorted position of the first value of the current tie block
  int block_id = -1;    // index of the current distinct value
  for (int r = 0; r < n; ++r) {
    if (r == 0 || x[order[size_t(r)]] != x[order[size_t(r - 1)]]) {
      block_start = r;
      ++block_id;
    }
    labels[size_t(order[size_t(r)])] =
        distinct <= bins ? block_id : int(int64_t(block_start) * bins / n);  // tie rule: first rank of the block
  }
  return labels;
}

double Entropy(const std::vector<int>& labels) {
  if (labels.empty()) return 0;
  std::vector<int> sorted = labels;
  std::sort(sorted.begin(), sorted.end());
  return EntropyOfSorted(sorted);
}

// I(a; b) = sum_ab p_ab log(p_ab / (p_a p_b)), from integer counts so that exact independence
// gives log(1) = 0 exactly.
double MutualInformation(const std::vector<int>& a, const std::vector<int>& b) {
  GDLAM_ASSERT(a.size() == b.size(), "labellings of {} and {} samples", a.size(), b.size());
  if (a.empty()) return 0;
  int na = 0, nb = 0;
  const std::vector<int> da = Densify(a, &na);
  const std::vector<int> db = Densify(b, &nb);
  std::vector<int64_t> count_a(size_t(na), 0), count_b(size_t(nb), 0);
  std::vector<int64_t> joint(a.size());
  for (size_t i = 0; i < a.size(); ++i) {
    ++count_a[size_t(da[i])];
    ++count_b[size_t(db[i])];
    joint[i] = int64_t(da[i]) * nb + db[i];
  }
  std::sort(joint.begin(), joint.end());
  const double n = double(a.size());
  double mi = 0;
  for (size_t i = 0; i < joint.size();) {
    size_t j = i;
    while (j < joint.size() && joint[j] == joint[i]) ++j;
    const double c_ab = double(j - i);
    const double c_a = double(count_a[size_t(joint[i] / nb)]);
    const double c_b = double(count_b[size_t(joint[i] % nb)]);
    mi += c_ab / n * std::log(c_ab * n / (c_a * c_b));
    i = j;
  }
  return mi;
}

// Appendix A, Notation / Modularity: m_ik = I(z_i; f_k) with the histogram estimator.
Matrix MutualInformationMatrix(const Matrix& codes, const Matrix& factors, int bins) {
  CheckSameRows(codes, factors);
  std::vector<std::vector<int>> f_labels;
  for (Eigen::Index k = 0; k < factors.cols(); ++k) f_labels.push_back(Discretize(factors.col(k), bins));
  Matrix m(codes.cols(), factors.cols());
  for (Eigen::Index i = 0; i < codes.cols(); ++i) {
    const std::vector<int> z_labels = Discretize(codes.col(i), bins);
    for (Eigen::Index k = 0; k < factors.cols(); ++k) m(i, k) = MutualInformation(z_labels, f_labels[size_t(k)]);
  }
  return m;
}

// Appendix A, MIG: H(f_k) "estimated from its empirical histogram", with the same bins as m_ik.
Eigen::VectorXd FactorEntropies(const Matrix& factors, int bins) {
  Eigen::VectorXd h(factors.cols());
  for (Eigen::Index k = 0; k < factors.cols(); ++k) h[k] = Entropy(Discretize(factors.col(k), bins));
  return h;
}

// Appendix B, Estimator protocol: the empirical Shannon entropy of the quantised codes.
CodeEntropyResult CodeEntropy(const Matrix& codes, int bins) {
  GDLAM_CHECK(bins >= 2 && bins <= 65535, "code entropy bins = {}, expected 2..65535", bins);
  GDLAM_CHECK(codes.rows() > 0 && codes.cols() > 0, "code entropy: the code matrix is empty ({} x {})", codes.rows(),
              codes.cols());
  const Eigen::Index n = codes.rows(), c = codes.cols();
  std::vector<uint16_t> q(size_t(n * c));  // [n][c] bin of each sample and unit
  CodeEntropyResult out;
  out.per_unit_bits.resize(c);
  for (Eigen::Index i = 0; i < c; ++i) {
    const double lo = codes.col(i).minCoeff(), hi = codes.col(i).maxCoeff();
    GDLAM_CHECK(std::isfinite(lo) && std::isfinite(hi), "code entropy: unit {} holds a non-finite value", i);
    std::vector<int> labels(size_t(n), 0);
    // numpy.histogram's convention: bins closed on the left, the last one also on the right.
    if (hi > lo)
      for (Eigen::Index s = 0; s < n; ++s)
        labels[size_t(s)] = std::min(bins - 1, int(std::floor((codes(s, i) - lo) / (hi - lo) * bins)));
    for (Eigen::Index s = 0; s < n; ++s) q[size_t(s * c + i)] = uint16_t(labels[size_t(s)]);
    out.per_unit_bits[i] = Entropy(labels) / std::log(2.0);
  }
  out.mean_unit_bits = out.per_unit_bits.mean();

  // Exact grouping of identical bin vectors: the key is the vector's bytes, so hash collisions
  // cannot merge two different codes.
  std::unordered_map<std::string, int64_t> counts;
  for (Eigen::Index s = 0; s < n; ++s)
    ++counts[std::string(reinterpret_cast<const char*>(q.data() + s * c), size_t(c) * sizeof(uint16_t))];
  double h = 0;
  for (const auto& kv : counts) {
    const double p = double(kv.second) / double(n);
    h -= p * std::log2(p);
  }
  out.joint_bits = h;
  out.joint_cap_bits = std::log2(double(n));
  out.distinct_codes = int(counts.size());
  return out;
}

}  // namespace gdlam::eval
