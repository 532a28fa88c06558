#include "sharding/issue_order.h"

#include "common/error.h"  // GDLAM_ASSERT

namespace gdlam::sharding {

IssueOrder::IssueOrder(std::vector<int> parts) : parts_(std::move(parts)), have_(parts_.size(), 0) {}

void IssueOrder::Reset() {
  std::fill(have_.begin(), have_.end(), 0);
  next_ = 0;
}

std::vector<int> IssueOrder::Ready(int bucket) {
  GDLAM_ASSERT(bucket >= 0 && bucket < int(parts_.size()), "bucket {} of {}", bucket, parts_.size());
  GDLAM_ASSERT(have_[size_t(bucket)] < parts_[size_t(bucket)], "bucket {} got more than its {} gradients", bucket,
               parts_[size_t(bucket)]);
  ++have_[size_t(bucket)];
  std::vector<int> start;
  while (next_ < int(parts_.size()) && have_[size_t(next_)] == parts_[size_t(next_)]) start.push_back(next_++);
  return start;
}

}  // namespace gdlam::sharding
