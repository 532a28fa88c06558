// GDLAM training-step benchmark (issue 3): forward + backward time per pair, achieved GFLOP/s,
// and model FLOPs utilisation (MFU) = achieved / the 1024x1024 matmul rate measured in the same
// run on the same threads. FLOPs of the step are counted by the operator observer (forward and
// backward), and cross-checked against the analytic forward count.
// Usage: bench_model [--config configs/bench.pbtxt] [--steps 3] [--threads 1]
#include <chrono>
#include <cstdio>
#include <cstring>
#include <string>

#include "bench/step_bench.h"   // MatmulGflops
#include "common/error.h"       // UserError
#include "config/config.h"      // config::Load
#include "model/flops.h"        // AnalyticForwardFlops
#include "model/gdlam_model.h"  // GdlamModel
#include "model/profile.h"      // FlopCounter

using namespace gdlam;
using Clock = std::chrono::steady_clock;

int main(int argc, char** argv) {
  std::string path = "configs/bench.pbtxt";
  int steps = 3, threads = 1;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--config")) path = argv[i + 1];
    if (!std::strcmp(argv[i], "--steps")) steps = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--threads")) threads = std::atoi(argv[i + 1]);
  }
  try {
    torch::set_num_threads(threads);
    const pb::Config cfg = config::Load(path);
    torch::manual_seed(0);
    model::GdlamModel m(cfg);
    m->train();
    const int64_t B = cfg.train().batch_size(), S = cfg.data().image_size();
    auto x_t = torch::randn({B, 3, S, S}), x_t1 = torch::randn({B, 3, S, S});
    model::LossWeights w;
    w.beta_kl = 1e-3, w.lambda_mx = 0.1, w.lambda_gs = 0.05, w.lambda_ge = 0.05, w.lambda_orth = 0.1;
    auto step = [&] {
      m->zero_grad();
      auto out = m->Forward(x_t, x_t1, w, 0.1);
      out.loss.total.backward();
    };
    double step_flops = 0;
    {
      model::FlopCounter counter;  // one step, forward and backward
      step();
      step_flops = counter.flops();
    }
    double fwd_flops = 0;
    for (const auto& [name, f] : model::AnalyticForwardFlops(*m)) fwd_flops += f;
    double best = 1e30;
    for (int i = 0; i < steps; ++i) {
      const auto t0 = Clock::now();
      step();
      best = std::min(best, std::chrono::duration<double>(Clock::now() - t0).count());
    }
    const double peak = bench::MatmulGflops();
    const double achieved = step_flops / best / 1e9;
    std::printf("bench_model %s: batch %lld pairs at %lldx%lld, %d thread(s)\n", path.c_str(), (long long)B, (long long)S,
                (long long)S, threads);
    std::printf("  step (fwd+bwd)  %9.1f ms   %8.2f ms per pair (best of %d)\n", best * 1e3, best * 1e3 / double(B), steps);
    std::printf("  step FLOPs      %9.2f GFLOP counted (forward analytic %.2f GFLOP, ratio %.2f)\n", step_flops / 1e9,
                fwd_flops * double(B) / 1e9, step_flops / (fwd_flops * double(B)));
    std::printf("  achieved        %9.1f GFLOP/s\n", achieved);
    std::printf("  matmul 1024^2   %9.1f GFLOP/s (same run, same threads)\n", peak);
    std::printf("  MFU             %9.1f %%\n", 100.0 * achieved / peak);
  } catch (const UserError& e) {
    std::fprintf(stderr, "bench_model: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
