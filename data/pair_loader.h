// The prefetching loader that turns a worker's share of the global sample order (sharding/) over
// the training sources (data/mixture.h) into float batches of pairs (x_t, x_{t+s}) (DESIGN 6).
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "data/episode_store.h"  // EpisodeStore
#include "data/feature_cache.h"  // FeatureCache
#include "data/mixture.h"        // Mixture
#include "data/pair_index.h"     // PairIndex
#include "proto/config.pb.h"     // pb::DataConfig

namespace gdlam::data {

/// One worker's batch. Images are planar and normalised: x_t, x_t1 [B, 3, H, W]. With
/// LoaderOptions::raw_inputs they stay as stored, for the device to normalise (a quarter, or half,
/// of the bytes to copy): the frames in rgb_t, rgb_t1 and a float16 cache's tokens in h_t, h_t1,
/// and x_t, x_t1, u_t, u_t1 are empty.
struct Batch {
  int size = 0, height = 0, width = 0;
  uint64_t step = 0;               // training step this batch belongs to
  std::vector<float> x_t, x_t1;    // [B, 3, H, W]
  std::vector<float> u_t, u_t1;    // [B, P, D] cached tokenizer tokens (data.feature_cache), else empty
  std::vector<uint8_t> rgb_t, rgb_t1;  // raw_inputs: [B, H, W, 3] RGB as stored
  std::vector<uint16_t> h_t, h_t1;     // raw_inputs and a float16 cache: [B, P, D] float16 bits
  std::vector<float> net_action;   // [B, A] Appendix B net relative action (A = 0: no actions)
  std::vector<float> factors;      // [B, K] pair factors (NetFactors)
  std::vector<uint64_t> pair;      // [B] pair index within its source
  std::vector<int> source;         // [B] source of the mixture (0 for one dataset)
  std::vector<uint64_t> position;  // [B] global sample-stream position (keys per-sample noise)
  std::vector<int> episode;        // [B]
  std::vector<int64_t> t;          // [B] first frame of the pair
};

/// Everything a loader needs to resume exactly: the seed of the order, the next step, and the
/// global stream position where that step's batch starts. The position is the one counter that
/// matters: a run resumed with another worker count or batch continues the stream from it.
struct LoaderState {
  uint64_t seed = 0;
  uint64_t next_step = 0;
  uint64_t position = 0;
};

struct LoaderOptions {
  int world = 1, rank = 0, per_worker_batch = 1;
  LoaderState state;
  const FeatureCache* cache = nullptr;  // data.feature_cache opened by the caller (outlives the loader)
  bool raw_inputs = false;              // frames (and float16 tokens) as stored: Batch says where
};

/// Builds batches on `data.loader_threads()` threads, up to `data.prefetch_batches()` ahead.
/// Batch k is a pure function of (sources, config, seed, world, rank, k): thread timing never
/// changes what a step sees.
class PairLoader {
 public:
  PairLoader(const Mixture& sources, const pb::DataConfig& data, LoaderOptions options);
  ~PairLoader();
  /// The next step's batch (blocks until ready). A damaged frame is rethrown here as UserError.
  Batch Next();
  /// State to save: resuming from it yields the batch Next() would return now.
  LoaderState state() const;

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

/// One frame [H, W, 3] RGB uint8 -> planar [3, H, W] floats under data.normalize (what the
/// model sees: ImageNet mean / std, or [0, 1]).
void NormalizeFrame(const uint8_t* rgb, int height, int width, pb::DataConfig::Normalize normalize, float* dst);
/// The affine map of channel c that NormalizeFrame applies: x' = float(x) * scale + shift, two
/// roundings (what a device that normalises must do to give the same floats).
void FrameScaleShift(pb::DataConfig::Normalize normalize, int c, float* scale, float* shift);

/// Builds the batch of `step` (>= opt.state.next_step) on the calling thread (what the loader
/// threads run): its global batch starts at position + (step - next_step) * world * per_worker.
void BuildBatch(const Mixture& sources, const pb::DataConfig& data, const LoaderOptions& opt, uint64_t step, Batch* out);

/// Fills `out` with the pairs `ids` (in that order): what BuildBatch does for a step's share, and
/// what evaluation uses for its held-out pairs. position and step are left 0.
/// With `cache`, also the pairs' cached tokens u_t, u_t1. Actions use the store's own statistics.
void FillPairs(const EpisodeStore& store, const PairIndex& pairs, const pb::DataConfig& data,
               const std::vector<uint64_t>& ids, Batch* out, const FeatureCache* cache = nullptr);

}  // namespace gdlam::data
