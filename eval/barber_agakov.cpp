// Barber-Agakov (Appendix B (iii)). Actions are standardised with train statistics before both
// densities are evaluated: an affine map of a adds the same log-Jacobian to log q_phi(a|z) and to
// log q(a), so their difference, the estimate, is unchanged, while sigma = 1 becomes a neutral
// start for the learned scale.
//
// Paper ambiguity ("a Gaussian q(a)"): we fit a FULL covariance. The decoder is diagonal, so
// E[-log q_phi(a|z)] upper-bounds H(A|Z) and the bound stays valid only if H(A) is the joint
// entropy of the action dimensions; a diagonal q(a) would replace it by the sum of the marginal
// entropies and add the actions' total correlation to the estimate (correlated action dimensions
// would be counted twice). The ML Gaussian is also the Gaussian closest to p(a) in KL.
#include "eval/barber_agakov.h"

#include <fmt/ranges.h>     // fmt::join
#include <spdlog/spdlog.h>  // spdlog::info

#include <Eigen/Cholesky>  // Eigen::LLT

#include <chrono>
#include <cmath>

#include "common/error.h"        // GDLAM_CHECK, GDLAM_ASSERT
#include "eval/mlp_regressor.h"  // FitMlpRegressor, SplitPairs, ShufflePairing

namespace gdlam::eval {
namespace {

// Covariance ridge on the standardised scale (unit diagonal): keeps nearly collinear action
// dimensions from making q(a) singular, and is far below any real conditional variance.
constexpr double kRidge = 1e-6;

// Appendix B (iii): "a Gaussian q(a) fitted to the training actions" (maximum likelihood).
struct GaussianMarginal {
  Eigen::RowVectorXd mean;
  Eigen::LLT<Eigen::MatrixXd> llt;  // of the covariance
  double log_det = 0;
};

GaussianMarginal FitMarginal(const Matrix& a_train) {
  GaussianMarginal q;
  q.mean = a_train.colwise().mean();
  const Matrix c = a_train.rowwise() - q.mean;
  Matrix cov = c.transpose() * c / double(a_train.rows());
  cov.diagonal().array() += kRidge;
  q.llt.compute(cov);
  GDLAM_ASSERT(q.llt.info() == Eigen::Success, "ridged covariance is not positive definite");
  q.log_det = 2 * q.llt.matrixLLT().diagonal().array().log().sum();  // log det S = 2 sum log L_ii
  return q;
}

// Mean of log q(a) over the rows of a, in nats.
double MeanLogDensity(const GaussianMarginal& q, const Matrix& a) {
  const Matrix c = (a.rowwise() - q.mean).transpose();                          // [da, n]
  const double maha = q.llt.matrixL().solve(c).colwise().squaredNorm().mean();  // E[(a-m)^T S^-1 (a-m)]
  return -0.5 * (double(a.cols()) * std::log(2 * M_PI) + q.log_det + maha);
}

// The action columns that vary on the train split (standardised: variance 1, constant: 0).
std::vector<int64_t> VaryingColumns(const torch::Tensor& a_train) {
  const auto var = a_train.var(0, /*unbiased=*/false);
  std::vector<int64_t> keep, dropped;
  for (int64_t j = 0; j < var.size(0); ++j) (var[j].item<double>() > 1e-6 ? keep : dropped).push_back(j);
  GDLAM_CHECK(!keep.empty(), "BA: all {} action columns are constant on the train split; nothing to decode",
              var.size(0));
  if (!dropped.empty())
    spdlog::info("BA: action column(s) {} constant on the train split, left out (no information)",
                 fmt::join(dropped, ", "));
  return keep;
}

}  // namespace

NeuralEstimate BarberAgakov(const Matrix& z, const Matrix& a, const pb::NeuralMiConfig& cfg, double train_fraction,
                            double val_fraction, uint64_t seed, const ProgressFn& progress) {
  const auto t0 = std::chrono::steady_clock::now();
  const PairSplits d = SplitPairs(z, a, train_fraction, val_fraction, seed, "BA");
  const auto cols = torch::tensor(VaryingColumns(d.train.a), torch::kLong);
  const auto a_train = d.train.a.index_select(1, cols), a_val = d.val.a.index_select(1, cols);
  const auto a_test = d.test.a.index_select(1, cols);

  const GaussianMarginal q = FitMarginal(ToMatrix(a_train));
  const double ln2 = std::log(2.0), val_log_qa = MeanLogDensity(q, ToMatrix(a_val));
  // Appendix B (iii): I_BA = (E[log q_phi(a|z)] - E[log q(a)]) / ln 2, here on the validation split.
  const auto bits = [&](double mean_log_q_cond, double mean_log_qa) { return (mean_log_q_cond - mean_log_qa) / ln2; };
  ProgressFn shown;
  if (progress) shown = [&](int step, double ll) { progress(step, bits(ll, val_log_qa)); };

  auto gen = MakeGenerator(seed);
  // Early stopping on the validation log-likelihood (FitMlpRegressor's default score).
  const RegressorFit fit = FitMlpRegressor(d.train.z, a_train, d.val.z, a_val, cfg.hidden(), cfg.depth(),
                                           /*learn_scale=*/true, FromProto(cfg, "BA", shown), gen);

  NeuralEstimate r;
  r.value = bits(fit.model.LogLik(d.test.z, a_test).mean().item<double>(), MeanLogDensity(q, ToMatrix(a_test)));
  r.best_val = bits(fit.stats.best_val, val_log_qa), r.steps = fit.stats.steps;
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

NeuralEstimate BarberAgakovShuffled(const Matrix& z, const Matrix& a, const pb::NeuralMiConfig& cfg,
                                    double train_fraction, double val_fraction, uint64_t seed,
                                    const ProgressFn& progress) {
  return BarberAgakov(z, ShufflePairing(a, seed), cfg, train_fraction, val_fraction, seed, progress);
}

}  // namespace gdlam::eval
