#include "sharding/sample_order.h"

#include <utility>

#include "common/error.h"  // GDLAM_ASSERT

namespace gdlam::sharding {

namespace {
uint64_t Mix(uint64_t x) {  // splitmix64 finaliser
  x += 0x9e3779b97f4a7c15ull;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ull;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebull;
  return x ^ (x >> 31);
}
}  // namespace

EpochPermutation::EpochPermutation(uint64_t n, uint64_t seed, uint64_t epoch) : n_(n) {
  GDLAM_ASSERT(n > 0, "empty permutation");
  int bits = 2;
  while (bits < 64 && (uint64_t(1) << bits) < n) bits += 2;  // even: two equal halves
  half_bits_ = bits / 2;
  half_mask_ = (uint64_t(1) << half_bits_) - 1;
  uint64_t k = Mix(seed ^ Mix(epoch + 0x5851f42d4c957f2dull));
  for (auto& key : keys_) key = k = Mix(k);
}

uint64_t EpochPermutation::Feistel(uint64_t x) const {
  uint64_t left = x >> half_bits_, right = x & half_mask_;
  for (uint64_t key : keys_) {
    const uint64_t next = left ^ (Mix(right ^ key) & half_mask_);
    left = right;
    right = next;
  }
  return (left << half_bits_) | right;
}

uint64_t EpochPermutation::operator()(uint64_t i) const {
  GDLAM_ASSERT(i < n_, "index {} outside permutation of {}", i, n_);
  // Cycle walking: a bijection on [0, 4^h) restricted to [0, n) stays a bijection (n > 4^h / 4,
  // so fewer than four steps on average).
  uint64_t x = Feistel(i);
  while (x >= n_) x = Feistel(x);
  return x;
}

uint64_t SampleAt(uint64_t n, uint64_t seed, uint64_t position) {
  return EpochPermutation(n, seed, position / n)(position % n);
}

std::vector<uint64_t> WorkerBatch(uint64_t n, uint64_t seed, uint64_t position, int world, int rank, int per_worker) {
  GDLAM_ASSERT(world > 0 && rank >= 0 && rank < world && per_worker > 0, "world {} rank {} batch {}", world, rank, per_worker);
  std::vector<uint64_t> out;
  out.reserve(size_t(per_worker));
  uint64_t p = position + uint64_t(rank) * uint64_t(per_worker);
  uint64_t epoch = p / n;
  EpochPermutation perm(n, seed, epoch);
  for (int i = 0; i < per_worker; ++i, ++p) {
    if (p / n != epoch) perm = EpochPermutation(n, seed, epoch = p / n);  // batch straddles epochs
    out.push_back(perm(p % n));
  }
  return out;
}

MixtureOrder::MixtureOrder(std::vector<uint64_t> sizes, std::vector<double> weights, uint64_t seed)
    : sizes_(std::move(sizes)), seed_(seed) {
  GDLAM_ASSERT(!sizes_.empty() && sizes_.size() == weights.size(), "{} sources, {} weights", sizes_.size(), weights.size());
  double total = 0;
  for (size_t s = 0; s < sizes_.size(); ++s) {
    GDLAM_ASSERT(sizes_[s] > 0 && weights[s] > 0, "source {}: {} pairs, weight {}", s, sizes_[s], weights[s]);
    total += weights[s];
  }
  double run = 0;
  for (double w : weights) cumulative_.push_back((run += w) / total);
  cumulative_.back() = 1.0;
}

MixtureOrder::Pick MixtureOrder::At(uint64_t position) const {
  int s = 0;
  if (sizes_.size() > 1) {
    // 53 random bits of (seed, position) as a uniform draw in [0, 1).
    const double u = double(Mix(seed_ ^ Mix(position ^ 0x243f6a8885a308d3ull)) >> 11) * 0x1.0p-53;
    while (u >= cumulative_[size_t(s)]) ++s;
  }
  // Source 0 keeps the run's seed, so a one-source mixture is the single-source stream.
  const uint64_t seed = s == 0 ? seed_ : seed_ ^ Mix(uint64_t(s) * 0x9e3779b97f4a7c15ull);
  return {s, SampleAt(sizes_[size_t(s)], seed, position)};
}

std::vector<MixtureOrder::Pick> MixtureOrder::WorkerBatch(uint64_t position, int world, int rank, int per_worker) const {
  GDLAM_ASSERT(world > 0 && rank >= 0 && rank < world && per_worker > 0, "world {} rank {} batch {}", world, rank, per_worker);
  std::vector<Pick> out;
  out.reserve(size_t(per_worker));
  const uint64_t first = position + uint64_t(rank) * uint64_t(per_worker);
  for (int i = 0; i < per_worker; ++i) out.push_back(At(first + uint64_t(i)));
  return out;
}

}  // namespace gdlam::sharding
