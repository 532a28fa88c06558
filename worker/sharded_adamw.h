// AdamW over this worker's shard of the parameters (ZeRO stage 1, issue 11, DESIGN 2): the
// moments exist only for the floats sharding::ShardLayout gives this worker, the update is
// worker/adamw.h's AdamWUpdate on each of its segments (reading the all-reduced gradient in
// GradBuckets' flat buffer, so no gradient shard is kept), and GradBuckets all-gathers the result.
// Every element sees the replicated optimizer's arithmetic, so the parameters match a replicated
// run's within float rounding (the gradient norm is summed in another order). On a GPU the
// moments, the flat buffer and the update live in device memory, the gradient is NCCL's
// reduce-scatter and each bucket's all-gather starts when its parts are updated. Checkpoints keep
// the replicated layout: the moments are gathered one whole tensor at a time to save, and cut on load.
#pragma once

#include <torch/torch.h>

#include <string>
#include <vector>

#include "sharding/shard_layout.h"  // Segment
#include "worker/adamw.h"           // AdamWUpdate
#include "worker/communicator.h"    // Communicator
#include "worker/grad_buckets.h"    // GradBuckets

namespace gdlam::worker {

class ShardedAdamW {
 public:
  /// decay[i]: whether params[i] is decayed. `buckets` was built with shard = true over the same
  /// parameters, in the same order.
  ShardedAdamW(std::vector<std::pair<std::string, torch::Tensor>> params, double beta1, double beta2, double eps,
               double weight_decay, std::vector<bool> decay, GradBuckets* buckets, Communicator* comm);
  /// After GradBuckets::FinishBackward: updates this worker's segments from the averaged gradient
  /// in flat() and all-gathers every worker's into the parameters (collective). Returns the
  /// all-gather seconds.
  double Step(double lr);
  /// This worker's share of the squared gradient norm: one float sum per segment, in segment
  /// order, on the gradients' device ([segments]; read on the host with the caller's other values).
  torch::Tensor GradSquaredParts();
  /// Sum of squares of the averaged gradient over every worker (collective), from this worker's
  /// GradSquaredParts as read on the host.
  double GradSquaredNorm(const double* parts);
  /// The same, reading the parts itself (one host read).
  double GradSquaredNorm();
  /// Scales this worker's averaged gradient (global-norm clipping).
  void ScaleGrad(double scale);
  int64_t step_count() const { return t_; }
  void set_step_count(int64_t t) { t_ = t; }
  /// The whole first (or second) moment of parameter i on worker 0, undefined elsewhere
  /// (collective: every worker calls it for the same i in the same order). Only one tensor is
  /// ever whole, so saving needs no more memory than the largest parameter.
  torch::Tensor GatherMoment(size_t i, bool second);
  /// Every moment, whole, on worker 0 (collective; for tests: it holds them all).
  void GatherMoments(std::vector<torch::Tensor>* exp_avg, std::vector<torch::Tensor>* exp_avg_sq);
  size_t num_params() const { return params_.size(); }
  /// This worker's segments of whole moments (as checkpoints hold them, one per parameter).
  void LoadMoments(const std::vector<torch::Tensor>& exp_avg, const std::vector<torch::Tensor>& exp_avg_sq);
  /// Bytes of optimizer state held here (moments).
  size_t state_bytes() const { return size_t(m_.numel() + v_.numel()) * sizeof(float); }

 private:
  std::vector<std::pair<std::string, torch::Tensor>> params_;  // [param]
  std::vector<bool> decay_;                                    // [param]
  std::vector<sharding::Segment> segments_;                    // this worker's, flat order
  std::vector<std::vector<std::vector<sharding::Segment>>> by_tensor_;  // [param][rank] segments, flat order
  torch::Tensor m_, v_;                                        // [shard]
  GradBuckets* buckets_;
  Communicator* comm_;
  double beta1_, beta2_, eps_, wd_;
  int64_t t_ = 0;
};

}  // namespace gdlam::worker
