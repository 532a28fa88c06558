#include "bench/step_bench.h"

#include <fmt/format.h>
#include <torch/torch.h>

#include <kineto/ActivityType.h>                     // libkineto::ActivityType
#include <torch/csrc/autograd/profiler_kineto.h>  // the GPU's busy time

#include <chrono>
#include <cstdio>
#include <functional>
#include <set>

#include "common/error.h"       // GDLAM_CHECK
#include "model/device.h"       // ParseDeviceFlag, MemoryOf, ResetPeakMemory, Synchronize
#include "model/gdlam_model.h"  // GdlamModel
#include "model/precision.h"    // AutocastScope
#include "model/profile.h"      // FlopCounter, MemoryCounter
#include "worker/adamw.h"       // AdamW

namespace gdlam::bench {

namespace {
using Clock = std::chrono::steady_clock;
double Since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }
}  // namespace

namespace {
// The n^2 matmul rate of `dtype` on `device` (best of 5 rounds of 3), GFLOP/s.
double MatmulGflopsOn(torch::Device device, torch::ScalarType dtype, int64_t n) {
  const auto o = torch::TensorOptions().device(device).dtype(dtype);
  auto a = torch::randn({n, n}, o), b = torch::randn({n, n}, o);
  for (int i = 0; i < 2; ++i) torch::mm(a, b);
  model::Synchronize(device);
  double best = 1e30;
  for (int rep = 0; rep < 5; ++rep) {
    const auto t0 = Clock::now();
    for (int i = 0; i < 3; ++i) torch::mm(a, b);
    model::Synchronize(device);
    best = std::min(best, Since(t0) / 3);
  }
  return 2.0 * double(n * n * n) / best / 1e9;
}
}  // namespace

double MatmulGflops() { return MatmulGflopsOn(torch::kCPU, torch::kFloat, 1024); }

namespace {
// Seconds the GPU was busy while `f` ran: the union of the intervals of the device work Kineto
// records through CUPTI (kernels, copies, fills; overlapping streams counted once).
// -1 when it recorded none (LibTorch without Kineto's CUDA support or CUPTI).
double GpuBusySeconds(const std::function<void()>& f) {
  namespace prof = torch::autograd::profiler;
  using torch::profiler::impl::ActivityType;
  const torch::profiler::impl::ProfilerConfig config(torch::profiler::impl::ProfilerState::KINETO);
  const std::set<ActivityType> activities = {ActivityType::CPU, ActivityType::CUDA};
  prof::prepareProfiler(config, activities);
  prof::enableProfiler(config, activities);
  try {
    f();
  } catch (...) {
    prof::disableProfiler();
    throw;
  }
  const auto result = prof::disableProfiler();
  std::vector<std::pair<uint64_t, uint64_t>> spans;
  for (const auto& e : result->events()) {
    // Work on the device only: kernels, copies and fills (annotations and synchronisation
    // records span idle time).
    const auto kind = libkineto::ActivityType(e.activityType());
    const bool work = kind == libkineto::ActivityType::CONCURRENT_KERNEL || kind == libkineto::ActivityType::GPU_MEMCPY ||
                      kind == libkineto::ActivityType::GPU_MEMSET;
    if (work && e.endNs() > e.startNs()) spans.emplace_back(e.startNs(), e.endNs());
  }
  if (spans.empty()) return -1;
  std::sort(spans.begin(), spans.end());
  uint64_t busy = 0, lo = spans[0].first, hi = spans[0].second;
  for (const auto& [a, b] : spans) {
    if (a > hi) busy += hi - lo, lo = a;
    hi = std::max(hi, b);
  }
  busy += hi - lo;
  return double(busy) / 1e9;
}
}  // namespace

bool StepBench::has_cache_pair() const { return modes.size() > 1 && modes[0].name == "pixels" && modes[1].name == "cache"; }
double StepBench::cache_speedup() const { return has_cache_pair() ? modes[0].step_s / modes[1].step_s : 0; }
double StepBench::cache_predicted() const { return has_cache_pair() ? modes[0].gflop / modes[1].gflop : 0; }

