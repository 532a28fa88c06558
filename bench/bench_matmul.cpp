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

double Best(double flop, const std::function<void()>& mm) {
  for (int i = 0; i < 2; ++i) mm();
  double best = 1e30;
  for (int rep = 0; rep < 5; ++rep) {
    const int iters = flop <= 3e8 ? 10 : 3;
    const auto t0 = std::chrono::steady_clock::now();
    for (int i = 0; i < iters; ++i) mm();
    best = std::min(best, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() / iters);
  }
  return flop / best / 1e9;
}

// C[m, n] = op(A) B with op(A) [m, k]; `ta`: A is stored [k, m] and read transposed (the weight
// gradient of a Linear layer in backward).
struct Shape {
  int64_t m, k, n;
  bool ta;
  const char* what;
};

double TorchGflops(const Shape& s, int threads) {
  torch::set_num_threads(threads);
  auto a = s.ta ? torch::randn({s.k, s.m}) : torch::randn({s.m, s.k});
  auto b = torch::randn({s.k, s.n});
  if (s.ta) return Best(2.0 * s.m * s.k * s.n, [&] { torch::mm(a.t(), b); });
  return Best(2.0 * s.m * s.k * s.n, [&] { torch::mm(a, b); });
}
double TorchGflops(int64_t n, int threads) { return TorchGflops({n, n, n, false, ""}, threads); }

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

double OpenBlasGflops(const OpenBlas& o, const Shape& s, int threads) {
  o.set_threads(threads);
  std::vector<float> a(size_t(s.m * s.k)), b(size_t(s.k * s.n)), c(size_t(s.m * s.n));
  auto ra = torch::randn({s.m * s.k}), rb = torch::randn({s.k * s.n});
  std::copy(ra.data_ptr<float>(), ra.data_ptr<float>() + s.m * s.k, a.data());
  std::copy(rb.data_ptr<float>(), rb.data_ptr<float>() + s.k * s.n, b.data());
  const int M = int(s.m), K = int(s.k), N = int(s.n);
  // CblasRowMajor = 101, CblasNoTrans = 111, CblasTrans = 112
  return Best(2.0 * s.m * s.k * s.n, [&] {
    o.sgemm(101, s.ta ? 112 : 111, 111, M, N, K, 1.0f, a.data(), s.ta ? M : K, b.data(), N, 0.0f, c.data(), N);
  });
}
double OpenBlasGflops(const OpenBlas& o, int64_t n, int threads) { return OpenBlasGflops(o, {n, n, n, false, ""}, threads); }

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
  // The products of configs/bench.pbtxt's step at batch 8 (2048 tokens, width 384, MLP 1536), on
  // one thread, as `gdlam bench step --batch 8 --threads 1` runs them.
  std::printf("the bench step's products, 1 thread (GFLOP/s):\n");
  for (const Shape& s : {Shape{2048, 384, 384, false, "qkv/out projection"}, Shape{2048, 384, 1536, false, "MLP up"},
                         Shape{2048, 1536, 384, false, "MLP down"}, Shape{384, 2048, 1536, true, "MLP up, weight grad"},
                         Shape{1536, 2048, 384, true, "MLP down, weight grad"}}) {
    const double t = TorchGflops(s, 1), o = OpenBlasGflops(ob, s, 1);
    std::printf("  %-22s [%4ld x %4ld] x [%4ld x %4ld]%s: LibTorch %6.1f, OpenBLAS %6.1f (LibTorch / OpenBLAS %.2f)\n",
                s.what, long(s.m), long(s.k), long(s.k), long(s.n), s.ta ? "^T" : "  ", t, o, t / o);
  }
  return 0;
}
