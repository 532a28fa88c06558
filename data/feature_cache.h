// The frozen-feature cache (issue 11, DESIGN 6): the frozen tokenizer's patch tokens u of every
// frame of an episode store, computed once by `gdlam precompute` so that training skips the
// tokenizer. One HDF5 shard per store file (`<store file>.tokens.h5`), committed atomically;
// tokens [T, P, D] per episode, float16 (default) or float32. Every shard records what made it
// (tokenizer weight hash, kind, resolution, normalisation) and which frames it holds (the store
// file's name and size, its episodes and their frame counts), and a reader refuses any mismatch
// with a message naming the shard and the field. No LibTorch here.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "data/episode_store.h"  // EpisodeStore

namespace gdlam::data {

/// What the tokens depend on. A cache made under another identity is refused.
struct FeatureIdentity {
  std::string tokenizer_hash;  // "crc32c:XXXXXXXX" over the tokenizer's tensors
  std::string tokenizer_kind;  // "DINOV2" or "PATCH"
  int image_size = 0;          // pixels per side the tokenizer saw
  std::string normalize;       // "IMAGENET" or "UNIT"
  int64_t tokens = 0, dim = 0;  // P patch tokens of D features per frame
};

/// Shard file of store file `store_file` inside cache directory `dir`.
std::string FeatureShardPath(const std::string& dir, const std::string& store_file);

/// The store's files in episode order, each with the store indices of its episodes.
struct StoreFile {
  std::string path;
  std::vector<int> episodes;
};
std::vector<StoreFile> StoreFiles(const EpisodeStore& store);

/// Writes one shard: Add each episode of `file` in order, then Commit. Nothing appears at the
/// shard's path before Commit returns (AtomicFile).
class FeatureShardWriter {
 public:
  FeatureShardWriter(const std::string& dir, const EpisodeStore& store, const StoreFile& file, const FeatureIdentity& id,
                     bool float32);
  ~FeatureShardWriter();
  FeatureShardWriter(const FeatureShardWriter&) = delete;
  FeatureShardWriter& operator=(const FeatureShardWriter&) = delete;
  /// Tokens [T, P, D] of the k-th episode of the file: float32 values, or float16 bit patterns
  /// (exactly one of the two is non-null, matching the writer's dtype).
  void Add(int k, const float* f32, const uint16_t* f16);
  void Commit();

 private:
  struct State;
  std::unique_ptr<State> s_;
};

/// True when the shard of `file` exists and records exactly this identity and these frames (a
/// rerun of `gdlam precompute` skips it); false when it is absent. A shard that exists but
/// differs is a UserError naming the field (precompute never overwrites someone's cache).
bool FeatureShardDone(const std::string& dir, const EpisodeStore& store, const StoreFile& file, const FeatureIdentity& id);

/// Read side: every shard of the store opened and checked against `id` and the store at Open.
class FeatureCache {
 public:
  static std::unique_ptr<FeatureCache> Open(const std::string& dir, const EpisodeStore& store, const FeatureIdentity& id);
  ~FeatureCache();
  int64_t tokens() const;
  int64_t dim() const;
  bool float16() const;
  /// Tokens [P, D] of frame t of store episode e as float32. Thread-safe.
  void ReadTokens(int e, int64_t t, float* dst) const;
  /// The same as float16 bits, as stored (float16 caches only). Thread-safe.
  void ReadTokenBits(int e, int64_t t, uint16_t* dst) const;

  struct Impl;

 private:
  explicit FeatureCache(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

/// IEEE binary16 bits -> float (exact), for the float16 shards.
float HalfToFloat(uint16_t h);

}  // namespace gdlam::data