std::string StepBench::Table() const {
  const bool cpu = device == "cpu";
  std::string s = fmt::format("bench step {}: batch {} pair(s) on {} in {}, {} thread(s), best of {} steps; matmul {} {:.1f} GFLOP/s\n",
                              config, batch, device, precision, threads, steps, cpu ? "1024^2 fp32" : "8192^2 " + precision,
                              matmul_gflops);
  s += fmt::format("  {:<11} {:>9} {:>11} {:>8} {:>10} {:>9} {:>6} {:>11} {:>10}{}\n", "mode", "step (s)", "forward (s)",
                   "pairs/s", "GFLOP", "GFLOP/s", "MFU", "peak (MB)", "loss", cpu ? "" : "  GPU idle");
  for (const auto& m : modes) {
    const std::string idle = cpu ? "" : m.idle_share() < 0 ? "  n/a" : fmt::format("  {:>8.3f}", m.idle_share());
    s += fmt::format("  {:<11} {:>9.4f} {:>11.4f} {:>8.1f} {:>10.2f} {:>9.1f} {:>6.3f} {:>11.0f} {:>10.6f}{}\n", m.name,
                     m.step_s, m.forward_s, m.pairs_s, m.gflop, m.gflops, m.mfu, m.peak_mb, m.loss, idle);
  }
  if (has_cache_pair())
    s += fmt::format("  cache speedup {:.2f}x; the counted FLOPs predict {:.2f}x; measured / predicted {:.2f}\n",
                     cache_speedup(), cache_predicted(), cache_speedup() / cache_predicted());
  return s;
}

std::string StepBench::ProfileTable(size_t top) const {
  double self = 0;
  for (const auto& row : profile) self += row.self_s;
  std::string s = fmt::format("profile of one {} step: {:.3f} s under the profiler, {:.3f} s of it inside operators\n",
                              modes.empty() ? "" : modes[0].name, profiled_step_s, self);
  s += fmt::format("  {:<40} {:>9} {:>6} {:>7} {:>9}\n", "operator (self time)", "ms", "share", "calls", "GFLOP/s");
  for (size_t i = 0; i < profile.size() && i < top; ++i) {
    const auto& row = profile[i];
    s += fmt::format("  {:<40} {:>9.1f} {:>6.3f} {:>7} {:>9}\n", row.name, 1e3 * row.self_s, row.self_s / profiled_step_s,
                     row.calls, row.flops > 0 ? fmt::format("{:.1f}", row.flops / row.self_s / 1e9) : std::string("-"));
  }
  return s;
}

