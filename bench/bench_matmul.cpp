// The machine's float matmul rate through LibTorch (the yardstick for model FLOPs utilisation),
// at the sizes the project reasons about, on one thread and on all threads, side by side.
// Usage: bench_matmul
#include <chrono>
#include <cstdio>
#include <thread>

// <torch/torch.h> comes from the shared precompiled header (cmake/Torch.cmake).

static double GflopsOf(int64_t n, int threads) {
  torch::set_num_threads(threads);
  auto a = torch::randn({n, n}), b = torch::randn({n, n});
  for (int i = 0; i < 2; ++i) torch::mm(a, b);
  double best = 1e30;
  for (int rep = 0; rep < 5; ++rep) {
    const int iters = n <= 512 ? 10 : 3;
    const auto t0 = std::chrono::steady_clock::now();
    for (int i = 0; i < iters; ++i) torch::mm(a, b);
    best = std::min(best, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() / iters);
  }
  return 2.0 * double(n) * double(n) * double(n) / best / 1e9;
}

int main() {
  const int cores = int(std::thread::hardware_concurrency());
  const double one512 = GflopsOf(512, 1), one1024 = GflopsOf(1024, 1), all1024 = GflopsOf(1024, cores);
  std::printf("matmul  512x512   1 thread : %6.1f GFLOP/s\n", one512);
  std::printf("matmul 1024x1024  1 thread : %6.1f GFLOP/s\n", one1024);
  std::printf("matmul 1024x1024 %2d threads: %6.1f GFLOP/s (%.2fx one thread)\n", cores, all1024, all1024 / one1024);
  return 0;
}
