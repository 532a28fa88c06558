#include "eval/split.h"

#include <algorithm>
#include <cmath>
#include <random>

#include "common/error.h"

namespace gdlam::eval {

std::vector<int> Permutation(int n, uint64_t seed) {
  std::vector<int> p(size_t(std::max(n, 0)));
  for (int i = 0; i < n; ++i) p[size_t(i)] = i;
  std::mt19937_64 rng(seed);
  for (int i = n - 1; i > 0; --i) {
    const int j = int(rng() % uint64_t(i + 1));
    std::swap(p[size_t(i)], p[size_t(j)]);
  }
  return p;
}

Split RandomSplit(int n, double train_fraction, double val_fraction, uint64_t seed, const std::string& what,
                  int min_per_part) {
  const int n_train = int(std::floor(train_fraction * n + 0.5));
  const int n_val = int(std::floor(val_fraction * n + 0.5));
  const int n_test = n - n_train - n_val;
  const bool wants_val = val_fraction > 0;
  if (n_train < min_per_part || n_test < min_per_part || (wants_val && n_val < min_per_part))
    throw UserError(fmt::format(
        "{}: {} samples are too few for a {:.0f}/{:.0f}/{:.0f} split (train {}, validation {}, test {}; each needs >= "
        "{})",
        what, n, 100 * train_fraction, 100 * val_fraction, 100 * (1 - train_fraction - val_fraction), n_train, n_val,
        n_test, min_per_part));
  const auto p = Permutation(n, seed);
  Split s;
  s.train.assign(p.begin(), p.begin() + n_train);
  s.val.assign(p.begin() + n_train, p.begin() + n_train + n_val);
  s.test.assign(p.begin() + n_train + n_val, p.end());
  for (auto* v : {&s.train, &s.val, &s.test}) std::sort(v->begin(), v->end());
  return s;
}

Matrix Rows(const Matrix& m, const std::vector<int>& idx) {
  Matrix out(Eigen::Index(idx.size()), m.cols());
  for (size_t i = 0; i < idx.size(); ++i) out.row(Eigen::Index(i)) = m.row(idx[i]);
  return out;
}

std::vector<float> Mask(int n, const std::vector<int>& idx) {
  std::vector<float> mask(size_t(n), 0.0f);
  for (int i : idx) mask[size_t(i)] = 1.0f;
  return mask;
}

// N(0, 1) by Box-Muller over mt19937_64's raw bits, so a seed gives the same W with any standard
// library (std::normal_distribution's algorithm is implementation-defined).
Matrix GaussianMatrix(Eigen::Index rows, Eigen::Index cols, uint64_t seed) {
  constexpr double kPi = 3.14159265358979323846;
  std::mt19937_64 rng(seed);
  auto uniform = [&] { return (double(rng() >> 11) + 0.5) * (1.0 / 9007199254740992.0); };  // (0, 1)
  Matrix w(rows, cols);
  for (Eigen::Index i = 0; i < w.size(); i += 2) {
    const double r = std::sqrt(-2 * std::log(uniform())), t = 2 * kPi * uniform();
    w.data()[i] = r * std::cos(t);
    if (i + 1 < w.size()) w.data()[i + 1] = r * std::sin(t);
  }
  return w;
}

}  // namespace gdlam::eval
