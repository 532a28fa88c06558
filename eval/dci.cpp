#include "eval/dci.h"

#include <xgboost/c_api.h>  // XGDMatrix*, XGBooster*, XGBGetLastError

#include <cmath>
#include <cstdlib>
#include <limits>
#include <string>

#include "common/error.h"     // GDLAM_CHECK, GDLAM_ASSERT, UserError
#include "eval/modularity.h"  // PoolRows

namespace gdlam::eval {

namespace {

// Every XGBoost call goes through here: a failure names the call and our line, with XGBoost's own
// message, instead of going on with a half-built model.
void XgbCheck(int rc, const char* call, int line) {
  if (rc == 0) return;
  std::string name(call);
  name = name.substr(0, name.find('('));
  throw UserError(fmt::format("XGBoost {} failed (eval/dci.cpp:{}): {}", name, line, XGBGetLastError()));
}
#define GDLAM_XGB(call) XgbCheck((call), #call, __LINE__)

class XgbMatrix {
 public:
  XgbMatrix(const std::vector<float>& rows, int n, int c) {
    GDLAM_XGB(
        XGDMatrixCreateFromMat(rows.data(), bst_ulong(n), bst_ulong(c), std::numeric_limits<float>::quiet_NaN(), &h_));
  }
  ~XgbMatrix() {
    if (h_) XGDMatrixFree(h_);
  }
  XgbMatrix(const XgbMatrix&) = delete;
  XgbMatrix& operator=(const XgbMatrix&) = delete;
  DMatrixHandle get() const { return h_; }

 private:
  DMatrixHandle h_ = nullptr;
};

class XgbBooster {
 public:
  explicit XgbBooster(DMatrixHandle train) { GDLAM_XGB(XGBoosterCreate(&train, 1, &h_)); }
  ~XgbBooster() {
    if (h_) XGBoosterFree(h_);
  }
  XgbBooster(const XgbBooster&) = delete;
  XgbBooster& operator=(const XgbBooster&) = delete;
  BoosterHandle get() const { return h_; }
  void Set(const char* key, const std::string& value) { GDLAM_XGB(XGBoosterSetParam(h_, key, value.c_str())); }

