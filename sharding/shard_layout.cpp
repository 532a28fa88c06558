#include "sharding/shard_layout.h"

#include <algorithm>

#include "common/error.h"  // GDLAM_ASSERT

namespace gdlam::sharding {

size_t Piece::part_offset(int rank) const {
  if (part > 0) return flat + size_t(rank) * part;
  size_t off = flat;
  for (int r = 0; r < rank; ++r) off += size_t(counts[size_t(r)]);
  return off;
}

ShardLayout::ShardLayout(const std::vector<size_t>& bucket_sizes, int world, size_t piece) : world_(world) {
  GDLAM_ASSERT(world >= 1 && piece > 0, "ShardLayout: world {} piece {}", world, piece);
  for (size_t n : bucket_sizes) {
    auto& list = pieces_.emplace_back();
    for (size_t off = 0; off < n; off += piece) {
      const size_t len = std::min(piece, n - off);
      Piece p;
      p.flat = total_ + off;
      for (int r = 0; r < world; ++r) p.counts.push_back(int(len / size_t(world) + (size_t(r) < len % size_t(world))));
      list.push_back(std::move(p));
    }
    total_ += n;
  }
}

ShardLayout ShardLayout::Padded(const std::vector<size_t>& bucket_sizes, int world, size_t align) {
  GDLAM_ASSERT(world >= 1 && align > 0, "ShardLayout::Padded: world {} align {}", world, align);
  ShardLayout layout(world);
  const size_t W = size_t(world);
  for (size_t n : bucket_sizes) {
    Piece p;
    p.flat = layout.total_;
    p.part = std::max<size_t>(1, ((n + W - 1) / W + align - 1) / align) * align;
    for (size_t r = 0; r < W; ++r) p.counts.push_back(int(std::min(p.part, n - std::min(n, r * p.part))));
    layout.total_ += W * p.part;
    layout.pieces_.push_back({std::move(p)});
  }
  return layout;
}

std::vector<Part> ShardLayout::Owned(int rank) const {
  GDLAM_ASSERT(rank >= 0 && rank < world_, "ShardLayout: rank {} of {}", rank, world_);
  std::vector<Part> parts;
  size_t shard = 0;
  for (const auto& bucket : pieces_)
    for (const auto& p : bucket) {
      const size_t n = size_t(p.counts[size_t(rank)]);
      if (n == 0) continue;
      parts.push_back({p.part_offset(rank), shard, n});
      shard += n;
    }
  return parts;
}

size_t ShardLayout::shard_size(int rank) const {
  size_t n = 0;
  for (const auto& part : Owned(rank)) n += part.count;
  return n;
}

std::vector<Segment> Segments(const std::vector<Part>& owned, const std::vector<std::pair<size_t, size_t>>& tensor_ranges) {
  std::vector<int> order(tensor_ranges.size());  // tensors by flat start
  for (size_t i = 0; i < order.size(); ++i) order[i] = int(i);
  std::sort(order.begin(), order.end(), [&](int a, int b) { return tensor_ranges[size_t(a)].first < tensor_ranges[size_t(b)].first; });
  std::vector<Segment> out;
  size_t t = 0;  // index into order: the first tensor that may overlap the current part
  for (const auto& part : owned) {
    const size_t lo = part.flat, hi = part.flat + part.count;
    while (t < order.size() && tensor_ranges[size_t(order[t])].first + tensor_ranges[size_t(order[t])].second <= lo) ++t;
    for (size_t k = t; k < order.size(); ++k) {
      const auto [start, numel] = tensor_ranges[size_t(order[k])];
      if (start >= hi) break;
      const size_t a = std::max(lo, start), b = std::min(hi, start + numel);
      if (a < b) out.push_back({order[k], a - start, a, part.shard + (a - lo), b - a});
    }
  }
  return out;
}

}  // namespace gdlam::sharding
