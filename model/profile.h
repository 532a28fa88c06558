// Measuring a forward pass the way the paper's "Compute comparison" table does (Appendix J):
// FLOPs counted by an operator observer (the "profiler count"), and peak activation memory from
// a counting CPU allocator. The analytic FLOP count lives in flops.h; model-info prints both.
#pragma once

#include <cstdint>
#include <map>
#include <string>

namespace gdlam::model {

/// Counts 2 * multiply-adds of every matrix product and convolution dispatched on this thread
/// while alive (aten::mm, addmm, bmm, baddbmm, convolution), from the operators' input shapes.
class FlopCounter {
 public:
  FlopCounter();
  ~FlopCounter();
  FlopCounter(const FlopCounter&) = delete;
  FlopCounter& operator=(const FlopCounter&) = delete;
  double flops() const;
  std::map<std::string, double> by_op() const;

 private:
  uint64_t handle_;
};

/// Replaces the CPU allocator by one that counts live bytes (installed once, process-wide).
class MemoryCounter {
 public:
  static void Install();
  static int64_t current();
  static int64_t peak();
  /// Sets the peak to the current value, to measure the next region.
  static void ResetPeak();
};

}  // namespace gdlam::model
