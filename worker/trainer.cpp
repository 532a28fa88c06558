#include "worker/trainer.h"

#include <ATen/CPUGeneratorImpl.h>  // at::make_generator<at::CPUGeneratorImpl>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>

#include "checkpoints/checkpoint.h"  // WriteTensors, ReadTensors, LoadInto
#include "common/error.h"            // GDLAM_CHECK
#include "data/rng.h"                // SplitMix64
#include "model/weight_decay.h"      // DecayedParameters
#include "worker/precompute.h"       // FeatureIdentityOf

namespace gdlam::worker {

namespace {
using Clock = std::chrono::steady_clock;
double Since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }
// Test-only switch (issue 4): GDLAM_TEST_NAN=<worker>:<first step> makes that worker's loss NaN
// from that step on, to exercise the joint skip and the stop after too many in a row.
bool InjectNonFinite(int rank, int64_t step) {
  static const char* s = std::getenv("GDLAM_TEST_NAN");
  int r = -1;
  long long from = -1;
  return s && std::sscanf(s, "%d:%lld", &r, &from) == 2 && r == rank && step >= from;
}

}  // namespace

Trainer::Trainer(const pb::Config& cfg, const std::string& weights, Communicator* comm, const data::Mixture& sources,
                 data::LoaderState start)
    : cfg_(cfg), comm_(comm) {
  const int W = comm->size();
  const int per_worker = cfg.train().batch_size() / W;
  // The CUDA path (cuda:local_rank, pinned host buffers for the buckets) is not built: Debian's
  // LibTorch is CPU-only, so it could be neither compiled nor tested here.
  GDLAM_CHECK(cfg.model().device() == "cpu", "model.device = '{}': this build trains on the CPU only (the CUDA path is "
              "not built; Debian's LibTorch has no CUDA)", cfg.model().device());
  torch::manual_seed(int64_t(cfg.train().seed()));  // identical initial model on every worker
  model_ = model::GdlamModel(cfg, weights);
  model_->train();
  std::vector<torch::Tensor> params, frozen;
  for (auto& item : model_->named_parameters()) {
    if (item.value().requires_grad()) {
      trainable_.emplace_back(item.key(), item.value());
      params.push_back(item.value());
    } else {
      frozen.push_back(item.value());
    }
  }
  tokenizer_crc_ = checkpoints::TensorsCrc(frozen);
  const auto& t = cfg.train();
  std::vector<bool> decay;
  const auto decayed = model::DecayedParameters(*model_, t.decay_all());
  for (size_t i = 0; i < trainable_.size(); ++i) {
    GDLAM_ASSERT(decayed[i].first == trainable_[i].first, "decay flags out of order at {}", trainable_[i].first);
    decay.push_back(decayed[i].second);
  }
  buckets_ = std::make_unique<GradBuckets>(params, t.bucket_mb(), comm, t.optimizer_sharding());
  if (t.optimizer_sharding())
    sharded_ = std::make_unique<ShardedAdamW>(trainable_, t.adam_beta1(), t.adam_beta2(), t.adam_eps(), t.weight_decay(),
                                              decay, buckets_.get(), comm);
  else
    adamw_ = std::make_unique<AdamW>(trainable_, t.adam_beta1(), t.adam_beta2(), t.adam_eps(), t.weight_decay(), decay);
  data::LoaderOptions lo;
  lo.world = W;
  lo.rank = comm->rank();
  lo.per_worker_batch = per_worker;
  lo.state = start;
  if (!cfg.data().feature_cache().empty()) {  // tokens from gdlam precompute: the tokenizer is skipped
    // One dataset only: config.cpp refuses a cache with data.sources.
    cache_ = data::FeatureCache::Open(cfg.data().feature_cache(), *sources.source(0).store, FeatureIdentityOf(model_, cfg));
    lo.cache = cache_.get();
  }
  loader_ = std::make_unique<data::PairLoader>(sources, cfg.data(), lo);
}

