// Optimizer-step benchmark (issue 11): the replicated AdamW against the sharded one's update on
// one worker (the whole shard, LocalCommunicator), over the same tensors, one thread: grad norm,
// clip scale and update, best of 3. Tells whether the sharded path's per-element work matches.
// Usage: bench_optimizer [--mparams 50]
#include <chrono>
#include <cstdio>
#include <cstring>

#include "worker/adamw.h"          // AdamW
#include "worker/communicator.h"   // MakeLocalCommunicator
#include "worker/grad_buckets.h"   // GradBuckets
#include "worker/sharded_adamw.h"  // ShardedAdamW

using namespace gdlam::worker;
using Clock = std::chrono::steady_clock;
static double Since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

int main(int argc, char** argv) {
  double mparams = 50;
  for (int i = 1; i + 1 < argc; i += 2)
    if (!std::strcmp(argv[i], "--mparams")) mparams = std::atof(argv[i + 1]);
  torch::set_num_threads(1);
  auto comm = MakeLocalCommunicator();
  std::vector<torch::Tensor> a, b;
  std::vector<std::pair<std::string, torch::Tensor>> na, nb;
  const int64_t n = std::max<int64_t>(1, int64_t(mparams * 1e6 / (1024.0 * 1024.0)));
  for (int64_t i = 0; i < n; ++i) {  // 1024 x 1024 matrices and a bias each
    for (int64_t cols : {int64_t(1024), int64_t(1)}) {
      a.push_back(torch::randn({1024, cols}).requires_grad_(true));
      b.push_back(a.back().detach().clone());
      na.emplace_back("t" + std::to_string(a.size()), a.back());
      nb.emplace_back("t" + std::to_string(b.size()), b.back());
    }
  }
  GradBuckets::Options bo;
  bo.bucket_mb = 25, bo.shard = true;
  GradBuckets buckets(a, bo, comm.get());
  ShardedAdamW sharded(na, 0.9, 0.999, 1e-8, 1e-2, std::vector<bool>(a.size(), true), &buckets, comm.get());
  AdamW ref(nb, 0.9, 0.999, 1e-8, 1e-2);
  for (auto& p : a) p.mutable_grad() = torch::zeros_like(p);
  for (auto& p : b) p.mutable_grad() = torch::randn_like(p);
  buckets.BeginBackward(true);
  torch::Tensor loss = torch::zeros({});
  for (auto& p : a) loss = loss + p.sum();
  loss.backward();
  buckets.FinishBackward();
  double rep = 1e30, shd = 1e30, rep_norm = 1e30, shd_norm = 1e30;
  for (int k = 0; k < 3; ++k) {
    auto t0 = Clock::now();
    double sq = 0;
    for (auto& p : b) sq += p.grad().pow(2).sum().item<double>();
    for (auto& p : b) p.mutable_grad().mul_(0.999);
    rep_norm = std::min(rep_norm, Since(t0));
    t0 = Clock::now();
    ref.Step(1e-3);
    rep = std::min(rep, Since(t0));
    t0 = Clock::now();
    sq += sharded.GradSquaredNorm();
    sharded.ScaleGrad(0.999);
    shd_norm = std::min(shd_norm, Since(t0));
    t0 = Clock::now();
    sharded.Step(1e-3);
    shd = std::min(shd, Since(t0));
  }
  std::printf("optimizer over %.1f M parameters, 1 thread, best of 3:\n", double(n) * 1025 * 1024 / 1e6);
  std::printf("  replicated: norm+clip %.3f s, AdamW %.3f s\n", rep_norm, rep);
  std::printf("  sharded (W=1, whole shard): norm+clip %.3f s, AdamW+all-gather %.3f s; sharded / replicated %.2f\n",
              shd_norm, shd, (shd_norm + shd) / (rep_norm + rep));
  return 0;
}
