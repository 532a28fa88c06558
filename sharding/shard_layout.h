// Who owns which floats of the optimizer state (ZeRO stage 1, issue 11, DESIGN 2): pure
// functions of the gradient buckets' sizes, the worker count W and a rank. No I/O, no state.
//
// The trainable parameters lie in one flat float space, bucket after bucket (worker/grad_buckets.h
// decides the buckets). Each bucket is cut into pieces of at most `piece` floats, the unit of one
// all-gather; each piece is cut into W near-equal contiguous parts, part r to rank r (the first
// n mod W ranks get one float more). Rank r's shard is its parts of every piece, concatenated in
// flat order: rank r keeps the AdamW moments of those floats and updates them. Cutting every
// piece, not the whole space, keeps each rank's share of every bucket, so a reduce-scatter (not
// used with this MPI, DESIGN 2) could start as soon as backward fills a bucket.
//
// NCCL's reduce-scatter and all-gather need parts of one size (ShardLayout::Padded): there each
// bucket is one piece of W equal parts, the last ones filled with fewer floats and padded; the
// padding lies in the flat space but no rank owns it.
#pragma once

#include <cstddef>
#include <vector>

namespace gdlam::sharding {

struct Piece {
  size_t flat = 0;          // first float in the flat space
  std::vector<int> counts;  // [rank] floats of each rank's part (sum = the piece's length)
  size_t part = 0;          // padded layout: every part's length (counts[r] <= part); else 0
  size_t part_offset(int rank) const;  // flat offset of `rank`'s part inside the piece
};

/// A rank's part of one piece: `count` floats at `flat` in the flat space, at `shard` in its shard.
struct Part {
  size_t flat = 0, shard = 0, count = 0;
};

/// A rank's part restricted to one tensor: `count` floats at `tensor_offset` in that (flattened)
/// tensor, at `flat` in the flat space and at `shard` in the rank's shard.
struct Segment {
  int tensor = 0;
  size_t tensor_offset = 0, flat = 0, shard = 0, count = 0;
};

class ShardLayout {
 public:
  /// bucket_sizes: floats per bucket, in flat order. piece: most floats per piece (> 0).
  ShardLayout(const std::vector<size_t>& bucket_sizes, int world, size_t piece);
  /// Each bucket one piece of W parts of `part` floats: ceil(n / W) rounded up to a multiple of
  /// `align`. Part r lies at piece.flat + r * part and holds counts[r] = min(part, n - r * part)
  /// floats (at least 0), then padding; the next bucket starts W * part floats after the piece.
  static ShardLayout Padded(const std::vector<size_t>& bucket_sizes, int world, size_t align);
  int world() const { return world_; }
  const std::vector<std::vector<Piece>>& pieces() const { return pieces_; }  // [bucket][piece]
  std::vector<Part> Owned(int rank) const;  // in flat order
  size_t shard_size(int rank) const;
  size_t total() const { return total_; }  // floats of the flat space, padding included

 private:
  explicit ShardLayout(int world) : world_(world) {}
  int world_;
  size_t total_ = 0;
  std::vector<std::vector<Piece>> pieces_;
};

/// Owned parts cut at tensor boundaries. tensor_ranges[i] = (flat start, numel) of tensor i; the
/// ranges must tile the flat space without overlap (any order). Result in flat order.
std::vector<Segment> Segments(const std::vector<Part>& owned, const std::vector<std::pair<size_t, size_t>>& tensor_ranges);

}  // namespace gdlam::sharding