void Trainer::SyncParameters() {
  // Same architecture everywhere? Compare parameter counts first: a broadcast into a different
  // model would be meaningless.
  double numel = 0;
  for (const auto& [n, p] : trainable_) numel += double(p.numel());
  const double lo = comm_->AllreduceMin(numel), hi = comm_->AllreduceMax(numel);
  GDLAM_CHECK(lo == hi, "workers built different models ({} vs {} trainable parameters): they must share one config",
              lo, hi);
  torch::NoGradGuard no_grad;
  for (auto& [n, p] : trainable_) comm_->Broadcast(p.data_ptr<float>(), size_t(p.numel()), 0);
  std::vector<torch::Tensor> all;
  for (auto& [n, p] : trainable_) all.push_back(p);
  const double crc = double(checkpoints::TensorsCrc(all)), tok = double(tokenizer_crc_);
  GDLAM_CHECK(comm_->AllreduceMin(crc) == comm_->AllreduceMax(crc), "workers hold different parameters after the broadcast");
  GDLAM_CHECK(comm_->AllreduceMin(tok) == comm_->AllreduceMax(tok),
              "workers loaded different tokenizer weights (is model.tokenizer.weights the same file on every node?)");
}

model::StepNoise Trainer::Noise(const data::Batch& b) const {
  // Each sample's noise is keyed by (seed, its global stream position): it does not depend on
  // which worker or micro-batch it lands in, so W workers x b equal one worker x W b.
  const auto& m = cfg_.model();
  const int64_t N = m.num_groups(), T = m.tokens_per_group(), d = m.latent_dim();
  std::vector<torch::Tensor> eps, u;
  for (int i = 0; i < b.size; ++i) {
    auto gen = at::make_generator<at::CPUGeneratorImpl>(data::SplitMix64(cfg_.train().seed() ^ data::SplitMix64(b.position[size_t(i)])));
    eps.push_back(at::randn({N, T, d}, gen, torch::TensorOptions().dtype(torch::kFloat)));
    u.push_back(at::rand({1}, gen, torch::TensorOptions().dtype(torch::kFloat)));
  }
  model::StepNoise noise{torch::stack(eps), torch::cat(u), {}};
  // train.oracle_code: the pair's true action or factors (a diagnostic, config.proto).
  const auto oracle = cfg_.train().oracle_code();
  if (oracle != pb::TrainConfig::OFF) {
    const bool action = oracle == pb::TrainConfig::ACTION;
    const auto& v = action ? b.net_action : b.factors;
    GDLAM_CHECK(!v.empty() && v.size() % size_t(b.size) == 0,
                "train.oracle_code = {}: the training data ({}) have no {} per pair", action ? "ACTION" : "FACTORS",
                cfg_.data().sources_size() ? "data.sources" : cfg_.data().path(),
                action ? "common actions" : "ground-truth factors (synthetic data only)");
    noise.oracle = torch::from_blob(const_cast<float*>(v.data()), {b.size, int64_t(v.size()) / b.size}, torch::kFloat).clone();
  }
  return noise;
}

