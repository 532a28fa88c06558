// Measuring a forward pass the way the paper's "Compute comparison" table does (Appendix J):
// FLOPs counted by an operator observer (the "profiler count"), and peak activation memory from
// a counting CPU allocator. The analytic FLOP count lives in flops.h; model-info prints both.
// Also a per-operator self-time profile (gdlam bench step --profile, issue 11).
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

namespace gdlam::model {

/// Counts 2 * multiply-adds of every matrix product and convolution dispatched while alive on
/// this thread and on the threads LibTorch runs its work on (a GPU backward's autograd thread):
/// aten::mm, addmm, bmm, baddbmm, fused attention, convolution, from the operators' input shapes.
/// One at a time in a process.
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

/// Self time of every operator dispatched while alive on this thread and those LibTorch runs its
/// work on (its time less its children's, on the host), with call counts and the FlopCounter's
/// FLOPs: where a step's time goes, backward included. One at a time in a process.
class OpProfiler {
 public:
  struct Row {
    std::string name;
    double self_s = 0, flops = 0;
    int64_t calls = 0;
  };
  /// shapes: one row per operator and input shapes (to find which call of an op costs).
  explicit OpProfiler(bool shapes = false);
  ~OpProfiler();
  OpProfiler(const OpProfiler&) = delete;
  OpProfiler& operator=(const OpProfiler&) = delete;
  std::vector<Row> rows() const;  // by self time, largest first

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
