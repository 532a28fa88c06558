#include "eval/linear_probe.h"

#include <Eigen/QR>   // ColPivHouseholderQR
#include <Eigen/SVD>  // BDCSVD
#include <algorithm>

#include "common/error.h"  // GDLAM_CHECK

namespace gdlam::eval {

// Appendix B, Linear probing: "reduce each latent to d = 128 PCA components" (fitted on the train
// split only, so the held-out NMSE does not see test directions), then "a single affine layer
// a^ = W z + b by minimizing E||a - a^||^2".
LinearProbe LinearProbe::Fit(const Matrix& z_train, const Matrix& a_train, int components) {
  GDLAM_CHECK(z_train.rows() == a_train.rows(), "linear probe: z has {} train samples but a has {}", z_train.rows(),
              a_train.rows());
  GDLAM_CHECK(z_train.rows() >= 2 && z_train.cols() > 0 && a_train.cols() > 0,
              "linear probe: needs >= 2 train samples and non-empty z and a, found {} x {} and {} x {}", z_train.rows(),
              z_train.cols(), a_train.rows(), a_train.cols());
  GDLAM_CHECK(components >= 1, "linear probe: components = {}, expected >= 1", components);
  const Eigen::Index d = Components(components, z_train.rows(), z_train.cols());

  LinearProbe p;
  p.mean = z_train.colwise().mean();
  const Matrix zc = z_train.rowwise() - p.mean;
  // Right singular vectors of the centred data are the covariance eigenvectors, already sorted by
  // decreasing variance; the thin SVD avoids forming the C x C covariance.
  Eigen::BDCSVD<Matrix> svd(zc, Eigen::ComputeThinV);
  p.components = svd.matrixV().leftCols(d);
  const Matrix scores = zc * p.components;  // [N, d], centred

  // Least squares on [scores, 1]. Column-pivoting QR is rank-revealing: a component with (near)
  // zero variance gets coefficient 0 instead of blowing up, so no ridge is needed.
  Matrix x(scores.rows(), d + 1);
  x << scores, Matrix::Ones(scores.rows(), 1);
  const Matrix coef = x.colPivHouseholderQr().solve(a_train);  // [d + 1, A]
  p.weight = coef.topRows(d);
  p.bias = coef.row(d);
  return p;
}

int LinearProbe::Components(int requested, int64_t train_rows, int64_t units) {
  return int(std::min<int64_t>({int64_t(requested), units, std::max<int64_t>(1, train_rows / 4)}));
}

Matrix LinearProbe::Predict(const Matrix& z) const {
  GDLAM_CHECK(z.cols() == mean.size(), "linear probe: fitted on codes of {} units, asked to predict from {}",
              mean.size(), z.cols());
  return (((z.rowwise() - mean) * components) * weight).rowwise() + bias;
}

// Appendix B: NMSE = E||a - a^||^2 / Var(a), with Var(a) the total (summed per-dimension)
// variance of the split being scored, "so that a value of 1 corresponds to predicting the mean".
double Nmse(const LinearProbe& probe, const Matrix& z, const Matrix& a) {
  GDLAM_CHECK(z.rows() == a.rows() && z.rows() > 0, "linear probe: z has {} samples but a has {}", z.rows(), a.rows());
  GDLAM_CHECK(a.cols() == probe.bias.size(), "linear probe: fitted on {} action dims, scored on {}", probe.bias.size(),
              a.cols());
  const double n = double(a.rows());
  const double mse = (a - probe.Predict(z)).squaredNorm() / n;
  const double total_var = (a.rowwise() - a.colwise().mean()).squaredNorm() / n;
  GDLAM_CHECK(total_var > 0, "linear probe: the {} actions scored are all equal (zero variance); NMSE is undefined",
              a.rows());
  return mse / total_var;
}

}  // namespace gdlam::eval