pb::StepReport Trainer::Step(const pb::StepPlan& plan) {
  pb::StepReport r;
  r.set_rank(comm_->rank());
  r.set_step(plan.step());
  auto t0 = Clock::now();
  const data::Batch batch = loader_->Next();
  GDLAM_ASSERT(int64_t(batch.step) == plan.step(), "loader at step {}, plan at {}", batch.step, plan.step());
  r.set_data_s(Since(t0));
  const int64_t B = batch.size, S = batch.height, accum = cfg_.train().grad_accum(), micro = B / accum;
  auto x_t = torch::from_blob(const_cast<float*>(batch.x_t.data()), {B, 3, S, S}, torch::kFloat);
  auto x_t1 = torch::from_blob(const_cast<float*>(batch.x_t1.data()), {B, 3, S, S}, torch::kFloat);
  torch::Tensor u_t, u_t1;  // cached tokenizer tokens [B, P, D] (data.feature_cache)
  if (cache_) {
    u_t = torch::from_blob(const_cast<float*>(batch.u_t.data()), {B, cache_->tokens(), cache_->dim()}, torch::kFloat);
    u_t1 = torch::from_blob(const_cast<float*>(batch.u_t1.data()), {B, cache_->tokens(), cache_->dim()}, torch::kFloat);
  }
  const auto noise = Noise(batch);
  model::LossWeights w;
  const auto& l = cfg_.loss();
  w.pixel_mse = l.pixel_mse(), w.pixel_lpips = l.pixel_lpips(), w.anchor = l.anchor(), w.latent_mse = l.latent_mse(),
  w.latent_cos = l.latent_cos();
  w.beta_kl = plan.beta_kl(), w.lambda_mx = plan.lambda_mx(), w.lambda_gs = plan.lambda_gs(),
  w.lambda_ge = plan.lambda_ge(), w.lambda_orth = plan.lambda_orth();

  // Zero in place, never reset to undefined: from an undefined .grad LibTorch's AccumulateGrad
  // may adopt the incoming gradient buffer itself, and one buffer reaching two parameters (the
  // gradient of a sum) then aliases both .grads, so the next micro-batch is added twice.
  for (auto& [n, p] : trainable_) {
    if (p.grad().defined()) p.mutable_grad().zero_();
    else p.mutable_grad() = torch::zeros_like(p);
  }
  double fwd = 0, bwd = 0;
  std::map<std::string, double> sums, diag;
  std::vector<double> kl_groups(size_t(cfg_.model().num_groups()), 0.0);
  for (int64_t k = 0; k < accum; ++k) {
    auto t = Clock::now();
    const auto sl = [&](const torch::Tensor& x) { return x.narrow(0, k * micro, micro); };
    auto out = model_->Forward(sl(x_t), sl(x_t1), w, plan.anti_leak_p(),
                               {sl(noise.eps), sl(noise.anti_leak), noise.oracle.defined() ? sl(noise.oracle) : torch::Tensor()},
                               cache_ ? sl(u_t) : torch::Tensor(), cache_ ? sl(u_t1) : torch::Tensor());
    for (const auto& [name, v] : model::CodeDiagnostics(out.latents)) diag[name] += v / double(accum);
    fwd += Since(t);
    const auto& L = out.loss;
    for (const auto& [name, v] : std::vector<std::pair<const char*, torch::Tensor>>{
             {"total", L.total}, {"rec", L.rec}, {"pixel_mse", L.pixel_mse}, {"pixel_lpips", L.pixel_lpips},
             {"anchor", L.anchor}, {"latent_mse", L.latent_mse}, {"latent_cos", L.latent_cos}, {"kl", L.kl},
             {"mx", L.mx}, {"gs", L.gs}, {"ge", L.ge}, {"orth", L.orth}})
      sums[name] += v.item<double>() / double(accum);
    for (size_t g = 0; g < kl_groups.size(); ++g) kl_groups[g] += L.kl_per_group[int64_t(g)].item<double>() / double(accum);
    t = Clock::now();
    buckets_->BeginBackward(k == accum - 1);  // gradient accumulation: communicate on the last
    auto objective = L.total / double(accum);
    if (InjectNonFinite(comm_->rank(), plan.step())) {
      objective = objective * std::numeric_limits<float>::quiet_NaN();
      sums["total"] = std::numeric_limits<double>::quiet_NaN();
    }
    objective.backward();
    bwd += Since(t);
  }
  t0 = Clock::now();
  const double exposed = buckets_->FinishBackward();
  r.set_comm_exposed_s(exposed);
  r.set_comm_total_s(buckets_->comm_total_s());
  r.set_forward_s(fwd);
  r.set_backward_s(bwd);

  t0 = Clock::now();
  double sq = 0;
  if (sharded_) sq = sharded_->GradSquaredNorm();
  else
    for (auto& [n, p] : trainable_) sq += p.grad().pow(2).sum().item<double>();
  const double norm = std::sqrt(sq);
  r.set_grad_norm(norm);
  // Skip together: one small allreduce decides for every worker (gradients are identical after
  // the allreduce, losses are not).
  const bool bad_here = !std::isfinite(sums["total"]) || !std::isfinite(norm);
  const bool skip = comm_->AllreduceMax(bad_here ? 1.0 : 0.0) > 0;
  r.set_skipped(skip);
  double gather = 0;
  if (!skip) {
    const double clip = cfg_.train().grad_clip();
    if (clip > 0 && norm > clip) {
      torch::NoGradGuard g;
      if (sharded_) sharded_->ScaleGrad(clip / (norm + 1e-6));
      else
        for (auto& [n, p] : trainable_) p.mutable_grad().mul_(clip / (norm + 1e-6));
    }
    if (sharded_) {  // the parameter all-gather is communication no backward hides
      gather = sharded_->Step(plan.lr());
      r.set_comm_exposed_s(r.comm_exposed_s() + gather);
      r.set_comm_total_s(r.comm_total_s() + gather);
    } else {
      adamw_->Step(plan.lr());
    }
  }
  r.set_optimizer_s(Since(t0) - gather);
  r.set_pairs(B);
  r.set_total(sums["total"]), r.set_rec(sums["rec"]), r.set_pixel_mse(sums["pixel_mse"]),
      r.set_pixel_lpips(sums["pixel_lpips"]), r.set_anchor(sums["anchor"]), r.set_latent_mse(sums["latent_mse"]),
      r.set_latent_cos(sums["latent_cos"]), r.set_kl(sums["kl"]), r.set_mx(sums["mx"]), r.set_gs(sums["gs"]),
      r.set_ge(sums["ge"]), r.set_orth(sums["orth"]);
  for (double v : kl_groups) r.add_kl_per_group(v);
  for (const auto& [name, v] : diag) (*r.mutable_diagnostics())[name] = v;
  return r;
}