StepBench RunStepBench(const pb::Config& cfg_in, const std::string& name, int batch, int steps, int threads,
                       const std::vector<std::string>& modes, bool profile, bool profile_shapes,
                       const std::string& device_flag, pb::TrainConfig::Precision precision) {
  model::MemoryCounter::Install();
  torch::set_num_threads(threads);
  const torch::Device dev = model::ParseDeviceFlag(device_flag);
  model::ApplyNumerics(cfg_in.train());  // train.tf32 as configured (off by default)
  const bool bf16 = precision == pb::TrainConfig::BF16;
  StepBench r;
  r.config = name, r.batch = batch, r.threads = threads, r.steps = steps;
  r.device = dev.str(), r.precision = bf16 ? "bf16" : "fp32";
  r.matmul_gflops = dev.is_cpu() ? MatmulGflops() : MatmulGflopsOn(dev, bf16 ? torch::kBFloat16 : torch::kFloat, 8192);
  const int64_t B = batch, S = cfg_in.data().image_size();
  torch::manual_seed(1);
  const auto x_t = (torch::rand({B, 3, S, S}) * 2 - 1).to(dev), x_t1 = (torch::rand({B, 3, S, S}) * 2 - 1).to(dev);
  model::LossWeights w;  // the schedules' end values (configs/paper.pbtxt)
  w.beta_kl = 1e-3, w.lambda_mx = 0.1, w.lambda_gs = 0.05, w.lambda_ge = 0.05, w.lambda_orth = 0.1;
  struct Plan {
    std::string name;
    bool cache, ckpt;
  };
  std::vector<Plan> plans;
  for (const auto& name : modes) {
    GDLAM_CHECK(name == "pixels" || name == "cache" || name == "cache+ckpt",
                "bench step: mode '{}' is not one of pixels, cache, cache+ckpt", name);
    plans.push_back({name, name != "pixels", name == "cache+ckpt"});
  }
  for (const auto& plan : plans) {
    pb::Config cfg = cfg_in;
    cfg.mutable_train()->set_activation_checkpointing(plan.ckpt);
    torch::manual_seed(int64_t(cfg.train().seed()));  // the same weights in every mode
    model::GdlamModel m(cfg);
    m->to(dev);
    m->train();
    std::vector<std::pair<std::string, torch::Tensor>> params;
    for (auto& item : m->named_parameters())
      if (item.value().requires_grad()) params.emplace_back(item.key(), item.value());
    worker::AdamW opt(params, 0.9, 0.999, 1e-8, 1e-2);
    torch::Tensor u_t, u_t1;  // the tokens a feature cache would hold
    if (plan.cache) {
      torch::NoGradGuard g;
      u_t = m->Tokenize(x_t), u_t1 = m->Tokenize(x_t1);
    }
    const auto noise_gen = [&] {
      torch::manual_seed(7);  // the same noise every step and mode
      auto eps = torch::randn({B, cfg.model().num_groups(), cfg.model().tokens_per_group(), cfg.model().latent_dim()});
      auto u = torch::rand({B});
      return model::StepNoise{eps.to(dev), u.to(dev), {}};
    };
    double loss = 0, forward_s = 0;
    // time_forward: end the forward with a device synchronisation to time it (a GPU then idles
    // until backward is queued, so on a GPU the step time comes from steps without it).
    const auto step = [&](bool time_forward) {
      for (auto& [n, p] : params)
        if (p.grad().defined()) p.mutable_grad().zero_();
      model::StepOutputs out;
      const auto noise = noise_gen();
      model::Synchronize(dev);
      const auto t0 = Clock::now();
      {
        model::AutocastScope autocast(dev, precision);
        out = m->Forward(x_t, x_t1, w, 0.1, noise, u_t, u_t1);
      }
      if (time_forward) {
        model::Synchronize(dev);
        forward_s = Since(t0);
      }
      out.loss.total.backward();
      opt.Step(1e-4);
      model::Synchronize(dev);  // the step ends when the device has finished it
      loss = out.loss.total.item<double>();  // read after: a read mid-step would idle a GPU
    };
    StepMode mode;
    mode.name = plan.name;
    step(true);  // warm-up: allocates the gradients, so the peak below is the step's working memory
    {
      model::MemoryCounter::ResetPeak();
      const int64_t before = dev.is_cpu() ? model::MemoryCounter::current() : int64_t(model::ResetPeakMemory(dev));
      model::FlopCounter counter;
      step(true);
      mode.gflop = counter.flops() / 1e9;
      const int64_t peak = dev.is_cpu() ? model::MemoryCounter::peak() : int64_t(model::MemoryOf(dev).peak_bytes);
      mode.peak_mb = double(peak - before) / 1e6;
      mode.loss = loss;
    }
    mode.step_s = mode.forward_s = 1e30;
    for (int i = 0; i < steps; ++i) {  // on the CPU the forward's end costs nothing: one set of steps
      const auto t0 = Clock::now();
      step(dev.is_cpu());
      mode.step_s = std::min(mode.step_s, Since(t0));
      if (dev.is_cpu()) mode.forward_s = std::min(mode.forward_s, forward_s);
    }
    if (!dev.is_cpu()) {
      for (int i = 0; i < steps; ++i) {
        step(true);
        mode.forward_s = std::min(mode.forward_s, forward_s);
      }
      // Busy time and wall time of the same step (the profiler's overhead on the host, if any,
      // counts as idle).
      // A profiler that cannot start costs the idle share only, not the other figures.
      const auto t0 = Clock::now();
      try {
        mode.gpu_busy_s = GpuBusySeconds([&] { step(false); });
      } catch (const std::exception& e) {
        std::fprintf(stderr, "bench step: the GPU's busy time is not measured (the profiler failed: %s)\n", e.what());
        mode.gpu_busy_s = -1;
      }
      mode.profiled_s = Since(t0);
    }
    if (profile && r.modes.empty()) {
      model::OpProfiler prof(profile_shapes);
      const auto t0 = Clock::now();
      step(true);
      r.profiled_step_s = Since(t0);
      r.profile = prof.rows();
    }
    mode.gflops = mode.gflop / mode.step_s;
    mode.pairs_s = double(B) / mode.step_s;
    mode.mfu = mode.gflops / r.matmul_gflops;
    r.modes.push_back(mode);
  }
  return r;
}

}  // namespace gdlam::bench
