// Bucketed gradient allreduce overlapped with backward (DESIGN 2). Trainable parameters are laid
// into contiguous float buckets of about `bucket_mb` MiB, in reverse registration order (the
// order backward produces their gradients). A gradient hook copies each gradient, prescaled by
// 1/W, into its bucket; a full bucket starts a non-blocking allreduce at once, strictly in bucket
// order so every worker issues the same collectives in the same order. Each hook also drives MPI
// progress (Test), so communication advances while backward computes the rest.
#pragma once

#include <torch/torch.h>

#include <vector>

#include "worker/communicator.h"  // Communicator

namespace gdlam::worker {

class GradBuckets {
 public:
  GradBuckets(std::vector<torch::Tensor> params, double bucket_mb, Communicator* comm);
  /// Arms the hooks for the backward about to run; `communicate` on the last micro-batch only.
  void BeginBackward(bool communicate);
  /// After backward: starts the buckets still waiting, waits for all, and writes the averaged
  /// gradients into each parameter's .grad. Returns the seconds spent waiting (exposed comm).
  double FinishBackward();
  int num_buckets() const { return int(buckets_.size()); }
  double comm_total_s() const { return comm_total_s_; }  // from first start to last completion

 private:
  struct Slot {
    int bucket;
    size_t offset;  // in floats, inside the bucket
  };
  struct Bucket {
    std::vector<float> data;
    std::vector<int> params;  // [param index]
    int ready = 0;
    int handle = -1;
    bool started = false, done = false;
  };
  void OnGrad(int param, const torch::Tensor& grad);
  void StartInOrder();
  void Progress();
  std::vector<torch::Tensor> params_;  // [param]
  std::vector<Slot> slots_;            // [param]
  std::vector<bool> seen_;             // [param] gradient arrived in this backward
  std::vector<Bucket> buckets_;        // [bucket], issue order
  Communicator* comm_;
  bool armed_ = false;
  int next_start_ = 0;
  float prescale_ = 1;
  double first_start_ = 0, comm_total_s_ = 0;
};

}  // namespace gdlam::worker
