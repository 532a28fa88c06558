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
#include "model/family.h"            // BuildModel
#include "model/precision.h"         // ApplyNumerics, AutocastScope
#include "model/weight_decay.h"      // DecayedParameters
#include "worker/device_inputs.h"    // SendBatch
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

// Test-only switch: GDLAM_TEST_OOM=<worker>:<step> raises LibTorch's out-of-memory error in that
// worker's forward at that step, the error a GPU's allocator raises.
bool InjectOutOfMemory(int rank, int64_t step) {
  static const char* s = std::getenv("GDLAM_TEST_OOM");
  int r = -1;
  long long at = -1;
  return s && std::sscanf(s, "%d:%lld", &r, &at) == 2 && r == rank && step == at;
}

}  // namespace

Trainer::Trainer(const pb::Config& cfg, const std::string& weights, Communicator* comm, const data::Mixture& sources,
                 data::LoaderState start)
    : cfg_(cfg), comm_(comm) {
  const int W = comm->size();
  const int per_worker = cfg.train().batch_size() / W;
  model::ApplyNumerics(cfg.train());  // before the first CUDA call: cuBLAS reads its workspace setting then
  device_ = model::ChooseWorkerDevice(cfg.train().device(), comm->local_rank(), comm->local_size());
  // GPU gradients go over NCCL (train.nccl; the reducer starts in SyncParameters) or through the
  // host buckets over MPI; the sharded optimizer on a GPU updates device memory, so NCCL only.
  const bool nccl = device_.is_cuda() && cfg.train().nccl();
  GDLAM_CHECK(!(device_.is_cuda() && cfg.train().optimizer_sharding() && !nccl),
              "train.optimizer_sharding on a GPU ({}) needs train.nccl = true (NCCL's reduce-scatter and all-gather)",
              device_.str());
  GDLAM_CHECK(cfg.train().grad_reduce() == pb::TrainConfig::FP32 || nccl,
              "train.grad_reduce = BF16 is NCCL's all-reduce on CUDA workers; this worker trains on {}", device_.str());
  torch::manual_seed(int64_t(cfg.train().seed()));  // identical initial model on every worker
  model_ = model::BuildModel(cfg, weights);  // built on the CPU: the same bits whatever the device
  model_->to(device_);
  timer_ = std::make_unique<model::StepTimer>(device_);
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
  GradBuckets::Options bo;
  bo.bucket_mb = t.bucket_mb(), bo.shard = t.optimizer_sharding(), bo.on_device = nccl;
  bo.reduce_type = t.grad_reduce() == pb::TrainConfig::BF16 ? torch::kBFloat16 : torch::kFloat;
  buckets_ = std::make_unique<GradBuckets>(params, bo, comm);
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
  lo.raw_inputs = device_.is_cuda();  // normalised on the GPU (worker/device_inputs.h)
  if (!cfg.data().feature_cache().empty()) {  // tokens from gdlam precompute: the tokenizer is skipped
    // One dataset only: config.cpp refuses a cache with data.sources.
    cache_ = data::FeatureCache::Open(cfg.data().feature_cache(), *sources.source(0).store, FeatureIdentityOf(*model_, cfg));
    lo.cache = cache_.get();
  }
  loader_ = std::make_unique<data::PairLoader>(sources, cfg.data(), lo);
}

void Trainer::SyncParameters() {
  if (device_.is_cuda() && cfg_.train().nccl() && !reducer_) {  // every worker is here, or none is
    reducer_ = MakeNcclReducer(comm_, device_);
    buckets_->UseDeviceReducer(reducer_.get());
  }
  // Same architecture everywhere? Compare parameter counts first: a broadcast into a different
  // model would be meaningless.
  double numel = 0;
  for (const auto& [n, p] : trainable_) numel += double(p.numel());
  const double lo = comm_->AllreduceMin(numel), hi = comm_->AllreduceMax(numel);
  GDLAM_CHECK(lo == hi, "workers built different models ({} vs {} trainable parameters): they must share one config",
              lo, hi);
  torch::NoGradGuard no_grad;
  for (auto& [n, p] : trainable_) {
    if (p.is_cpu()) {
      comm_->Broadcast(p.data_ptr<float>(), size_t(p.numel()), 0);
    } else {  // through host memory: MPI reads host pointers
      auto host = p.cpu();
      comm_->Broadcast(host.data_ptr<float>(), size_t(host.numel()), 0);
      p.copy_(host);
    }
  }
  std::vector<torch::Tensor> all;
  for (auto& [n, p] : trainable_) all.push_back(p);
  const double crc = double(checkpoints::TensorsCrc(all)), tok = double(tokenizer_crc_);
  GDLAM_CHECK(comm_->AllreduceMin(crc) == comm_->AllreduceMax(crc), "workers hold different parameters after the broadcast");
  GDLAM_CHECK(comm_->AllreduceMin(tok) == comm_->AllreduceMax(tok),
              "workers loaded different tokenizer weights (is model.tokenizer.weights the same file on every node?)");
  synced_ = true;
}