size_t Trainer::optimizer_state_bytes() const {
  if (sharded_) return sharded_->state_bytes();
  size_t n = 0;
  for (const auto& [name, p] : trainable_) n += 2 * size_t(p.numel()) * sizeof(float);
  return n;
}

void Trainer::Save(const std::string& dir, bool write) {
  const int64_t t = sharded_ ? sharded_->step_count() : adamw_->step_count();
  const size_t n = 2 * trainable_.size();
  // Datasets in the replicated layout's order: exp_avg:<name>, exp_avg_sq:<name> per parameter.
  // Sharded, each is gathered onto worker 0 as it is written (collective: every worker takes part
  // in each gather), so a save holds one whole moment at a time.
  const auto moment = [&](size_t k) {
    if (sharded_) return sharded_->GatherMoment(k / 2, k % 2 == 1);
    return k % 2 ? adamw_->exp_avg_sq()[k / 2] : adamw_->exp_avg()[k / 2];
  };
  size_t done = 0;
  if (!write) {
    if (sharded_)
      while (done < n) moment(done++);
    return;
  }
  GDLAM_ASSERT(!sharded_ || comm_->rank() == 0, "the sharded moments are gathered on worker 0, not {}", comm_->rank());
  try {
    checkpoints::WriteTensors(dir + "/model.h5", trainable_);
    checkpoints::WriteTensorsFrom(dir + "/optimizer.h5", n, [&](size_t k) {
      ++done;
      return std::pair{std::string(k % 2 ? "exp_avg_sq:" : "exp_avg:") + trainable_[k / 2].first, moment(k)};
    }, {{"adamw_step", t}});
  } catch (...) {
    if (sharded_)  // the other workers are in the gathers: complete them before reporting
      while (done < n) moment(done++);
    throw;
  }
}

void Trainer::Load(const std::string& dir) {
  // One layout for both modes (DESIGN 7): whole moments per parameter; the sharded optimizer
  // keeps its segments of them, for whatever W wrote them.
  checkpoints::LoadInto(checkpoints::ReadTensors(dir + "/model.h5"), trainable_, dir + "/model.h5");
  std::map<std::string, int64_t> attrs = {{"adamw_step", 0}};
  const auto opt = checkpoints::ReadTensors(dir + "/optimizer.h5", &attrs);
  std::vector<torch::Tensor> whole_m, whole_v;
  if (sharded_)
    for (const auto& [name, p] : trainable_) whole_m.push_back(torch::zeros_like(p)), whole_v.push_back(torch::zeros_like(p));
  auto& mt = sharded_ ? whole_m : adamw_->exp_avg();
  auto& vt = sharded_ ? whole_v : adamw_->exp_avg_sq();
  checkpoints::NamedTensors m, v;
  for (size_t i = 0; i < trainable_.size(); ++i) {
    m.emplace_back("exp_avg:" + trainable_[i].first, mt[i]);
    v.emplace_back("exp_avg_sq:" + trainable_[i].first, vt[i]);
  }
  checkpoints::LoadInto(opt, m, dir + "/optimizer.h5");
  checkpoints::LoadInto(opt, v, dir + "/optimizer.h5");
  if (sharded_) {
    sharded_->LoadMoments(whole_m, whole_v);
    sharded_->set_step_count(attrs["adamw_step"]);
  } else {
    adamw_->set_step_count(attrs["adamw_step"]);
  }
}

}  // namespace gdlam::worker
