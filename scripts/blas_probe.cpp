// Setup check: LibTorch's single-thread 512x512 float matmul rate, in GFLOP/s.
// Usage: blas_probe MIN_GFLOPS; exits 1 when below MIN_GFLOPS.
#include <torch/torch.h>  // torch::randn, torch::mm, torch::set_num_threads

#include <chrono>
#include <cstdio>
#include <cstdlib>

int main(int argc, char** argv) {
  const double min_gflops = argc > 1 ? std::atof(argv[1]) : 20.0;
  torch::set_num_threads(1);
  const int64_t n = 512;
  auto a = torch::randn({n, n});
  auto b = torch::randn({n, n});
  for (int i = 0; i < 3; ++i) torch::mm(a, b);  // warm-up
  double best = 1e30;
  for (int rep = 0; rep < 5; ++rep) {
    const int iters = 20;
    auto t0 = std::chrono::steady_clock::now();
    for (int i = 0; i < iters; ++i) torch::mm(a, b);
    double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() / iters;
    if (s < best) best = s;
  }
  const double gflops = 2.0 * n * n * n / best / 1e9;
  std::printf("setup: LibTorch 512x512 float matmul, 1 thread: %.1f GFLOP/s (need >= %.0f)\n", gflops, min_gflops);
  return gflops >= min_gflops ? 0 : 1;
}
