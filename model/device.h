// Which device a process computes on (train.device, --device), and step timing that is right on
// both: wall clock on the CPU, CUDA events on a GPU (whose work runs asynchronously).
#pragma once

#include <torch/torch.h>

#include <memory>
#include <string>
#include <vector>

#include "proto/config.pb.h"  // pb::TrainConfig::Device

namespace gdlam::model {

/// CUDA devices this process sees: 0 without a GPU, and in a build without the CUDA code path.
int CudaDeviceCount();
/// True when this build has the CUDA code path (GDLAM_CUDA).
bool BuiltWithCuda();

/// The device for a worker: AUTO is CUDA where this host has a GPU, else the CPU. On CUDA the
/// worker takes GPU `local_rank` (its index among the workers on this host) and makes it current
/// before any other CUDA call; more workers on a host than GPUs is an error naming both counts.
torch::Device ChooseWorkerDevice(pb::TrainConfig::Device want, int local_rank, int local_size);

/// A --device flag: "auto", "cpu", "cuda" or "cuda:N". "auto" and "cuda" take GPU
/// `local_rank` modulo the host's GPUs (ranks of one mpirun spread over them). Unknown names and
/// a CUDA device that is not there are UserErrors naming the flag.
torch::Device ParseDeviceFlag(const std::string& flag, int local_rank = 0);

/// Where a module computes: the device of its first parameter (the CPU when it has none).
torch::Device DeviceOf(const torch::nn::Module& m);

/// A GPU's memory as its caching allocator sees it: the peak bytes allocated since the process
/// started and the device's total. Zeros on the CPU (the host has no such counter here).
struct DeviceMemory {
  size_t peak_bytes = 0, total_bytes = 0;
};
DeviceMemory MemoryOf(torch::Device device);
/// Restarts the allocator's peak at what is allocated now, and returns that (0 on the CPU).
size_t ResetPeakMemory(torch::Device device);
/// Waits for the device's queued work (nothing to wait for on the CPU).
void Synchronize(torch::Device device);
/// Host bytes to `device` without a host wait: the tensor itself on the CPU, else a pinned copy
/// sent asynchronously (a pageable copy would wait for the stream; LibTorch's caching host
/// allocator keeps the pinned block until the copy is done).
torch::Tensor ToDevice(const torch::Tensor& host, torch::Device device);
/// A few values known on the host (normalisation constants), with `options`' dtype and device,
/// through ToDevice: `torch::tensor(values, cuda_options)` copies from pageable memory and so
/// waits for everything queued on the stream.
torch::Tensor SmallConstant(const std::vector<float>& values, const torch::TensorOptions& options);

/// The one line an out-of-memory error of a training step becomes: the device, the step, the
/// per-worker batch (and its micro-batches), the peak and the limit where the device has them, and
/// what to change.
std::string OutOfMemoryMessage(torch::Device device, int64_t step, int64_t per_worker_batch, int64_t grad_accum,
                               bool activation_checkpointing);

/// Seconds between marks of one step. On the CPU, wall clock. On a GPU, events recorded on the
/// current stream: Elapsed() synchronises with the last mark, so call it once per step, after
/// the step's one host read has synchronised anyway.
class StepTimer {
 public:
  explicit StepTimer(torch::Device device);
  ~StepTimer();
  /// Starts interval `i` (0..3) now; End(i) closes it.
  void Begin(int i);
  void End(int i);
  /// Seconds in interval i (summed over its Begin/End pairs since Reset).
  double Elapsed(int i);
  void Reset();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace gdlam::model
