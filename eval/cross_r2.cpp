// Cross-R^2 (Appendix H, protocol (2)). Symbols: x = the other groups' units, y = group k's
// units, both standardised with the train split's statistics; R^2 is invariant to that affine
// map (applied to target and prediction alike), so it is computed on the standardised scale.
#include "eval/cross_r2.h"

#include <algorithm>
#include <chrono>
#include <numeric>

#include "common/error.h"        // GDLAM_CHECK, GDLAM_ASSERT
#include "eval/mlp_regressor.h"  // FitMlpRegressor, Standardizer, ToTensor

namespace gdlam::eval {
namespace {

// Paper ambiguity: Appendix H says "a two-layer MLP regressor"; CrossR2Config reads it as two
// hidden layers of `hidden` units, i.e. three linear layers.
constexpr int64_t kDepth = 3;
// The validation slice for early stopping: this share of the train part (Appendix H gives only
// a train / test split).
constexpr double kValShare = 0.2;

// Whether column j of y varies: SST > 0 beyond rounding (a constant column's computed mean
// differs from its value by rounding, so compare with its second moment).
bool Varies(const Matrix& y, Eigen::Index j, double* sst) {
  const auto col = y.col(j).array();
  *sst = (col - col.mean()).square().sum();
  return *sst > 0 && *sst > 1e-12 * col.square().sum();
}

// The first split in which group k has no varying unit (nullptr if none).
const char* ConstantSplit(const Matrix& val_y, const Matrix& test_y) {
  const auto any_varies = [](const Matrix& y) {
    double sst;
    for (Eigen::Index j = 0; j < y.cols(); ++j)
      if (Varies(y, j, &sst)) return true;
    return false;
  };
  if (!any_varies(val_y)) return "validation";
  if (!any_varies(test_y)) return "test";
  return nullptr;
}

// Columns of `codes` outside [begin, begin + size): the other groups, in order.
std::vector<int> OtherColumns(int cols, int begin, int size) {
  std::vector<int> idx;
  for (int j = 0; j < cols; ++j)
    if (j < begin || j >= begin + size) idx.push_back(j);
  return idx;
}

Matrix Cols(const Matrix& m, const std::vector<int>& idx) {
  Matrix out(m.rows(), Eigen::Index(idx.size()));
  for (size_t j = 0; j < idx.size(); ++j) out.col(Eigen::Index(j)) = m.col(idx[j]);
  return out;
}

}  // namespace

double MeanUnitR2(const Matrix& y, const Matrix& pred) {
  GDLAM_ASSERT(y.rows() == pred.rows() && y.cols() == pred.cols(), "R^2 of [{}, {}] against [{}, {}]", y.rows(),
               y.cols(), pred.rows(), pred.cols());
  double sum = 0, sst;
  int used = 0;
  for (Eigen::Index j = 0; j < y.cols(); ++j) {
    if (!Varies(y, j, &sst)) continue;
    sum += 1 - (y.col(j) - pred.col(j)).squaredNorm() / sst;
    ++used;
  }
  GDLAM_CHECK(used > 0, "R^2: none of the {} target columns varies over the {} rows; R^2 is undefined", y.cols(),
              y.rows());
  return sum / used;
}

// Appendix H (2): Cross-R^2 = (1/N) sum_k R^2_k, each clipped at 0 first (a regressor worse than
// the test mean says "not recoverable", not "less than nothing").
double CrossR2FromGroups(const std::vector<double>& r2_raw) {
  GDLAM_ASSERT(!r2_raw.empty(), "Cross-R^2 of no groups");
  double sum = 0;
  for (double r : r2_raw) sum += std::max(0.0, r);
  return sum / double(r2_raw.size());
}

CrossR2Result CrossR2(const Matrix& codes, const std::vector<int>& group_sizes, const pb::CrossR2Config& cfg,
                      uint64_t seed, const ProgressFn& progress) {
  const auto t0 = std::chrono::steady_clock::now();
  const int N = int(group_sizes.size()), C = int(codes.cols());
  GDLAM_CHECK(N >= 2, "Cross-R^2 needs at least 2 groups, got {} (a monolithic code is passed as two halves)", N);
  for (int k = 0; k < N; ++k)
    GDLAM_CHECK(group_sizes[size_t(k)] >= 1, "Cross-R^2: group {} has {} units, expected at least 1", k,
                group_sizes[size_t(k)]);
  const int total = std::accumulate(group_sizes.begin(), group_sizes.end(), 0);
  GDLAM_CHECK(total == C, "Cross-R^2: the group sizes sum to {} but the codes have {} columns", total, C);
  CheckFinite(codes, "Cross-R^2", "codes");
  const double tf = cfg.train_fraction();
  const Split s = RandomSplit(int(codes.rows()), tf * (1 - kValShare), tf * kValShare, seed, "Cross-R^2");
  const Matrix train = Rows(codes, s.train), val = Rows(codes, s.val), test = Rows(codes, s.test);

  CrossR2Result r;
  double val_sum = 0;
  for (int k = 0, begin = 0; k < N; begin += group_sizes[size_t(k)], ++k) {
    const int size = group_sizes[size_t(k)];
    std::vector<int> own(static_cast<size_t>(size));  // group k's columns
    std::iota(own.begin(), own.end(), begin);
    const auto other = OtherColumns(C, begin, size);
    const Standardizer sx = Standardizer::Fit(Cols(train, other)), sy = Standardizer::Fit(Cols(train, own));
    const Matrix y_val = sy.Apply(Cols(val, own)), y_test = sy.Apply(Cols(test, own));
    const char* split = ConstantSplit(y_val, y_test);
    GDLAM_CHECK(!split, "Cross-R^2: group {} (code units {}..{}) is constant on the {} split; R^2 is undefined", k,
                begin, begin + size - 1, split);
    const auto x_val = ToTensor(sx.Apply(Cols(val, other)));
    const int offset = r.estimate.steps;
    ProgressFn shown;
    if (progress) shown = [&](int step, double v) { progress(offset + step, v); };
    auto gen = MakeGenerator(seed ^ (uint64_t(k + 1) * 0x9E3779B97F4A7C15ull));  // one stream per group
    // Early stopping on the validation R^2 itself; the scale is fixed at 1, so the fit is least squares.
    const RegressorFit fit = FitMlpRegressor(
        ToTensor(sx.Apply(Cols(train, other))), ToTensor(sy.Apply(Cols(train, own))), x_val, ToTensor(y_val),
        cfg.hidden(), kDepth, /*learn_scale=*/false, FromProto(cfg, "Cross-R^2", shown), gen,
        [&](const MlpRegressor& m) { return MeanUnitR2(y_val, ToMatrix(m.Predict(x_val))); });
    r.r2_raw.push_back(MeanUnitR2(y_test, ToMatrix(fit.model.Predict(ToTensor(sx.Apply(Cols(test, other)))))));
    r.r2.push_back(std::max(0.0, r.r2_raw.back()));
    val_sum += fit.stats.best_val;
    r.estimate.steps += fit.stats.steps;
  }
  r.estimate.value = CrossR2FromGroups(r.r2_raw);
  r.estimate.best_val = val_sum / N;
  r.estimate.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

}  // namespace gdlam::eval
