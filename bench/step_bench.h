// The training step of a config measured in one process (issue 11, `gdlam bench step`): forward
// + backward + AdamW at a given batch, with the tokenizer run on the frames ("pixels") and with
// its tokens given as the feature cache would ("cache"), and optionally with activation
// checkpointing. Per mode: best step time, pairs/s, FLOPs counted by the operator observer,
// GFLOP/s, MFU against the matmul of the same run, device and precision (1024^2 float32 on the
// CPU; 8192^2 in the step's precision on a GPU), and peak memory above the model (the CPU
// allocator's, or the CUDA caching allocator's). On a GPU the step ends when the device is done,
// the forward is timed in steps of its own (its end is a device synchronisation), and one more
// step runs under LibTorch's Kineto profiler for the time the GPU was busy: the share of that
// step it sits idle is 1 - busy / its wall time.
#pragma once

#include <algorithm>
#include <string>
#include <vector>

#include "model/profile.h"     // OpProfiler
#include "proto/config.pb.h"  // pb::Config

namespace gdlam::bench {

struct StepMode {
  std::string name;       // pixels | cache | cache+ckpt
  double step_s = 0;      // best of the timed steps
  double gflop = 0;       // counted, forward + backward
  double gflops = 0;      // gflop / step_s
  double mfu = 0;         // gflops / matmul rate
  double peak_mb = 0;     // peak CPU-allocator bytes during a step, above the bytes live before it
                          // (weights, gradients, moments): activations and temporaries
  double loss = 0;        // the second step's total loss (the modes compute the same)
  double pairs_s = 0;     // batch / step_s
  double forward_s = 0;   // best forward alone (losses included) among the timed steps
  double gpu_busy_s = -1; // GPU: the union of its kernels' and copies' intervals in one more step
                          // (Kineto's CUDA activity); -1 where not measured (the CPU, no CUPTI)
  double profiled_s = 0;  // that step's wall time
  /// The share of that step the GPU sat idle, or -1 where not measured.
  double idle_share() const { return gpu_busy_s < 0 ? -1 : std::max(0.0, 1.0 - gpu_busy_s / profiled_s); }
};

struct StepBench {
  std::string config;
  std::string device = "cpu", precision = "fp32";
  int batch = 0, threads = 0, steps = 0;
  double matmul_gflops = 0;
  std::vector<StepMode> modes;
  std::vector<model::OpProfiler::Row> profile;  // of one more step of the first mode (profile = true)
  double profiled_step_s = 0;
  /// pixels time / cache time, and the ratio the counted FLOPs predict for it (modes 0 and 1).
  bool has_cache_pair() const;
  double cache_speedup() const;
  double cache_predicted() const;
  std::string Table() const;
  std::string ProfileTable(size_t top) const;
};

/// `steps` timed steps per mode after a warm-up and one untimed step (which counts FLOPs and
/// memory). modes: any of
/// "pixels", "cache", "cache+ckpt" (the cache with train.activation_checkpointing), in order.
/// profile: one more step of the first mode under the OpProfiler (by operator, or by operator
/// and input shapes).
/// device: a --device flag (model/device.h); precision: train.precision for the forward.
StepBench RunStepBench(const pb::Config& cfg, const std::string& name, int batch, int steps, int threads,
                       const std::vector<std::string>& modes, bool profile = false, bool profile_shapes = false,
                       const std::string& device = "cpu", pb::TrainConfig::Precision precision = pb::TrainConfig::FP32);

/// The 1024^2 float matmul rate on the current threads (best of 5), GFLOP/s.
double MatmulGflops();

}  // namespace gdlam::bench
