// The machine's float matmul rate through LibTorch (the yardstick for model FLOPs utilisation),
// at the sizes the project reasons about, on one thread and on all threads, side by side; and
// the same products through Debian's OpenBLAS, so the BLAS inside LibTorch (the PyTorch wheel
// links MKL) is measured against the one the system offers, in the same run.
// Usage: bench_matmul
#include <dlfcn.h>
#include <torch/version.h>  // TORCH_VERSION

#include <chrono>
#include <cstdio>
#include <functional>
#include <thread>
#include <vector>

// <torch/torch.h> comes from the shared precompiled header (cmake/Torch.cmake).

namespace {

double Best(int64_t n, const std::function<void()>& mm) {
  for (int i = 0; i < 2; ++i) mm();
  double best = 1e30;
  for (int rep = 0; rep < 5; ++rep) {
    const int iters = n <= 512 ? 10 : 3;
    const auto t0 = std::chrono::steady_clock::now();
    for (int i = 0; i < iters; ++i) mm();
    best = std::min(best, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() / iters);
  }
  return 2.0 * double(n) * double(n) * double(n) / best / 1e9;
}

double TorchGflops(int64_t n, int threads) {
  torch::set_num_threads(threads);
  auto a = torch::randn({n, n}), b = torch::randn({n, n});
  return Best(n, [&] { torch::mm(a, b); });
}

// OpenBLAS opened privately (RTLD_LOCAL | RTLD_DEEPBIND): its cblas_sgemm, not a same-named
// symbol another loaded library exports.
using Sgemm = void (*)(int, int, int, int, int, int, float, const float*, int, const float*, int, float, float*, int);
using SetThreads = void (*)(int);
struct OpenBlas {
  Sgemm sgemm = nullptr;
  SetThreads set_threads = nullptr;
  const char* path = nullptr;
};
OpenBlas LoadOpenBlas() {
  OpenBlas o;
  for (const char* p : {"/usr/lib/x86_64-linux-gnu/openblas-openmp/libopenblas.so.0",
                        "/usr/lib/x86_64-linux-gnu/openblas-pthread/libopenblas.so.0", "libopenblas.so.0"}) {
    if (void* h = dlopen(p, RTLD_NOW | RTLD_LOCAL | RTLD_DEEPBIND)) {
      o.sgemm = reinterpret_cast<Sgemm>(dlsym(h, "cblas_sgemm"));
      o.set_threads = reinterpret_cast<SetThreads>(dlsym(h, "openblas_set_num_threads"));
      o.path = p;
      if (o.sgemm && o.set_threads) return o;
    }
  }
  return {};
}

double OpenBlasGflops(const OpenBlas& o, int64_t n, int threads) {
  o.set_threads(threads);
  std::vector<float> a(size_t(n * n)), b(size_t(n * n)), c(size_t(n * n));
  auto ra = torch::randn({n, n}), rb = torch::randn({n, n});
  std::copy(ra.data_ptr<float>(), ra.data_ptr<float>() + n * n, a.data());
  std::copy(rb.data_ptr<float>(), rb.data_ptr<float>() + n * n, b.data());
  const int N = int(n);
  // CblasRowMajor = 101, CblasNoTrans = 111
  return Best(n, [&] { o.sgemm(101, 111, 111, N, N, N, 1.0f, a.data(), N, b.data(), N, 0.0f, c.data(), N); });
}

}  // namespace

int main() {
  const int cores = int(std::thread::hardware_concurrency());
  const double one512 = TorchGflops(512, 1), one1024 = TorchGflops(1024, 1), all1024 = TorchGflops(1024, cores);
  std::printf("matmul  512x512   1 thread : %6.1f GFLOP/s\n", one512);
  std::printf("matmul 1024x1024  1 thread : %6.1f GFLOP/s\n", one1024);
  std::printf("matmul 1024x1024 %2d threads: %6.1f GFLOP/s (%.2fx one thread)\n", cores, all1024, all1024 / one1024);
  const std::string config = at::show_config();
  const auto at = config.find("BLAS_INFO=");
  std::printf("LibTorch %s, its BLAS: %s\n", TORCH_VERSION,
              at == std::string::npos ? "unknown" : config.substr(at + 10, config.find_first_of(", \n", at + 10) - at - 10).c_str());
  const OpenBlas ob = LoadOpenBlas();
  if (!ob.sgemm) {
    std::printf("OpenBLAS: not installed (libopenblas0-openmp), not compared\n");
    return 0;
  }
  const double o512 = OpenBlasGflops(ob, 512, 1), o1024 = OpenBlasGflops(ob, 1024, 1), oall = OpenBlasGflops(ob, 1024, cores);
  std::printf("OpenBLAS (%s):\n", ob.path);
  std::printf("sgemm   512x512   1 thread : %6.1f GFLOP/s (LibTorch / OpenBLAS %.2f)\n", o512, one512 / o512);
  std::printf("sgemm  1024x1024  1 thread : %6.1f GFLOP/s (LibTorch / OpenBLAS %.2f)\n", o1024, one1024 / o1024);
  std::printf("sgemm  1024x1024 %2d threads: %6.1f GFLOP/s (LibTorch / OpenBLAS %.2f)\n", cores, oall, all1024 / oall);
  return 0;
}
