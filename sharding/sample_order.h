// The global sample order and each worker's share of it (DESIGN 2, STYLE "sharding/"): pure
// functions of (n, seed, epoch, position, world, rank). No I/O, no state.
//
// The order is an endless stream: position p (pairs consumed by all workers since step 0) holds
// pair Perm_{seed, epoch}(p mod n) with epoch = p / n. Training step k over W workers with b pairs
// each consumes positions [k*W*b, (k+1)*W*b); worker r takes the r-th block of b. A run resumes
// from the single global counter p, also with another W.
#pragma once

#include <cstdint>
#include <vector>

namespace gdlam::sharding {

/// A pseudorandom permutation of [0, n), a pure function of (seed, epoch): a keyed Feistel network
/// over the next power of four with cycle walking. O(1) memory and random access, so an epoch of
/// 1e9 pairs costs nothing to "shuffle" and any position can be looked up after a resume.
class EpochPermutation {
 public:
  EpochPermutation(uint64_t n, uint64_t seed, uint64_t epoch);
  uint64_t operator()(uint64_t i) const;  // i in [0, n)
  uint64_t size() const { return n_; }

 private:
  uint64_t Feistel(uint64_t x) const;
  uint64_t n_;
  int half_bits_;
  uint64_t half_mask_;
  uint64_t keys_[6];
};

/// Pair index at global stream position `position`.
uint64_t SampleAt(uint64_t n, uint64_t seed, uint64_t position);

/// Pair indices of worker `rank` (0-based among W = `world` workers) for the step whose global
/// batch starts at `position`: stream positions position + rank*per_worker + [0, per_worker).
std::vector<uint64_t> WorkerBatch(uint64_t n, uint64_t seed, uint64_t position, int world, int rank, int per_worker);

/// A weighted mixture of sources (issue 12), a pure function of (sizes, weights, seed, position)
/// like the single-source stream: position p draws source s with probability w_s / sum(w) from a
/// keyed hash of (seed, p), then the pair of s at p in s's own stream, SampleAt(n_s, seed_s, p),
/// so within any n_s consecutive positions a source repeats no pair. One source gives exactly
/// the single-source stream.
class MixtureOrder {
 public:
  MixtureOrder(std::vector<uint64_t> sizes, std::vector<double> weights, uint64_t seed);
  struct Pick {
    int source;
    uint64_t pair;  // index into that source's pairs
  };
  Pick At(uint64_t position) const;
  /// Worker `rank`'s picks for the step whose global batch starts at `position` (as WorkerBatch).
  std::vector<Pick> WorkerBatch(uint64_t position, int world, int rank, int per_worker) const;
  int sources() const { return int(sizes_.size()); }

 private:
  std::vector<uint64_t> sizes_;
  std::vector<double> cumulative_;  // [s] normalised running sum of the weights, last = 1
  uint64_t seed_;
};

/// Global stream position at which training step `step` starts (step * world * per_worker).
inline uint64_t StepPosition(uint64_t step, int world, int per_worker) {
  return step * uint64_t(world) * uint64_t(per_worker);
}

}  // namespace gdlam::sharding
