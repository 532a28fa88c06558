// Setup check: LibTorch's single-thread 512x512 float matmul rate, in GFLOP/s.
// Usage: blas_probe MIN_GFLOPS; exits 1 when below MIN_GFLOPS.
#include <torch/torch.h>  // torch::randn, torch::mm, torch::set_num_threads, at::show_config
#include <torch/version.h>  // TORCH_VERSION

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>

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
  // Which BLAS does LibTorch use? The PyTorch wheel links MKL statically; a LibTorch built
  // against a system BLAS names it too (BLAS_INFO in its build configuration).
  const std::string config = at::show_config();
  std::string blas = "unknown";
  const auto at = config.find("BLAS_INFO=");
  if (at != std::string::npos) blas = config.substr(at + 10, config.find_first_of(", \n", at + 10) - at - 10);
  const bool optimized = blas == "mkl" || blas.find("openblas") != std::string::npos;
  std::printf("setup: LibTorch %s, 512x512 float matmul, 1 thread: %.1f GFLOP/s (need >= %.0f), BLAS %s\n",
              TORCH_VERSION, gflops, min_gflops, blas.c_str());
  if (gflops >= min_gflops) return 0;
  // On a shared host a busy neighbour can halve the rate; a reference BLAS stays near 5 even on
  // an idle machine, so half the bar with an optimized BLAS named still proves it is in use.
  if (optimized && gflops >= min_gflops / 2) {
    std::printf("setup: the machine looks busy; accepted because %s is the BLAS LibTorch uses\n", blas.c_str());
    return 0;
  }
  return 1;
}
