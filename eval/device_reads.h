// Numbers computed where the model runs, read to the host once per phase rather than value by
// value. A GPU asked for a value (`item()`, a blocking copy) drains its queue and sits idle while
// the host takes the value and prepares the next batch. Here a batch's values are joined on the
// device and copied into pinned host memory on the current stream with no wait (Flush), and
// Wait() waits once.
#pragma once

#include <torch/torch.h>

#include <optional>
#include <vector>

namespace gdlam::eval {

/// Host sums and lists filled from device tensors. On the CPU each value lands at once; on a GPU
/// it lands at Wait(). Values land in the order they were given, so a host sum adds the same
/// numbers in the same order whatever the device, and gives the same bits.
/// A device tensor is read at the next Flush(): it must not change in place before then (checked).
/// The destinations must stay where they are until Wait(), which the caller calls before reading
/// them; values may land earlier (when kMaxQueuedBytes are queued, so that a long export does not
/// pin its whole output).
class DeviceReads {
 public:
  DeviceReads() = default;
  DeviceReads(const DeviceReads&) = delete;
  DeviceReads& operator=(const DeviceReads&) = delete;
  static constexpr size_t kMaxQueuedBytes = size_t(64) << 20;  // staged on the device or copied to the host
  static constexpr size_t kMaxStaged = 4096;  // values joined by one Flush at most

  /// to[k * stride] += the k-th value of v, widened to float64 on v's device, for k < v.numel().
  void AddTo(double* to, const torch::Tensor& v, int64_t stride = 1);
  /// Appends v's values, as float32 in row-major order, to *dst.
  void AppendTo(std::vector<float>* dst, const torch::Tensor& v);
  /// Starts the copy of the device values given since the last Flush: one join and one copy per
  /// dtype (call it once per batch). No wait.
  void Flush();
  /// Flushes, waits for the copies and lands every queued value (nothing to wait for on the CPU).
  void Wait();
  /// Values queued and not yet landed.
  size_t pending() const { return queue_.size(); }

 private:
  struct Read {
    double* add_to = nullptr;  // with its stride, or
    int64_t stride = 1;
    std::vector<float>* append_to = nullptr;
    int chunk = -1;          // host tensor in chunks_ (-1: staged, not copied yet)
    int64_t offset = 0, n = 0;
  };
  struct Staged {  // device values of one dtype waiting for Flush
    std::vector<torch::Tensor> values;
    std::vector<int64_t> versions;  // of each value when given: an in-place change is an error
    std::vector<size_t> reads;      // their places in queue_
  };
  void Give(Read r, const torch::Tensor& v);
  static void Land(const Read& r, const torch::Tensor& host);
  void Copy(Staged* staged);
  std::vector<Read> queue_;
  std::vector<torch::Tensor> chunks_;  // host float64 or float32, pinned for device copies
  Staged doubles_, floats_;
  size_t queued_bytes_ = 0;
  std::optional<torch::Device> device_;  // of the values queued: the one to wait for
};

}  // namespace gdlam::eval