model::StepNoise Trainer::Noise(const data::Batch& b) const {
  // Each sample's noise is keyed by (seed, its global stream position): it does not depend on
  // which worker or micro-batch it lands in, so W workers x b equal one worker x W b.
  const auto shape = model_->NoiseShape();  // empty: the family draws no eps
  std::vector<torch::Tensor> eps, u;
  for (int i = 0; i < b.size; ++i) {
    auto gen = at::make_generator<at::CPUGeneratorImpl>(data::SplitMix64(cfg_.train().seed() ^ data::SplitMix64(b.position[size_t(i)])));
    if (!shape.empty()) eps.push_back(at::randn(shape, gen, torch::TensorOptions().dtype(torch::kFloat)));
    u.push_back(at::rand({1}, gen, torch::TensorOptions().dtype(torch::kFloat)));
  }
  // Drawn on the CPU and copied without a host wait: a CPU run and a GPU run see the same noise.
  model::StepNoise noise{eps.empty() ? torch::Tensor() : model::ToDevice(torch::stack(eps), device_),
                         model::ToDevice(torch::cat(u), device_), {}};
  // train.oracle_code: the pair's true action or factors (a diagnostic, config.proto).
  const auto oracle = cfg_.train().oracle_code();
  if (oracle != pb::TrainConfig::OFF) {
    const bool action = oracle == pb::TrainConfig::ACTION;
    const auto& v = action ? b.net_action : b.factors;
    GDLAM_CHECK(!v.empty() && v.size() % size_t(b.size) == 0,
                "train.oracle_code = {}: the training data ({}) have no {} per pair", action ? "ACTION" : "FACTORS",
                cfg_.data().sources_size() ? "data.sources" : cfg_.data().path(),
                action ? "common actions" : "ground-truth factors (synthetic data only)");
    const auto values = torch::from_blob(const_cast<float*>(v.data()), {b.size, int64_t(v.size()) / b.size}, torch::kFloat);
    noise.oracle = model::ToDevice(values.clone(), device_);
  }
  return noise;
}

