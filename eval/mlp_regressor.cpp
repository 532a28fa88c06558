#include "eval/mlp_regressor.h"

#include <ATen/CPUGeneratorImpl.h>  // at::CPUGeneratorImpl

#include <cmath>
#include <limits>

#include "common/error.h"  // UserError, GDLAM_CHECK, GDLAM_ASSERT
#include "eval/fit_state.h"  // SaveFitState, LoadFitState

namespace gdlam::eval {

torch::Generator MakeGenerator(uint64_t seed) { return at::make_generator<at::CPUGeneratorImpl>(seed); }

ReluMlpImpl::ReluMlpImpl(const ReluMlpOptions& o, torch::Generator& gen) : options(o) {
  GDLAM_ASSERT(o.depth() >= 1 && o.in() >= 1 && o.out() >= 1 && o.hidden() >= 1, "bad ReluMlp shape");
  for (int64_t i = 0; i < o.depth(); ++i) {
    const int64_t fan_in = i == 0 ? o.in() : o.hidden();
    const int64_t fan_out = i + 1 == o.depth() ? o.out() : o.hidden();
    // torch::nn::Linear's bound (kaiming_uniform with a = sqrt(5) gives 1/sqrt(fan_in)), drawn
    // from `gen` instead of the global generator.
    const double bound = 1.0 / std::sqrt(double(fan_in));
    weight.push_back(register_parameter("weight_" + std::to_string(i),
                                        torch::empty({fan_out, fan_in}).uniform_(-bound, bound, gen)));
    bias.push_back(
        register_parameter("bias_" + std::to_string(i), torch::empty({fan_out}).uniform_(-bound, bound, gen)));
  }
}

torch::Tensor ReluMlpImpl::forward(torch::Tensor x) {
  // x: [B, in]
  for (size_t i = 0; i < weight.size(); ++i) {
    x = torch::linear(x, weight[i], bias[i]);
    if (i + 1 < weight.size()) x = torch::relu(x);
  }
  return x;  // [B, out]
}

Standardizer Standardizer::Fit(const Matrix& train) {
  Standardizer s;
  s.mean = train.colwise().mean();
  s.scale = ((train.rowwise() - s.mean).array().square().colwise().mean()).sqrt().matrix();
  // A constant column carries nothing; scale 1 keeps it constant instead of dividing by zero.
  for (Eigen::Index j = 0; j < s.scale.size(); ++j)
    if (!(s.scale[j] > 1e-12 * (1 + std::abs(s.mean[j])))) s.scale[j] = 1;
  return s;
}

Matrix Standardizer::Apply(const Matrix& m) const {
  return ((m.rowwise() - mean).array().rowwise() / scale.array()).matrix();
}

torch::Tensor ToTensor(const Matrix& m) {
  Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> f = m.cast<float>();
  return torch::from_blob(f.data(), {int64_t(m.rows()), int64_t(m.cols())}, torch::kFloat).clone();
}

Matrix ToMatrix(const torch::Tensor& t) {
  GDLAM_ASSERT(t.dim() == 2, "ToMatrix wants a 2-D tensor, got {} dims", t.dim());
  auto d = t.detach().to(torch::kDouble).contiguous();
  Matrix m(d.size(0), d.size(1));
  const double* p = d.data_ptr<double>();
  for (int64_t i = 0; i < d.size(0); ++i)
    for (int64_t j = 0; j < d.size(1); ++j) m(i, j) = p[i * d.size(1) + j];
  return m;
}

void CheckFinite(const Matrix& m, const std::string& what, const std::string& name) {
  GDLAM_CHECK(m.cols() > 0, "{}: {} has no columns (expected at least 1)", what, name);
  for (Eigen::Index i = 0; i < m.rows(); ++i)
    for (Eigen::Index j = 0; j < m.cols(); ++j)
      GDLAM_CHECK(std::isfinite(m(i, j)), "{}: {}[{}, {}] = {}, expected a finite value", what, name, i, j, m(i, j));
}

torch::Tensor ForwardInChunks(const std::function<torch::Tensor(const torch::Tensor&)>& f, const torch::Tensor& x,
                              int64_t chunk) {
  torch::NoGradGuard no_grad;
  std::vector<torch::Tensor> parts;
  for (int64_t i = 0; i < x.size(0); i += chunk) parts.push_back(f(x.slice(0, i, std::min(x.size(0), i + chunk))));
  return torch::cat(parts, 0);
}

TrainOptions FromProto(const pb::NeuralMiConfig& c, const std::string& what, const ProgressFn& progress) {
  TrainOptions o;
  o.what = what, o.steps = c.steps(), o.batch_size = c.batch_size(), o.eval_every = c.eval_every();
  o.patience = c.patience(), o.lr = c.lr(), o.grad_clip = c.grad_clip(), o.progress = progress;
  return o;
}

TrainOptions FromProto(const pb::CrossR2Config& c, const std::string& what, const ProgressFn& progress) {
  TrainOptions o;
  o.what = what, o.steps = c.steps(), o.batch_size = c.batch_size(), o.eval_every = c.eval_every();
  o.patience = c.patience(), o.lr = c.lr(), o.weight_decay = c.weight_decay(), o.progress = progress;
  return o;  // grad_clip stays 0: Appendix H gives none for the Cross-R^2 regressors
}

namespace {

[[noreturn]] void NotFinite(const TrainOptions& o, const char* quantity, double v, int step) {
  throw UserError(fmt::format(
      "{}: {} is {} at training step {} (lr {}); the estimate would be meaningless. HINT: lower the learning "
      "rate or check the inputs for extreme values",
      o.what, quantity, v, step, o.lr));
}

}  // namespace

TrainStats TrainWithEarlyStopping(const std::vector<torch::Tensor>& params, int64_t n_train, const TrainOptions& o,
                                  torch::Generator& gen,
                                  const std::function<torch::Tensor(const torch::Tensor& idx)>& batch_loss,
                                  const std::function<double()>& validate) {
  GDLAM_ASSERT(n_train >= 1 && o.steps >= 1 && o.batch_size >= 1 && o.eval_every >= 1 && o.patience >= 1,
               "bad TrainOptions for {}", o.what);
  // torch.optim.Adam's meaning of weight_decay (an L2 term added to the gradient).
  torch::optim::Adam adam(params, torch::optim::AdamOptions(o.lr).weight_decay(o.weight_decay));
  const int64_t B = std::min<int64_t>(o.batch_size, n_train);
  auto order = torch::randperm(n_train, gen, torch::kLong);
  int64_t pos = 0;

  TrainStats st;
  st.best_val = -std::numeric_limits<double>::infinity();
  std::vector<torch::Tensor> best;  // [param]
  for (const auto& p : params) best.push_back(p.detach().clone());
  int bad = 0;
  double last_val = std::numeric_limits<double>::quiet_NaN();
  FitState saved;
  const auto save = [&](int step) {
    if (o.resume.path.empty()) return;
    saved.step = step, saved.pos = pos, saved.order = order, saved.rng = gen.get_state();
    saved.best_val = st.best_val, saved.last_val = last_val, saved.best_step = st.best_step, saved.bad = bad;
    SaveFitState(o.resume.path, o.resume.key, saved, params, best, adam);
  };
  int first = 1;
  if (!o.resume.path.empty() && LoadFitState(o.resume.path, o.resume.key, n_train, &saved, params, best, &adam, &gen)) {
    GDLAM_CHECK(o.resume.stop_at_step == 0 || o.resume.stop_at_step > saved.step,
                "{}: the saved fit state is at step {}, past the stop asked for (step {})", o.resume.path, saved.step,
                o.resume.stop_at_step);
    pos = saved.pos, order = saved.order;
    st.best_val = saved.best_val, st.best_step = saved.best_step, st.steps = saved.step, bad = saved.bad;
    last_val = saved.last_val;
    first = saved.step + 1, st.resumed_at = saved.step;
  }
  for (int step = first; step <= o.steps; ++step) {
    if (pos + B > n_train) order = torch::randperm(n_train, gen, torch::kLong), pos = 0;
    const auto idx = order.slice(0, pos, pos + B);
    pos += B;
    if (o.cosine_lr)  // a function of the step alone, so a resumed fit trains at the same rates
      static_cast<torch::optim::AdamOptions&>(adam.param_groups()[0].options())
          .lr(o.lr * 0.5 * (1 + std::cos(M_PI * double(step - 1) / double(o.steps))));
    adam.zero_grad();
    auto loss = batch_loss(idx);
    const double l = loss.item<double>();
    if (!std::isfinite(l)) NotFinite(o, "the training loss", l, step);
    loss.backward();
    if (o.grad_clip > 0) {
      const double norm = torch::nn::utils::clip_grad_norm_(params, o.grad_clip);
      if (!std::isfinite(norm)) NotFinite(o, "the gradient norm", norm, step);
    }
    adam.step();
    st.steps = step;
    const bool stop = step == o.resume.stop_at_step && step < o.steps;
    if (step % o.eval_every != 0 && step != o.steps) {
      if (o.progress) o.progress(step, last_val);
      if (stop) {
        save(step);
        st.stopped = true;
        return st;
      }
      continue;
    }
    double v;
    {
      torch::NoGradGuard no_grad;
      v = validate();
    }
    if (!std::isfinite(v)) NotFinite(o, "the validation value", v, step);
    last_val = v;
    if (o.progress) o.progress(step, v);
    if (v > st.best_val) {
      st.best_val = v, st.best_step = step, bad = 0;
      torch::NoGradGuard no_grad;
      for (size_t i = 0; i < params.size(); ++i) best[i].copy_(params[i]);
    } else if (++bad >= o.patience) {
      break;
    }
    if (step != o.steps) save(step);  // (the last step's state would resume nothing)
    if (stop) {
      st.stopped = true;
      return st;
    }
  }
  torch::NoGradGuard no_grad;
  for (size_t i = 0; i < params.size(); ++i) params[i].copy_(best[i]);
  return st;
}

// Appendix B (iii): q_phi(a|z) = N(a; mu_phi(z), diag(sigma^2)).
torch::Tensor DiagGaussianLogLik(const torch::Tensor& y, const torch::Tensor& mu, const torch::Tensor& log_sigma) {
  const double log_2pi = std::log(2 * M_PI);
  const auto r = (y - mu) * torch::exp(-log_sigma);  // [B, D]
  return -0.5 * (r * r).sum(1) - log_sigma.sum() - 0.5 * log_2pi * double(y.size(1));
}

torch::Tensor MlpRegressor::Predict(const torch::Tensor& x) const {
  auto m = mean;  // a handle: forward() is not const
  return ForwardInChunks([&](const torch::Tensor& c) { return m->forward(c); }, x);
}

torch::Tensor MlpRegressor::LogLik(const torch::Tensor& x, const torch::Tensor& y) const {
  torch::NoGradGuard no_grad;
  return DiagGaussianLogLik(y, Predict(x), log_sigma);
}

RegressorFit FitMlpRegressor(const torch::Tensor& x_train, const torch::Tensor& y_train, const torch::Tensor& x_val,
                             const torch::Tensor& y_val, int64_t hidden, int64_t depth, bool learn_scale,
                             const TrainOptions& o, torch::Generator& gen,
                             const std::function<double(const MlpRegressor&)>& val_score) {
  RegressorFit fit;
  auto& m = fit.model;
  m.mean = ReluMlp(ReluMlpOptions(x_train.size(1), y_train.size(1), hidden, depth), gen);
  // Standardised targets: sigma = 1 (log 0) is the marginal's scale, a neutral start.
  m.log_sigma = torch::zeros({y_train.size(1)}).set_requires_grad(learn_scale);
  auto params = m.mean->parameters();
  if (learn_scale) params.push_back(m.log_sigma);
  const auto loss = [&](const torch::Tensor& idx) {
    const auto y = y_train.index_select(0, idx);
    return -DiagGaussianLogLik(y, m.mean->forward(x_train.index_select(0, idx)), m.log_sigma).mean();
  };
  const auto validate = [&] { return val_score ? val_score(m) : m.LogLik(x_val, y_val).mean().item<double>(); };
  fit.stats = TrainWithEarlyStopping(params, x_train.size(0), o, gen, loss, validate);
  return fit;
}

PairSplits SplitPairs(const Matrix& z, const Matrix& a, double train_fraction, double val_fraction, uint64_t seed,
                      const std::string& what) {
  GDLAM_CHECK(z.rows() == a.rows(), "{}: the codes z have {} rows but the actions a have {}; expected one row per pair",
              what, z.rows(), a.rows());
  CheckFinite(z, what, "z");
  CheckFinite(a, what, "a");
  const Split s = RandomSplit(int(z.rows()), train_fraction, val_fraction, seed, what);
  const auto z_std = Standardizer::Fit(Rows(z, s.train)), a_std = Standardizer::Fit(Rows(a, s.train));
  const auto part = [&](const std::vector<int>& rows) {
    return PairTensors{ToTensor(z_std.Apply(Rows(z, rows))), ToTensor(a_std.Apply(Rows(a, rows)))};
  };
  return PairSplits{part(s.train), part(s.val), part(s.test)};
}

Matrix ShufflePairing(const Matrix& a, uint64_t seed) {
  // A fixed odd offset keeps the shuffle's permutation apart from RandomSplit's (same seed).
  return Rows(a, Permutation(int(a.rows()), seed ^ 0x9E3779B97F4A7C15ull));
}

}  // namespace gdlam::eval
