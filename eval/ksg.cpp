#include "eval/ksg.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <nanoflann.hpp>  // KDTreeSingleIndexAdaptor, KNNResultSet, SearchParams
#include <random>
#include <vector>

#include "common/error.h"  // GDLAM_CHECK, GDLAM_ASSERT

namespace gdlam::eval {

namespace {

// ---- Distances over contiguous float rows -------------------------------------------------------

// max_d |a_d - b_d|. Eight independent running maxima let the compiler keep them in SIMD registers.
inline float MaxAbsDiff(const float* a, const float* b, int d) {
  float m[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  int j = 0;
  for (; j + 8 <= d; j += 8)
    for (int l = 0; l < 8; ++l) m[l] = std::max(m[l], std::fabs(a[j + l] - b[j + l]));
  for (; j < d; ++j) m[0] = std::max(m[0], std::fabs(a[j] - b[j]));
  return std::max(std::max(std::max(m[0], m[1]), std::max(m[2], m[3])),
                  std::max(std::max(m[4], m[5]), std::max(m[6], m[7])));
}

// Like MaxAbsDiff, but may stop early once the running maximum reaches `bound`: the result is
// exact when it is < bound and some value >= bound otherwise, which is all the callers compare.
inline float MaxAbsDiffBounded(const float* a, const float* b, int d, float bound) {
  constexpr int kBlock = 64;
  float m = 0;
  for (int j = 0; j < d; j += kBlock) {
    m = std::max(m, MaxAbsDiff(a + j, b + j, std::min(kBlock, d - j)));
    if (m >= bound) return m;
  }
  return m;
}

struct FloatRows {
  std::vector<float> data;  // [n][dim]
  int n = 0, dim = 0;
  const float* row(int i) const { return data.data() + size_t(i) * size_t(dim); }

  // nanoflann dataset interface.
  size_t kdtree_get_point_count() const { return size_t(n); }
  float kdtree_get_pt(uint32_t idx, size_t d) const { return data[size_t(idx) * size_t(dim) + d]; }
  template <class BBox>
  bool kdtree_get_bbox(BBox&) const {
    return false;
  }
};

FloatRows ToFloatRows(const Matrix& a, const Matrix* b = nullptr) {
  FloatRows r;
  r.n = int(a.rows());
  r.dim = int(a.cols() + (b ? b->cols() : 0));
  r.data.resize(size_t(r.n) * size_t(r.dim));
  for (int i = 0; i < r.n; ++i) {
    float* out = r.data.data() + size_t(i) * size_t(r.dim);
    for (Eigen::Index c = 0; c < a.cols(); ++c) *out++ = float(a(i, c));
    if (b)
      for (Eigen::Index c = 0; c < b->cols(); ++c) *out++ = float((*b)(i, c));
  }
  return r;
}

// ---- nanoflann with the max-norm ----------------------------------------------------------------

// nanoflann prunes a subtree when the SUM over dimensions of accum_dist(gap_d) exceeds the worst
// distance (right for L1 and squared L2). For the max-norm the true lower bound is max_d gap_d, and
// a sum of gaps can exceed it, which would prune live branches. So the tree works in the 4th power:
// evalMetric = (max_d |a_d - b_d|)^4, accum_dist = gap^4 / dim, and sum_d gap_d^4 / dim <= max_d
// gap_d^4 for any gaps: a valid bound, looser than the max only by a factor dim^(1/4) in distance
// (gap / dim in the first power would lose a factor dim). 1 - 1e-5 covers the float rounding of a
// leaf's |a - b| against the double-precision gap to the cut (4 x 6e-8 relative). In double, the
// 4th power of distinct float distances stays distinct and exact enough to order them, so
// "dist^4 < eps^4" is the same test as "dist < eps" and the results equal brute force (tested).
inline double Pow4(double v) {
  const double s = v * v;
  return s * s;
}

struct ChebyshevAdaptor {
  using ElementType = float;
  using DistanceType = double;
  const FloatRows& data_source;
  double gap_scale;
  explicit ChebyshevAdaptor(const FloatRows& ds) : data_source(ds), gap_scale((1.0 - 1e-5) / double(ds.dim)) {}
  double evalMetric(const float* a, uint32_t b_idx, size_t size, double = -1) const {
    return Pow4(MaxAbsDiff(a, data_source.row(int(b_idx)), int(size)));
  }
  template <typename U, typename V>
  double accum_dist(U a, V b, size_t) const {
    return Pow4(std::fabs(double(a) - double(b))) * gap_scale;
  }
};

using ChebyshevTree = nanoflann::KDTreeSingleIndexAdaptor<ChebyshevAdaptor, FloatRows, -1, uint32_t>;

// A radius "search" that only counts points strictly inside (nanoflann's leaf test is dist < radius);
// radius and distances in the tree's 4th-power units.
class CountWithin {
 public:
  explicit CountWithin(double radius) : radius_(radius) {}
  void init() {}
  void clear() { count_ = 0; }
  size_t size() const { return count_; }
  bool full() const { return true; }
  bool addPoint(double dist, uint32_t) {
    if (dist < radius_) ++count_;
    return true;
  }
  double worstDist() const { return radius_; }

 private:
  double radius_;
  size_t count_ = 0;
};

// ---- The two halves of KSG algorithm 1 ----------------------------------------------------------

// eps_i: max-norm distance in the joint space (x, y) to the k-th nearest other point, by k-d tree
// over the joint rows.
std::vector<float> KthJointDistanceKdTree(const FloatRows& joint, int k) {
  ChebyshevTree tree(joint.dim, joint);
  std::vector<float> eps(static_cast<size_t>(joint.n));
  std::vector<uint32_t> idx(size_t(k + 1));
  std::vector<double> dist4(size_t(k + 1));
  for (int i = 0; i < joint.n; ++i) {
    // k + 1 neighbours include the point itself at distance 0, so the (k+1)-th smallest distance
    // is the k-th over the others, whichever of several duplicates is returned. eps is recomputed
    // in float from that neighbour, so it is bit-identical to the brute-force value.
    const size_t got = tree.knnSearch(joint.row(i), size_t(k + 1), idx.data(), dist4.data());
    GDLAM_ASSERT(got == size_t(k + 1), "k-d tree returned {} of {} neighbours", got, k + 1);
    eps[size_t(i)] = MaxAbsDiff(joint.row(i), joint.row(int(idx[size_t(k)])), joint.dim);
  }
  return eps;
}

// The same by brute force over the separate x and y rows.
std::vector<float> KthJointDistanceBrute(const FloatRows& x, const FloatRows& y, int k) {
  const int n = x.n;
  std::vector<float> eps(static_cast<size_t>(n));
  std::vector<float> best(static_cast<size_t>(k));  // ascending k smallest joint distances so far
  for (int i = 0; i < n; ++i) {
    std::fill(best.begin(), best.end(), std::numeric_limits<float>::infinity());
    for (int j = 0; j < n; ++j) {
      if (j == i) continue;
      const float worst = best[size_t(k - 1)];
      // The low-dimensional y first: when it alone reaches the current k-th distance, the joint
      // max-norm does too and the wide x need not be read.
      const float dy = MaxAbsDiffBounded(y.row(i), y.row(j), y.dim, worst);
      if (dy >= worst) continue;
      const float d = std::max(dy, MaxAbsDiffBounded(x.row(i), x.row(j), x.dim, worst));
      if (d >= worst) continue;
      int p = k - 1;
      while (p > 0 && best[size_t(p - 1)] > d) {
        best[size_t(p)] = best[size_t(p - 1)];
        --p;
      }
      best[size_t(p)] = d;
    }
    eps[size_t(i)] = best[size_t(k - 1)];
  }
  return eps;
}

// n_i = #{j != i : |v_j - v_i|_inf < eps_i} in one marginal space (strict, as in algorithm 1).
std::vector<int> CountStrictlyWithinKdTree(const FloatRows& v, const std::vector<float>& eps) {
  ChebyshevTree tree(v.dim, v);
  std::vector<int> counts(static_cast<size_t>(v.n), 0);
  for (int i = 0; i < v.n; ++i) {
    CountWithin result(Pow4(eps[size_t(i)]));
    result.clear();
    tree.findNeighbors(result, v.row(i), nanoflann::SearchParams());
    // The point itself (distance 0) is inside whenever eps_i > 0.
    counts[size_t(i)] = int(result.size()) - (eps[size_t(i)] > 0 ? 1 : 0);
  }
  return counts;
}

std::vector<int> CountStrictlyWithinBrute(const FloatRows& v, const std::vector<float>& eps) {
  std::vector<int> counts(static_cast<size_t>(v.n), 0);
  for (int i = 0; i < v.n; ++i) {
    const float e = eps[size_t(i)];
    for (int j = 0; j < v.n; ++j)
      if (j != i && MaxAbsDiffBounded(v.row(i), v.row(j), v.dim, e) < e) ++counts[size_t(i)];
  }
  return counts;
}

bool UseKdTree(KsgSearch search, int dim) {
  return search == KsgSearch::kKdTree || (search == KsgSearch::kAuto && dim <= kKdTreeMaxDim);
}

// Per-column (x - mean) / std with the population std; a constant column becomes 0, since it
// carries no information and must not turn into NaN.
Matrix Standardize(const Matrix& m) {
  Matrix out = m.rowwise() - m.colwise().mean();
  for (Eigen::Index c = 0; c < out.cols(); ++c) {
    const double sd = std::sqrt(out.col(c).squaredNorm() / double(out.rows()));
    if (sd > 0)
      out.col(c) /= sd;
    else
      out.col(c).setZero();
  }
  return out;
}

}  // namespace

double Digamma(double x) {
  GDLAM_ASSERT(x > 0 && std::isfinite(x), "Digamma({}) is only defined here for finite x > 0", x);
  double shift = 0;
  while (x < 10) {  // psi(x) = psi(x + 1) - 1 / x
    shift -= 1 / x;
    x += 1;
  }
  // psi(x) ~ ln x - 1/(2x) - sum_n B_2n / (2n x^2n) through n = 7; the first omitted term,
  // 3617 / (8160 x^16), is < 5e-17 at x >= 10.
  const double f = 1 / (x * x);
  const double series =
      f *
      (-1.0 / 12 +
       f * (1.0 / 120 + f * (-1.0 / 252 + f * (1.0 / 240 + f * (-1.0 / 132 + f * (691.0 / 32760 + f * (-1.0 / 12)))))));
  return shift + std::log(x) - 0.5 / x + series;
}

// Appendix B, (i) KSG: Kraskov et al. 2004, algorithm 1, with the max-norm in every space.
double KsgMutualInformation(const Matrix& x, const Matrix& y, int k, KsgSearch search) {
  GDLAM_CHECK(x.rows() == y.rows(), "KSG: z has {} samples but a has {}", x.rows(), y.rows());
  GDLAM_CHECK(k >= 1 && x.rows() > k, "KSG: k = {} needs more than k samples, found {}", k, x.rows());
  GDLAM_CHECK(x.cols() > 0 && y.cols() > 0, "KSG: z has {} columns and a has {}; both need at least one", x.cols(),
              y.cols());
  GDLAM_CHECK(x.allFinite() && y.allFinite(), "KSG: z or a holds a non-finite value");
  const int n = int(x.rows());
  const FloatRows xf = ToFloatRows(x), yf = ToFloatRows(y);
  const std::vector<float> eps = UseKdTree(search, xf.dim + yf.dim) ? KthJointDistanceKdTree(ToFloatRows(x, &y), k)
                                                                    : KthJointDistanceBrute(xf, yf, k);
  const std::vector<int> nx =
      UseKdTree(search, xf.dim) ? CountStrictlyWithinKdTree(xf, eps) : CountStrictlyWithinBrute(xf, eps);
  const std::vector<int> ny =
      UseKdTree(search, yf.dim) ? CountStrictlyWithinKdTree(yf, eps) : CountStrictlyWithinBrute(yf, eps);
  double mean = 0;
  for (int i = 0; i < n; ++i) mean += Digamma(nx[size_t(i)] + 1) + Digamma(ny[size_t(i)] + 1);
  mean /= n;
  return (Digamma(k) + Digamma(n) - mean) / std::log(2.0);
}

// Appendix B, (i): "after per-dimension standardization ... a fixed random Gaussian projection
// W ~ N(0, I), z~ = W z in R^256". The paper's N(0, I) and our N(0, 1/D) differ by one scale
// factor, which the re-standardisation removes; we project only when C > D because for C <= D the
// map cannot reduce dimension and only risks losing information.
KsgInputs KsgPrepare(const Matrix& z, const Matrix& a, const KsgOptions& o) {
  GDLAM_CHECK(z.rows() == a.rows(), "KSG: z has {} samples but a has {}", z.rows(), a.rows());
  GDLAM_CHECK(o.projection_dim >= 1, "KSG: projection_dim = {}, expected >= 1", o.projection_dim);
  KsgInputs in;
  in.z = Standardize(z);
  in.a = Standardize(a);
  if (z.cols() > o.projection_dim) {
    in.projection = GaussianMatrix(z.cols(), o.projection_dim, o.seed) / std::sqrt(double(o.projection_dim));
    in.z = Standardize(in.z * in.projection);
    in.projected = true;
  }
  return in;
}

KsgResult Ksg(const Matrix& z, const Matrix& a, const KsgOptions& o) {
  KsgResult r;
  r.inputs = KsgPrepare(z, a, o);
  r.mi_bits = KsgMutualInformation(r.inputs.z, r.inputs.a, o.k, o.search);
  return r;
}

}  // namespace gdlam::eval
