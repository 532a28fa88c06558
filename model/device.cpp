#include "model/device.h"

#include <chrono>
#include <cstdlib>
#include <utility>
#include <vector>

#ifdef GDLAM_WITH_CUDA
#include <ATen/cuda/CUDAEvent.h>  // at::cuda::CUDAEvent
#include <c10/cuda/CUDACachingAllocator.h>  // getDeviceStats
#include <c10/cuda/CUDAGuard.h>  // CUDAGuard
#include <c10/cuda/CUDAFunctions.h>  // c10::cuda::set_device
#include <cuda_runtime_api.h>        // cudaMemGetInfo
#endif

#include <fmt/format.h>

#include "common/error.h"  // GDLAM_CHECK, UserError

namespace gdlam::model {

bool BuiltWithCuda() {
#ifdef GDLAM_WITH_CUDA
  return true;
#else
  return false;
#endif
}

int CudaDeviceCount() { return BuiltWithCuda() ? int(torch::cuda::device_count()) : 0; }

namespace {
torch::Device UseGpu(int index) {
#ifdef GDLAM_WITH_CUDA
  c10::cuda::set_device(c10::DeviceIndex(index));
#endif
  return torch::Device(torch::kCUDA, c10::DeviceIndex(index));
}
}  // namespace

torch::Device ChooseWorkerDevice(pb::TrainConfig::Device want, int local_rank, int local_size) {
  if (want == pb::TrainConfig::CPU) return torch::kCPU;
  const int gpus = CudaDeviceCount();
  if (want == pb::TrainConfig::AUTO && gpus == 0) return torch::kCPU;
  GDLAM_CHECK(BuiltWithCuda(), "train.device = CUDA: this build has no CUDA code path (configured with GDLAM_CUDA=OFF)");
  GDLAM_CHECK(gpus > 0, "train.device = CUDA: no GPU is visible to this process (CUDA reports 0 devices; "
              "CUDA_VISIBLE_DEVICES = '{}')", std::getenv("CUDA_VISIBLE_DEVICES") ? std::getenv("CUDA_VISIBLE_DEVICES") : "");
  GDLAM_CHECK(local_size <= gpus, "train.device = {}: {} workers on this host but {} GPU(s); start at most {} workers "
              "per host (mpirun -np 1+W) or set train.device = CPU", want == pb::TrainConfig::AUTO ? "AUTO" : "CUDA",
              local_size, gpus, gpus);
  return UseGpu(local_rank);
}

torch::Device ParseDeviceFlag(const std::string& flag, int local_rank) {
  if (flag == "cpu") return torch::kCPU;
  const int gpus = CudaDeviceCount();
  if (flag == "auto") return gpus > 0 ? UseGpu(local_rank % gpus) : torch::Device(torch::kCPU);
  int index = -1;
  if (flag == "cuda") {
    index = gpus > 0 ? local_rank % gpus : 0;
  } else if (flag.rfind("cuda:", 0) == 0) {
    char* end = nullptr;
    const long v = std::strtol(flag.c_str() + 5, &end, 10);
    if (end && *end == '\0' && end != flag.c_str() + 5 && v >= 0) index = int(v);
  }
  GDLAM_CHECK(index >= 0, "--device '{}': expected auto, cpu, cuda or cuda:N", flag);
  GDLAM_CHECK(BuiltWithCuda(), "--device {}: this build has no CUDA code path (configured with GDLAM_CUDA=OFF)", flag);
  GDLAM_CHECK(index < gpus, "--device {}: this process sees {} GPU(s)", flag, gpus);
  return UseGpu(index);
}

torch::Device DeviceOf(const torch::nn::Module& m) {
  const auto params = m.parameters();
  return params.empty() ? torch::Device(torch::kCPU) : params.front().device();
}

DeviceMemory MemoryOf(torch::Device device) {
  DeviceMemory m;
#ifdef GDLAM_WITH_CUDA
  if (device.is_cuda()) {
    namespace alloc = c10::cuda::CUDACachingAllocator;
    const auto stats = alloc::getDeviceStats(device.index());
    m.peak_bytes = size_t(stats.allocated_bytes[size_t(c10::CachingAllocator::StatType::AGGREGATE)].peak);
    size_t free = 0, total = 0;
    if (cudaMemGetInfo(&free, &total) == cudaSuccess) m.total_bytes = total;
  }
#else
  (void)device;
#endif
  return m;
}

size_t ResetPeakMemory(torch::Device device) {
#ifdef GDLAM_WITH_CUDA
  if (device.is_cuda()) {
    namespace alloc = c10::cuda::CUDACachingAllocator;
    alloc::resetPeakStats(device.index());
    return size_t(alloc::getDeviceStats(device.index()).allocated_bytes[size_t(c10::CachingAllocator::StatType::AGGREGATE)].current);
  }
#else
  (void)device;
#endif
  return 0;
}

void Synchronize(torch::Device device) {
#ifdef GDLAM_WITH_CUDA
  if (device.is_cuda()) {
    c10::cuda::CUDAGuard guard(device);  // this device, whichever is current
    c10::cuda::device_synchronize();
  }
#else
  (void)device;
#endif
}

torch::Tensor ToDevice(const torch::Tensor& host, torch::Device device) {
  if (device.is_cpu()) return host;
  if (!device.is_cuda()) return host.to(device);  // pinned memory is CUDA's (the meta device of test_families)
  return host.pin_memory().to(device, /*non_blocking=*/true);
}

torch::Tensor SmallConstant(const std::vector<float>& values, const torch::TensorOptions& options) {
  return ToDevice(torch::tensor(values, options.device(torch::kCPU)), options.device());
}

std::string OutOfMemoryMessage(torch::Device device, int64_t step, int64_t per_worker_batch, int64_t grad_accum,
                               bool activation_checkpointing) {
  const auto m = MemoryOf(device);
  const auto gib = [](size_t b) { return double(b) / double(size_t(1) << 30); };
  const std::string used = m.total_bytes ? fmt::format(": peak {:.2f} GiB allocated of the device's {:.2f} GiB", gib(m.peak_bytes),
                                                       gib(m.total_bytes))
                                         : std::string();
  std::string advice = "lower train.batch_size";
  if (per_worker_batch / grad_accum > 1) advice += ", raise train.grad_accum";
  if (!activation_checkpointing) advice += ", or set train.activation_checkpointing = true";
  return fmt::format("out of memory on {} at step {} with {} pairs per worker in {} micro-batch(es) of {}{}; {}",
                     device.str(), step, per_worker_batch, grad_accum, per_worker_batch / grad_accum, used, advice);
}

struct StepTimer::Impl {
  explicit Impl(torch::Device d) : device(d) {}
  torch::Device device;
  using Clock = std::chrono::steady_clock;
  Clock::time_point start[4];
  double seconds[4] = {0, 0, 0, 0};
#ifdef GDLAM_WITH_CUDA
  std::vector<std::pair<at::cuda::CUDAEvent, at::cuda::CUDAEvent>> events[4];
#endif
  bool gpu() const { return device.is_cuda(); }
};

StepTimer::StepTimer(torch::Device device) : impl_(std::make_unique<Impl>(device)) {}
StepTimer::~StepTimer() = default;

void StepTimer::Begin(int i) {
#ifdef GDLAM_WITH_CUDA
  if (impl_->gpu()) {
    impl_->events[i].emplace_back(cudaEventDefault, cudaEventDefault);  // timing enabled
    impl_->events[i].back().first.record();
    return;
  }
#endif
  impl_->start[i] = Impl::Clock::now();
}

void StepTimer::End(int i) {
#ifdef GDLAM_WITH_CUDA
  if (impl_->gpu()) {
    impl_->events[i].back().second.record();
    return;
  }
#endif
  impl_->seconds[i] += std::chrono::duration<double>(Impl::Clock::now() - impl_->start[i]).count();
}

double StepTimer::Elapsed(int i) {
#ifdef GDLAM_WITH_CUDA
  if (impl_->gpu()) {
    double s = 0;
    for (auto& [a, b] : impl_->events[i]) {
      b.synchronize();
      s += double(a.elapsed_time(b)) / 1e3;
    }
    return s;
  }
#endif
  return impl_->seconds[i];
}

void StepTimer::Reset() {
  for (int i = 0; i < 4; ++i) {
    impl_->seconds[i] = 0;
#ifdef GDLAM_WITH_CUDA
    impl_->events[i].clear();
#endif
  }
}

}  // namespace gdlam::model
