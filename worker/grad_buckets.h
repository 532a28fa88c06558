// Bucketed gradient allreduce overlapped with backward (DESIGN 2). Trainable parameters are laid
// into contiguous float buckets of about `bucket_mb` MiB, in reverse registration order (the
// order backward produces their gradients). A gradient hook copies each gradient, prescaled by
// 1/W, into its bucket; a full bucket starts a non-blocking allreduce at once, strictly in bucket
// order so every worker issues the same collectives in the same order. Each hook also drives MPI
// progress (Test), so communication advances while backward computes the rest. With optimizer
// sharding the buckets are still all-reduced (Open MPI's non-blocking reduce-scatter was 12x
// slower here, DESIGN 2) and each worker's optimizer reads only its parts of the result.
// On a GPU with a DeviceReducer (NCCL, worker/nccl_reducer.h) the buckets live in device memory
// and the hooks only enqueue; the host never waits for the GPU. There a sharded bucket is
// reduce-scattered (NCCL's is fast) in the padded layout of equal parts NCCL needs
// (sharding::ShardLayout::Padded), and the updated parts are all-gathered per bucket. On the
// device the buckets may also be reduced in bfloat16 (train.grad_reduce).
#pragma once

#include <torch/torch.h>

#include <memory>
#include <vector>

#include "sharding/issue_order.h"   // IssueOrder
#include "sharding/shard_layout.h"  // ShardLayout
#include "worker/communicator.h"    // Communicator
#include "worker/nccl_reducer.h"    // DeviceReducer

namespace gdlam::worker {

class GradBuckets {
 public:
  struct Options {
    double bucket_mb = 25;
    /// Optimizer sharding (ZeRO-1, train.optimizer_sharding). FinishBackward leaves the averaged
    /// gradient in flat() for the optimizer's own parts and the parameters' .grad untouched;
    /// AllgatherParameters then spreads the updated parameters.
    bool shard = false;
    /// The buckets will be reduced on the parameters' device by a DeviceReducer given through
    /// UseDeviceReducer before the first backward (the sharded layout is then padded).
    bool on_device = false;
    /// On the device, replicated: the buckets hold and reduce bfloat16 (train.grad_reduce).
    torch::ScalarType reduce_type = torch::kFloat;
  };
  GradBuckets(std::vector<torch::Tensor> params, const Options& options, Communicator* comm);
  /// Moves the buckets to the parameters' device and reduces them through `device` from the next
  /// backward on (the reducer outlives the buckets' use of it). Options::on_device only.
  void UseDeviceReducer(DeviceReducer* device);
  /// Arms the hooks for the backward about to run; `communicate` on the last micro-batch only.
  void BeginBackward(bool communicate);
  /// After backward: starts the buckets still waiting, waits for all, and writes the averaged
  /// gradients into each parameter's .grad (replicated; sharded, they stay in flat()). Returns
  /// the seconds spent waiting (exposed comm).
  double FinishBackward();
  int num_buckets() const { return int(buckets_.size()); }
  /// From the first start to the last completion. With a DeviceReducer read from CUDA events:
  /// call it after the step's host read (it waits for the collectives otherwise).
  double comm_total_s() const { return device_ ? device_->LastSeconds() : comm_total_s_; }
  bool on_device() const { return device_ != nullptr; }

  // Sharded mode. The flat space (sharding/shard_layout.h) is the buckets' floats in issue order.
  const sharding::ShardLayout& layout() const { return *layout_; }
  /// (flat start, numel) of each parameter, in parameter order.
  std::vector<std::pair<size_t, size_t>> ParamRanges() const;
  /// The flat buffer (host or device, float): the averaged gradients after FinishBackward; the
  /// optimizer reads its parts and writes its updated parameters over them for AllgatherParameters.
  torch::Tensor flat();
  /// On the device: all-gathers bucket k's parts now (the optimizer has written them), so the
  /// gather overlaps the update of the buckets after it. Buckets in order; a no-op on the host.
  void StartAllgather(int bucket);
  /// All-gathers every worker's parts of flat() (the buckets not started yet) and copies the
  /// result into the parameters. Returns the seconds it took; 0 on the device, where it is only
  /// queued (its GPU time is inside the step's, not measured apart).
  double AllgatherParameters();

  static constexpr size_t kPiece = size_t(1) << 20;  // floats per MPI all-gather (4 MB)
  static constexpr size_t kAlign = 64;               // padded parts: multiples of 256 bytes

 private:
  struct Slot {
    int bucket;
    size_t offset;  // in floats, inside the flat buffer
  };
  struct Bucket {
    size_t offset = 0, size = 0;  // in the flat buffer
    std::vector<int> params;      // [param index]
    int handle = -1;
    bool started = false, done = false;
  };
  void OnGrad(int param, const torch::Tensor& grad);
  void Start(const std::vector<int>& buckets);  // what order_ released, in order
  torch::Tensor SlotOf(size_t param);  // the parameter's place in the flat buffer (host or device)
  void Progress();
  std::vector<torch::Tensor> params_;  // [param]
  std::vector<Slot> slots_;            // [param]
  std::vector<bool> seen_;             // [param] gradient arrived in this backward
  std::vector<Bucket> buckets_;        // [bucket], issue order
  std::vector<float> flat_;            // every bucket, in issue order (host)
  torch::Tensor flat_device_;          // the same on the GPU, with a DeviceReducer
  size_t total_ = 0;                   // floats of the flat buffer (padding included)
  std::unique_ptr<sharding::IssueOrder> order_;
  std::unique_ptr<sharding::ShardLayout> layout_;  // sharded mode only
  Communicator* comm_;
  DeviceReducer* device_ = nullptr;
  Options options_;
  int gathered_ = 0;  // device, sharded: buckets whose all-gather is enqueued this step
  bool armed_ = false;
  float prescale_ = 1;
  double first_start_ = 0, comm_total_s_ = 0;
};

}  // namespace gdlam::worker
