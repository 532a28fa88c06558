// The small MLP trainer shared by the trainable estimators of Appendix B (MINE's critic, the
// Barber-Agakov decoder) and Appendix H protocol (2) (the Cross-R^2 regressors): a Linear-ReLU
// stack, Adam with gradient clipping on seeded minibatches, validation every K steps with early
// stopping that restores the best weights, and the Gaussian-likelihood regressor built on them.
//
// Internal to eval/: only the estimators' .cpp files include it (it needs LibTorch, which comes
// from the shared precompiled header); their public headers take Eigen matrices.
//
// Randomness: every function draws from the torch::Generator it is given (weights, minibatch
// order, permutations); the global torch RNG is neither read nor changed, so a seed fixes a run
// whatever else the process does.
#pragma once

// <torch/torch.h> comes from the shared precompiled header (cmake/Torch.cmake).
#include <torch/torch.h>

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "eval/neural_estimate.h"  // ProgressFn
#include "eval/split.h"            // Matrix
#include "proto/config.pb.h"       // pb::NeuralMiConfig, pb::CrossR2Config

namespace gdlam::eval {

/// A CPU generator seeded with `seed` (own state, independent of torch::manual_seed).
torch::Generator MakeGenerator(uint64_t seed);

struct ReluMlpOptions {
  ReluMlpOptions(int64_t in, int64_t out, int64_t hidden, int64_t depth)
      : in_(in), out_(out), hidden_(hidden), depth_(depth) {}
  TORCH_ARG(int64_t, in);
  TORCH_ARG(int64_t, out);
  TORCH_ARG(int64_t, hidden);
  TORCH_ARG(int64_t, depth);  // linear layers (>= 1): depth - 1 hidden ReLU layers of width `hidden`
};

/// Linear (-ReLU-Linear)*: x [B, in] -> [B, out]. Initialised as torch::nn::Linear is
/// (U(+-1/sqrt(fan_in)) for weights and biases) but from `gen`.
class ReluMlpImpl : public torch::nn::Module {
 public:
  ReluMlpImpl(const ReluMlpOptions& o, torch::Generator& gen);
  torch::Tensor forward(torch::Tensor x);
  ReluMlpOptions options;
  std::vector<torch::Tensor> weight, bias;  // [layer]
};
TORCH_MODULE(ReluMlp);

/// Per-column mean and scale of the training rows: x -> (x - mean) / scale. scale is the
/// population std; a constant column gets scale 1 (it stays constant, centred at 0).
struct Standardizer {
  Eigen::RowVectorXd mean, scale;  // [column]
  static Standardizer Fit(const Matrix& train);
  Matrix Apply(const Matrix& m) const;
};

/// Float32 tensor [rows, cols] copied from m; and back.
torch::Tensor ToTensor(const Matrix& m);
Matrix ToMatrix(const torch::Tensor& t);

/// UserError naming `what` and `name` unless m has at least one column and only finite values.
void CheckFinite(const Matrix& m, const std::string& what, const std::string& name);

/// f applied to row chunks of x (bounded memory on large splits), without gradients.
torch::Tensor ForwardInChunks(const std::function<torch::Tensor(const torch::Tensor&)>& f, const torch::Tensor& x,
                              int64_t chunk = 8192);

/// Optional: the loop's state file (eval/fit_state.h), written at every validation and read at
/// the start when it exists, so that a killed fit continues bit for bit; `key` names the fit (its
/// configuration and data). stop_at_step > 0: stop after that step with the state written
/// (TrainStats::stopped), the weights as they are; unless early stopping ends the fit at that
/// very step (then it is done, not stopped). A state already past it is a UserError.
struct FitResume {
  std::string path, key;
  int stop_at_step = 0;
};

/// The loop's settings, read from the estimator's proto by the two From* helpers.
struct TrainOptions {
  std::string what;  // estimator named in errors ("MINE")
  int steps = 1, batch_size = 1, eval_every = 1, patience = 1;
  double lr = 1e-3, weight_decay = 0, grad_clip = 0;  // grad_clip 0: no clipping
  bool cosine_lr = false;  // step s of S trains at lr * (1 + cos(pi * (s - 1) / S)) / 2; false: lr throughout
  ProgressFn progress;                                // optional
  FitResume resume;                                   // optional
};
TrainOptions FromProto(const pb::NeuralMiConfig& c, const std::string& what, const ProgressFn& progress);
TrainOptions FromProto(const pb::CrossR2Config& c, const std::string& what, const ProgressFn& progress);

struct TrainStats {
  double best_val = 0;  // the best validation value (higher is better)
  int best_step = 0;
  int steps = 0;  // steps run
  int resumed_at = 0;    // the step the state file resumed from (0: none)
  bool stopped = false;  // stop_at_step reached: the fit is not done
};

/// Maximises validate() by minimising batch_loss over minibatches of the n_train training rows:
/// Adam(lr, weight_decay) on `params` (lr along a half cosine to 0 with cosine_lr), global-norm
/// clipping, rows visited in epochs of a seeded shuffle (batch = min(batch_size, n_train); an
/// epoch's incomplete last batch is skipped).
/// validate() runs every eval_every steps and at the last step; after `patience` validations
/// without a strict improvement training stops, and the best-validated weights are restored.
/// A non-finite loss, gradient norm or validation value is a UserError naming `what`.
/// batch_loss(idx): idx [B] int64 row indices -> scalar loss.
TrainStats TrainWithEarlyStopping(const std::vector<torch::Tensor>& params, int64_t n_train, const TrainOptions& o,
                                  torch::Generator& gen,
                                  const std::function<torch::Tensor(const torch::Tensor& idx)>& batch_loss,
                                  const std::function<double()>& validate);

/// log N(y; mu, diag(exp(log_sigma)^2)) per row, in nats. y, mu: [B, D]; log_sigma: [D] -> [B].
torch::Tensor DiagGaussianLogLik(const torch::Tensor& y, const torch::Tensor& mu, const torch::Tensor& log_sigma);

/// y ~ N(mlp(x), diag(sigma^2)) with one sigma per output dimension shared over samples, learned
/// (BA's "learned global scale") or fixed at 1 (then maximum likelihood is least squares).
struct MlpRegressor {
  ReluMlp mean{nullptr};
  torch::Tensor log_sigma;  // [out]
  torch::Tensor Predict(const torch::Tensor& x) const;                         // [n, out], no grad
  torch::Tensor LogLik(const torch::Tensor& x, const torch::Tensor& y) const;  // [n] nats, no grad
};

struct RegressorFit {
  MlpRegressor model;
  TrainStats stats;
};

/// Fits MlpRegressor by maximum likelihood on (x_train, y_train) with early stopping on
/// val_score(model) (default: mean log-likelihood of (x_val, y_val)). Inputs are expected
/// standardised (Standardizer on the training rows).
RegressorFit FitMlpRegressor(const torch::Tensor& x_train, const torch::Tensor& y_train, const torch::Tensor& x_val,
                             const torch::Tensor& y_val, int64_t hidden, int64_t depth, bool learn_scale,
                             const TrainOptions& o, torch::Generator& gen,
                             const std::function<double(const MlpRegressor&)>& val_score = {});

/// Paired samples (z, a) of one split, standardised with the training split's statistics.
struct PairTensors {
  torch::Tensor z, a;  // [n, dz], [n, da]
};
struct PairSplits {
  PairTensors train, val, test;
};

/// Checks z and a (same rows, finite), splits the rows with RandomSplit (its UserError names
/// `what` and the counts when they are too few) and standardises both with train statistics.
PairSplits SplitPairs(const Matrix& z, const Matrix& a, double train_fraction, double val_fraction, uint64_t seed,
                      const std::string& what);

/// a with its rows permuted by a seed derived from `seed`: the shuffled-pairing negative control
/// of Appendix B breaks the (z, a) coupling in every split while keeping both marginals.
Matrix ShufflePairing(const Matrix& a, uint64_t seed);

}  // namespace gdlam::eval