pb::StepReport Trainer::Step(const pb::StepPlan& plan) {
  GDLAM_CHECK(synced_, "Trainer::Step (step {}) before SyncParameters: the workers' parameters are not synced{}", plan.step(),
              device_.is_cuda() && cfg_.train().nccl() ? " and the NCCL gradient buckets not started" : "");
  pb::StepReport r;
  r.set_rank(comm_->rank());
  r.set_step(plan.step());
  auto t0 = Clock::now();
  const data::Batch batch = loader_->Next();
  GDLAM_ASSERT(int64_t(batch.step) == plan.step(), "loader at step {}, plan at {}", batch.step, plan.step());
  r.set_data_s(Since(t0));
  const int64_t B = batch.size, accum = cfg_.train().grad_accum(), micro = B / accum;
  // The loader's host bytes on the device (a view on the CPU): on a GPU the raw frames and
  // float16 tokens, normalised there (worker/device_inputs.h), through pinned memory and
  // without waiting: the copy runs ahead of the forward on the stream, the host goes on.
  const auto in_dev = SendBatch(batch, cache_ ? cache_->tokens() : 0, cache_ ? cache_->dim() : 0, cfg_.data().normalize(), device_);
  const auto &x_t = in_dev.x_t, &x_t1 = in_dev.x_t1, &u_t = in_dev.u_t, &u_t1 = in_dev.u_t1;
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
  // The logged scalars stay on the device until one copy after backward: a GPU step then reads
  // the host once. Each is summed in double over the micro-batches, as the host sums were.
  constexpr int kForward = 0, kBackward = 1;
  timer_->Reset();
  torch::Tensor scalars;  // [terms | kl per group | diagnostics], double
  torch::Tensor usage;    // [K] codebook choices over the micro-batches (discrete families)
  std::vector<std::string> term_names, diag_names;
  int64_t kl_groups_n = 0;
  for (int64_t k = 0; k < accum; ++k) {
    timer_->Begin(kForward);
    const auto sl = [&](const torch::Tensor& x) { return x.defined() ? x.narrow(0, k * micro, micro) : x; };
    model::TrainInputs in{sl(x_t), sl(x_t1), sl(u_t), sl(u_t1), w, plan.anti_leak_p(),
                          {sl(noise.eps), sl(noise.anti_leak), sl(noise.oracle)}};
    model::TrainOutputs out;
    {  // train.precision: the forward under autocast; backward follows the dtypes it recorded
      model::AutocastScope autocast(device_, cfg_.train().precision());
      if (InjectOutOfMemory(comm_->rank(), plan.step())) TORCH_CHECK_WITH(OutOfMemoryError, false, "injected (GDLAM_TEST_OOM)");
      out = model_->TrainForward(in);
    }
    std::vector<torch::Tensor> parts;
    term_names.clear(), diag_names.clear();
    for (const auto& [name, v] : out.terms) {
      term_names.push_back(name);
      parts.push_back(v.detach().reshape({1}));
    }
    kl_groups_n = out.kl_per_group.defined() ? out.kl_per_group.numel() : 0;
    if (kl_groups_n) parts.push_back(out.kl_per_group.detach().reshape({-1}));
    for (const auto& [name, v] : out.diagnostics) {
      diag_names.push_back(name);
      parts.push_back(v.detach().reshape({1}));
    }
    auto these = torch::cat(parts).to(torch::kDouble) / double(accum);
    scalars = k == 0 ? these : scalars + these;
    if (out.code_usage.defined()) usage = k == 0 ? out.code_usage.detach() : usage + out.code_usage.detach();
    timer_->End(kForward);
    timer_->Begin(kBackward);
    buckets_->BeginBackward(k == accum - 1);  // gradient accumulation: communicate on the last
    auto objective = out.total / double(accum);
    if (InjectNonFinite(comm_->rank(), plan.step())) objective = objective * std::numeric_limits<float>::quiet_NaN();
    objective.backward();
    timer_->End(kBackward);
  }
  t0 = Clock::now();
  const double exposed = buckets_->FinishBackward();
  r.set_comm_exposed_s(exposed);

  t0 = Clock::now();
  // The squared gradient norm's float sums (replicated: one per parameter; sharded: one per
  // segment of this worker's shard) go into the same one copy and are added in double on the
  // host, in order.
  std::vector<torch::Tensor> host_parts = {scalars};
  if (sharded_) {
    host_parts.push_back(sharded_->GradSquaredParts().to(torch::kDouble));
  } else {
    std::vector<torch::Tensor> sq_each;
    for (auto& [n, p] : trainable_) sq_each.push_back(p.grad().pow(2).sum().reshape({1}));
    host_parts.push_back(torch::cat(sq_each).to(torch::kDouble));
  }
  if (usage.defined()) host_parts.push_back(usage.to(torch::kDouble));  // counts: exact in double
  const auto host = torch::cat(host_parts).cpu();  // the step's one host read
  const double* hv = host.data_ptr<double>();
  std::map<std::string, double> sums;
  const size_t n_terms = term_names.size(), G = size_t(kl_groups_n);
  for (size_t i = 0; i < n_terms; ++i) sums[term_names[i]] = hv[i];
  if (InjectNonFinite(comm_->rank(), plan.step())) sums["total"] = std::numeric_limits<double>::quiet_NaN();
  std::vector<double> kl_groups(hv + n_terms, hv + n_terms + G);
  std::map<std::string, double> diag;
  for (size_t i = 0; i < diag_names.size(); ++i) diag[diag_names[i]] = hv[n_terms + G + i];
  r.set_comm_total_s(buckets_->comm_total_s());  // after the host read: on a GPU it reads CUDA events
  r.set_forward_s(timer_->Elapsed(kForward));
  r.set_backward_s(timer_->Elapsed(kBackward));
  const double* sq_parts = hv + n_terms + G + diag_names.size();
  double sq = 0;
  if (sharded_) sq = sharded_->GradSquaredNorm(sq_parts);
  else
    for (size_t i = 0; i < trainable_.size(); ++i) sq += sq_parts[i];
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
  if (usage.defined()) {  // every worker's choices summed (small, every step), so all restart alike
    auto host_usage = host.narrow(0, host.numel() - usage.numel(), usage.numel()).to(torch::kFloat).contiguous();
    comm_->AllreduceSum(host_usage.data_ptr<float>(), size_t(host_usage.numel()));
    if (!skip) model_->AfterStep(plan.step(), cfg_.train().seed(), host_usage);
  }
  r.set_pairs(B);
  for (const auto& [name, v] : sums) (*r.mutable_losses())[name] = v;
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
    checkpoints::WriteTensors(dir + "/model.h5", WithStepState());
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

std::vector<std::pair<std::string, torch::Tensor>> Trainer::WithStepState() const {
  auto all = trainable_;
  for (auto& [name, t] : model_->StepState()) all.emplace_back("state:" + name, t);
  return all;
}

void Trainer::Load(const std::string& dir) {
  // One layout for both modes (DESIGN 7): whole moments per parameter; the sharded optimizer
  // keeps its segments of them, for whatever W wrote them.
  checkpoints::LoadInto(checkpoints::ReadTensors(dir + "/model.h5"), WithStepState(), dir + "/model.h5");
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
