// Numbers computed where the model runs, read to the host once per phase rather than once per
// batch. A GPU asked for a value (`item()`, a blocking copy) drains its queue and sits idle while
// the host takes the value and prepares the next batch. Here each value is copied into pinned
// host memory on the current stream with no wait, and Wait() waits once.
#pragma once

#include <torch/torch.h>

#include <vector>

namespace gdlam::eval {

/// Host sums and lists filled from device tensors. On the CPU each value lands at once; on a GPU
/// it lands at Wait(). Values land in the order they were given, so a host sum adds the same
/// numbers in the same order whatever the device, and gives the same bits.
/// The destinations must stay where they are until Wait(), which the caller calls before reading
/// them; values may land earlier (when the queue holds kMaxQueuedBytes, so that a long export
/// does not pin its whole output).
class DeviceReads {
 public:
  DeviceReads() = default;
  DeviceReads(const DeviceReads&) = delete;
  DeviceReads& operator=(const DeviceReads&) = delete;
  static constexpr size_t kMaxQueuedBytes = size_t(64) << 20;

  /// to[k * stride] += the k-th value of v, widened to float64 on v's device, for k < v.numel().
  void AddTo(double* to, const torch::Tensor& v, int64_t stride = 1);
  /// Appends v's values, as float32 in row-major order, to *dst.
  void AppendTo(std::vector<float>* dst, const torch::Tensor& v);
  /// Waits for the copies and lands every queued value (nothing to wait for on the CPU).
  void Wait();
  /// Values queued and not yet landed.
  size_t pending() const { return queue_.size(); }

 private:
  struct Read {
    torch::Tensor host;                     // float64 or float32, contiguous, on the host
    double* add_to = nullptr;               // and its stride, or
    int64_t stride = 1;
    std::vector<float>* append_to = nullptr;
  };
  void Give(Read r, const torch::Tensor& v);
  static void Land(const Read& r);
  std::vector<Read> queue_;
  std::vector<torch::Device> devices_;  // to wait for
  size_t queued_bytes_ = 0;
};

}  // namespace gdlam::eval
