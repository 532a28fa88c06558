// MINE (Appendix B (ii)). Symbols: z [n, dz] and a [n, da] are one split's standardised pairs;
// T [n] the critic's scores on the joint pairs, T_p [n] on the pairs (z_i, a_perm_p(i)).
//
// No moving-average bias correction (the original MINE paper's EMA of E[e^T] in the gradient's
// denominator): each step already averages the log-partition over B x permutations marginal
// samples (4096 with the paper's batch 1024 and our 4 permutations), which keeps the minibatch
// gradient bias small; the correction would add a rate the paper does not give; and it changes
// only the gradient, never the reported bound.
#include "eval/mine.h"

#include <chrono>
#include <cmath>

#include "eval/mlp_regressor.h"  // ReluMlp, TrainWithEarlyStopping, SplitPairs, ShufflePairing

namespace gdlam::eval {
namespace {

// Appendix B (ii): the Donsker-Varadhan bound in nats, E[T] - mean_p log mean_i e^{T_p,i}; each
// log-mean-exp is logsumexp - log n, stable for any score range.
torch::Tensor DonskerVaradhan(const torch::Tensor& t_joint, const std::vector<torch::Tensor>& t_marg) {
  auto log_partition = torch::zeros({}, t_joint.options());
  for (const auto& t : t_marg) log_partition = log_partition + (torch::logsumexp(t, 0) - std::log(double(t.size(0))));
  return t_joint.mean() - log_partition / double(t_marg.size());
}

// The critic on (z_i, a_perm(i)) for every row i; perm empty: the joint pairs.
torch::Tensor Scores(ReluMlp& critic, const torch::Tensor& z, const torch::Tensor& a, const torch::Tensor& perm) {
  const auto x = torch::cat({z, perm.defined() ? a.index_select(0, perm) : a}, 1);  // [n, dz + da]
  return critic->forward(x).squeeze(1);                                             // [n]
}

// The bound of a whole split with fixed permutations, evaluated in chunks without gradients.
double SplitBoundNats(ReluMlp& critic, const PairTensors& s, const std::vector<torch::Tensor>& perms) {
  const auto f = [&](const torch::Tensor& x) { return critic->forward(x).squeeze(1); };
  const auto t_joint = ForwardInChunks(f, torch::cat({s.z, s.a}, 1)).to(torch::kDouble);
  std::vector<torch::Tensor> t_marg;
  for (const auto& p : perms)
    t_marg.push_back(ForwardInChunks(f, torch::cat({s.z, s.a.index_select(0, p)}, 1)).to(torch::kDouble));
  return DonskerVaradhan(t_joint, t_marg).item<double>();
}

std::vector<torch::Tensor> Permutations(int64_t n, int count, torch::Generator& gen) {
  std::vector<torch::Tensor> p;
  for (int i = 0; i < count; ++i) p.push_back(torch::randperm(n, gen, torch::kLong));
  return p;
}

}  // namespace

NeuralEstimate Mine(const Matrix& z, const Matrix& a, const pb::NeuralMiConfig& cfg, double train_fraction,
                    double val_fraction, uint64_t seed, const ProgressFn& progress) {
  const auto t0 = std::chrono::steady_clock::now();
  const PairSplits d = SplitPairs(z, a, train_fraction, val_fraction, seed, "MINE");
  auto gen = MakeGenerator(seed);
  ReluMlp critic(ReluMlpOptions(d.train.z.size(1) + d.train.a.size(1), 1, cfg.hidden(), cfg.depth()), gen);
  const int P = cfg.permutations();
  // Fixed validation permutations: every validation scores the same product-of-marginals
  // pairs, so early stopping compares critics, not permutation noise.
  const auto val_perms = Permutations(d.val.z.size(0), P, gen);
  const double ln2 = std::log(2.0);

  const auto loss = [&](const torch::Tensor& idx) {
    const auto zb = d.train.z.index_select(0, idx), ab = d.train.a.index_select(0, idx);
    std::vector<torch::Tensor> t_marg;
    for (const auto& p : Permutations(idx.size(0), P, gen)) t_marg.push_back(Scores(critic, zb, ab, p));
    return -DonskerVaradhan(Scores(critic, zb, ab, {}), t_marg);
  };
  const auto validate = [&] { return SplitBoundNats(critic, d.val, val_perms) / ln2; };
  const TrainOptions o = FromProto(cfg, "MINE", progress);
  const TrainStats st = TrainWithEarlyStopping(critic->parameters(), d.train.z.size(0), o, gen, loss, validate);

  NeuralEstimate r;
  r.value = SplitBoundNats(critic, d.test, Permutations(d.test.z.size(0), P, gen)) / ln2;
  r.best_val = st.best_val, r.steps = st.steps;
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return r;
}

NeuralEstimate MineShuffled(const Matrix& z, const Matrix& a, const pb::NeuralMiConfig& cfg, double train_fraction,
                            double val_fraction, uint64_t seed, const ProgressFn& progress) {
  return Mine(z, ShufflePairing(a, seed), cfg, train_fraction, val_fraction, seed, progress);
}

}  // namespace gdlam::eval