 private:
  BoosterHandle h_ = nullptr;
};

// Row-major float32 copy of the rows `idx` of m, as XGDMatrixCreateFromMat wants.
std::vector<float> RowMajorRows(const Matrix& m, const std::vector<int>& idx) {
  std::vector<float> out(idx.size() * size_t(m.cols()));
  for (size_t r = 0; r < idx.size(); ++r)
    for (Eigen::Index c = 0; c < m.cols(); ++c) out[r * size_t(m.cols()) + size_t(c)] = float(m(idx[r], c));
  return out;
}

// Shannon entropy (nats) of a non-negative vector normalised by its sum s > 0.
double NormalisedEntropy(const Eigen::VectorXd& v, double s) {
  double h = 0;
  for (Eigen::Index j = 0; j < v.size(); ++j)
    if (v[j] > 0) h -= v[j] / s * std::log(v[j] / s);
  return h;
}

struct FactorFit {
  Eigen::VectorXd gain;  // [C] total gain per unit
  double r2 = 0, nmse = 0;
};

// One boosted-tree regressor f_k ~ z (Appendix A: "R_k(z) ~ f_k using the full code z").
FactorFit FitFactor(const XgbMatrix& train, const XgbMatrix& test, const std::vector<float>& y_train,
                    const Eigen::VectorXd& y_test, int units, const DciOptions& o, int trees_before, int trees_total) {
  GDLAM_XGB(XGDMatrixSetFloatInfo(train.get(), "label", y_train.data(), bst_ulong(y_train.size())));
  XgbBooster booster(train.get());
  booster.Set("objective", "reg:squarederror");
  booster.Set("max_depth", std::to_string(o.max_depth));
  booster.Set("eta", fmt::format("{}", o.learning_rate));
  booster.Set("seed", std::to_string(o.seed & 0x7fffffff));  // XGBoost parses it as a signed int
  // Histogram split finding (256 bins per unit) rather than XGBoost's exact greedy: one factor at
  // 4000 x 128, 500 trees, one thread took 9.2 s against 24.2 s (approx: 12.0 s), with D and C
  // equal to 3 decimals on a disentangled code.
  booster.Set("tree_method", "hist");
  booster.Set("verbosity", "0");
  if (o.threads > 0) booster.Set("nthread", std::to_string(o.threads));
  for (int it = 0; it < o.trees; ++it) {
    GDLAM_XGB(XGBoosterUpdateOneIter(booster.get(), it, train.get()));
    if (o.progress) o.progress(trees_before + it + 1, trees_total);
  }

  FactorFit fit;
  fit.gain = Eigen::VectorXd::Zero(units);
  bst_ulong n_features = 0, dim = 0;
  const char** names = nullptr;
  const bst_ulong* shape = nullptr;
  const float* scores = nullptr;
  GDLAM_XGB(XGBoosterFeatureScore(booster.get(), R"({"importance_type": "total_gain"})", &n_features, &names, &dim,
                                  &shape, &scores));
  // Only units that were split on are listed, by XGBoost's default names "f<column>".
  for (bst_ulong j = 0; j < n_features; ++j) {
    char* end = nullptr;
    const long col = names[j][0] == 'f' ? std::strtol(names[j] + 1, &end, 10) : -1;
    GDLAM_ASSERT(col >= 0 && col < units && end && *end == '\0', "unexpected XGBoost feature name '{}'", names[j]);
    fit.gain[col] = double(scores[j]);
  }

  const char* predict_config =
      R"({"type": 0, "training": false, "iteration_begin": 0, "iteration_end": 0, "strict_shape": false})";
  const bst_ulong* out_shape = nullptr;
  bst_ulong out_dim = 0;
  const float* pred = nullptr;
  GDLAM_XGB(XGBoosterPredictFromDMatrix(booster.get(), test.get(), predict_config, &out_shape, &out_dim, &pred));
  bst_ulong n_pred = 1;
  for (bst_ulong d = 0; d < out_dim; ++d) n_pred *= out_shape[d];
  GDLAM_ASSERT(n_pred == bst_ulong(y_test.size()), "XGBoost predicted {} values for {} test rows", n_pred,
               y_test.size());
  // Informativeness (Eastwood & Williams): test error. NMSE = MSE / Var_test(f_k) with the
  // population variance, so NMSE = SSE / SST = 1 - R^2 exactly and predicting the test mean gives 1.
  double sse = 0;
  for (Eigen::Index s = 0; s < y_test.size(); ++s) sse += (double(pred[s]) - y_test[s]) * (double(pred[s]) - y_test[s]);
  const double sst = (y_test.array() - y_test.mean()).square().sum();
  fit.nmse = sst > 0 ? sse / sst : std::numeric_limits<double>::quiet_NaN();
  fit.r2 = 1 - fit.nmse;
  return fit;
}

}  // namespace

// Appendix A, DCI: D_i = 1 - H_K(R_i. / sum_k R_ik) / log K, D = sum_i (sum_k R_ik) D_i / sum R;
// completeness from Eastwood & Williams: C_k = 1 - H_C(R_.k) / log C, importance-weighted over k.
DciScores DisentanglementCompleteness(const Matrix& R) {
  const Eigen::Index C = R.rows(), K = R.cols();
  GDLAM_CHECK(C > 0 && K > 0, "DCI: the importance matrix is empty ({} x {})", C, K);
  GDLAM_CHECK((R.array() >= 0).all() && R.allFinite(), "DCI: importances must be finite and non-negative");
  DciScores s;
  s.per_unit = Eigen::VectorXd::Zero(C);
  s.per_factor = Eigen::VectorXd::Zero(K);
  const double total = R.sum();
  if (!(total > 0)) return s;  // no tree split anywhere: nothing is attributed, D = C = 0
  for (Eigen::Index i = 0; i < C; ++i) {
    const double row = R.row(i).sum();
    // K = 1: log K = 0; a single factor gives no evidence of separating factors, so D_i = 0.
    if (row > 0 && K > 1) s.per_unit[i] = 1 - NormalisedEntropy(R.row(i).transpose(), row) / std::log(double(K));
    s.disentanglement += row / total * s.per_unit[i];
  }
  for (Eigen::Index k = 0; k < K; ++k) {
    const double col = R.col(k).sum();
    if (!(col > 0)) continue;  // factor without splits: C_k = 0 with weight 0
    // C = 1: log C = 0; one unit captures all of every factor it explains, so C_k = 1.
    s.per_factor[k] = C == 1 ? 1.0 : 1 - NormalisedEntropy(R.col(k), col) / std::log(double(C));
    s.completeness += col / total * s.per_factor[k];
  }
  return s;
}

// Appendix A, DCI protocol: one regressor per factor on the full code, 80/20 split, importance
// R_ik = total gain of unit i normalised over i.
DciResult Dci(const Matrix& codes, const Matrix& factors, const std::vector<int>& group_sizes, const DciOptions& o) {
  GDLAM_CHECK(codes.rows() == factors.rows(), "DCI: codes have {} samples but factors have {}", codes.rows(),
              factors.rows());
  GDLAM_CHECK(codes.cols() > 0 && factors.cols() > 0, "DCI: empty codes ({} units) or factors ({})", codes.cols(),
              factors.cols());
  GDLAM_CHECK(o.trees >= 1 && o.max_depth >= 1 && o.learning_rate > 0,
              "DCI: trees = {}, max_depth = {}, learning_rate = {}; expected all positive", o.trees, o.max_depth,
              o.learning_rate);
  const int C = int(codes.cols()), K = int(factors.cols());
  const Split split = RandomSplit(int(codes.rows()), o.train_fraction, 0.0, o.seed, "DCI probing set");
  const XgbMatrix train(RowMajorRows(codes, split.train), int(split.train.size()), C);
  const XgbMatrix test(RowMajorRows(codes, split.test), int(split.test.size()), C);

  DciResult r;
  r.importance = Matrix::Zero(C, K);
  r.per_factor_r2.resize(K);
  r.per_factor_nmse.resize(K);
  double sum_r2 = 0, sum_nmse = 0;
  int informative = 0;
  for (int k = 0; k < K; ++k) {
    std::vector<float> y_train(split.train.size());
    for (size_t s = 0; s < split.train.size(); ++s) y_train[s] = float(factors(split.train[s], k));
    Eigen::VectorXd y_test(Eigen::Index(split.test.size()));
    for (size_t s = 0; s < split.test.size(); ++s) y_test[Eigen::Index(s)] = factors(split.test[s], k);
    const FactorFit fit = FitFactor(train, test, y_train, y_test, C, o, k * o.trees, K * o.trees);
    const double gain_sum = fit.gain.sum();
    if (gain_sum > 0)
      r.importance.col(k) = fit.gain / gain_sum;
    else
      r.factors_without_splits.push_back(k);  // e.g. a factor constant on the train split
    r.per_factor_r2[k] = fit.r2;
    r.per_factor_nmse[k] = fit.nmse;
    if (std::isfinite(fit.nmse)) {
      sum_r2 += fit.r2;
      sum_nmse += fit.nmse;
      ++informative;
    }
  }
  const double nan = std::numeric_limits<double>::quiet_NaN();
  r.informativeness_r2 = informative ? sum_r2 / informative : nan;
  r.informativeness_nmse = informative ? sum_nmse / informative : nan;

  const DciScores units = DisentanglementCompleteness(r.importance);
  r.disentanglement = units.disentanglement;
  r.completeness = units.completeness;
  r.per_unit_d = units.per_unit;
  r.per_factor_c = units.per_factor;
  // Group-level D: the grouped code is scored with its groups as the units (Appendix A's "model's
  // own four groups as the partition"), pooling importance by summing, as Modularity pools MI.
  const DciScores groups = DisentanglementCompleteness(PoolRows(r.importance, group_sizes));
  r.group_disentanglement = groups.disentanglement;
  r.per_group_d = groups.per_unit;
  return r;
}

}  // namespace gdlam::eval
