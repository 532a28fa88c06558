// `gdlam precompute` (issue 11): the frozen tokenizer run once over every frame of an episode
// store, into the feature cache of data/feature_cache.h. Worker-side work: under mpirun every
// rank takes every world-th shard (store file), so the job splits by episode file.
#pragma once

#include <string>

#include "data/episode_store.h"   // EpisodeStore
#include "data/feature_cache.h"   // FeatureIdentity
#include "model/latent_action_model.h" // LatentActionModel
#include "proto/config.pb.h"      // pb::Config

namespace gdlam::worker {

/// What the model's tokenizer makes of cfg's frames: the identity a cache must carry.
data::FeatureIdentity FeatureIdentityOf(model::LatentActionModel& m, const pb::Config& cfg);

struct PrecomputeOptions {
  std::string out;       // cache directory (created)
  bool float32 = false;  // float16 by default
  int batch = 16;        // frames per tokenizer call (fixed, so a rerun computes the same values)
  int rank = 0, world = 1;
  // The tokenizer's arithmetic: BF16 runs it under bf16 autocast (a GPU's tensor cores; the
  // tokens then carry bf16 rounding, 2^-8 of their value, coarser than float16 storage's).
  pb::TrainConfig::Precision precision = pb::TrainConfig::FP32;
};

struct PrecomputeSummary {
  int shards = 0, written = 0, skipped = 0;  // this rank's shards, written now, already done
  int64_t frames = 0;                        // frames tokenised now
  double seconds = 0;
};

/// Tokenises this rank's shards of `store` that are not done yet, on the device `m` is on; each
/// shard is committed atomically, so an interrupted run resumes where it stopped and writes the
/// same tokens.
PrecomputeSummary Precompute(model::LatentActionModel& m, const pb::Config& cfg, const data::EpisodeStore& store,
                             const PrecomputeOptions& o);

}  // namespace gdlam::worker
