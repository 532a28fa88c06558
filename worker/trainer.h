// One data-parallel training step (DESIGN 2, STYLE "worker/"): read this worker's shard of the
// global sample order, forward/backward over micro-batches (communicating on the last only),
// bucketed allreduce overlapped with backward, a joint decision to skip non-finite steps,
// global-norm clipping and AdamW. Also the worker's part of checkpoints (model and optimizer).
#pragma once

#include <memory>
#include <string>

#include "data/mixture.h"         // Mixture
#include "data/pair_loader.h"     // PairLoader, LoaderState
#include "model/device.h"         // StepTimer
#include "model/latent_action_model.h" // LatentActionModel
#include "proto/config.pb.h"      // pb::Config
#include "proto/messages.pb.h"    // pb::StepPlan, pb::StepReport
#include "worker/adamw.h"         // AdamW
#include "worker/communicator.h"  // Communicator
#include "worker/grad_buckets.h"  // GradBuckets
#include "worker/nccl_reducer.h"  // DeviceReducer
#include "worker/sharded_adamw.h" // ShardedAdamW

namespace gdlam::worker {

class Trainer {
 public:
  /// Builds the model of model.family on the CPU (same seed on every worker, so the same bits), moves it to the
  /// worker's device (train.device), then the loader at `start`, the optimizer and the gradient
  /// buckets.
  Trainer(const pb::Config& cfg, const std::string& weights, Communicator* comm, const data::Mixture& sources,
          data::LoaderState start);
  /// Worker 0's parameters to everyone, then a checksum check that all workers hold the same.
  /// CUDA workers start their NCCL communicator here first (train.nccl): collective, so it comes
  /// after every worker has built its trainer (worker_main.cpp's all-or-none start).
  void SyncParameters();
  /// One training step; refused before SyncParameters (on every device, so that a CPU run
  /// catches what a GPU worker, whose NCCL buckets start there, would need).
  pb::StepReport Step(const pb::StepPlan& plan);
  /// model.h5 (trainable parameters and the family's StepState) and optimizer.h5 (moments and step count) into `dir`, by
  /// the worker with `write`. Called on every worker: with optimizer sharding the moments are
  /// gathered first (collective); replicated, the others return at once.
  void Save(const std::string& dir, bool write);
  void Load(const std::string& dir);
  /// CRC-32C of the frozen tokenizer's weights (checkpoints do not store them; they check them).
  uint32_t tokenizer_crc() const { return tokenizer_crc_; }
  model::LatentActionModel& model() { return *model_; }
  torch::Device device() const { return device_; }
  const std::vector<std::pair<std::string, torch::Tensor>>& trainable() const { return trainable_; }
  /// Bytes of AdamW moments this worker holds (8 per parameter, or its shard's).
  size_t optimizer_state_bytes() const;

 private:
  model::StepNoise Noise(const data::Batch& b) const;
  /// What model.h5 holds: the trainable parameters, then the family's StepState as "state:<name>".
  std::vector<std::pair<std::string, torch::Tensor>> WithStepState() const;
  pb::Config cfg_;
  Communicator* comm_;
  torch::Device device_{torch::kCPU};
  model::LatentActionModelPtr model_;  // the family of model.family
  std::vector<std::pair<std::string, torch::Tensor>> trainable_;  // [param]
  std::unique_ptr<AdamW> adamw_;           // replicated (the reference), or
  std::unique_ptr<ShardedAdamW> sharded_;  // train.optimizer_sharding
  std::unique_ptr<GradBuckets> buckets_;
  std::unique_ptr<DeviceReducer> reducer_;  // NCCL for CUDA workers (train.nccl); after buckets_, so destroyed first
  std::unique_ptr<data::FeatureCache> cache_;  // data.feature_cache, before loader_ (which reads it)
  std::unique_ptr<data::PairLoader> loader_;
  std::unique_ptr<model::StepTimer> timer_;  // forward and backward seconds of a step
  uint32_t tokenizer_crc_ = 0;
  bool synced_ = false;  // SyncParameters ran
};

}  // namespace gdlam::worker
