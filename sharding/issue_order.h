// The order in which gradient buckets start their collective (DESIGN 2): bucket k starts only
// once buckets 0..k-1 have, whatever order backward completes them in, so every worker issues
// the same collectives in the same order (MPI and NCCL both need that). Pure: the MPI and the
// NCCL gradient paths share it.
#pragma once

#include <vector>

namespace gdlam::sharding {

class IssueOrder {
 public:
  /// parts[k]: how many gradients bucket k waits for.
  explicit IssueOrder(std::vector<int> parts);
  /// A new backward: nothing ready, nothing started.
  void Reset();
  /// One more gradient of bucket k is in. Returns the buckets that may start now, in order
  /// (none while an earlier bucket still waits). More gradients than parts[k] is an error.
  std::vector<int> Ready(int bucket);
  int started() const { return next_; }
  bool all_started() const { return next_ == int(parts_.size()); }

 private:
  std::vector<int> parts_, have_;
  int next_ = 0;
};

}  // namespace gdlam::sharding
