#include "data/pair_index.h"

#include <algorithm>

#include "common/error.h"  // GDLAM_CHECK

namespace gdlam::data {

PairIndex::PairIndex(const EpisodeStore& store, int stride) : stride_(stride) {
  GDLAM_ASSERT(stride > 0, "stride {}", stride);
  const auto& eps = store.episodes();
  for (size_t e = 0; e < eps.size(); ++e) {
    if (eps[e].num_frames <= stride) continue;  // too short for one pair
    start_.push_back(total_);
    episode_.push_back(int(e));
    total_ += uint64_t(eps[e].num_frames - stride);
  }
  GDLAM_CHECK(total_ > 0, "{}: no episode has more than {} frames (the pair stride, data.stride or the source's), so "
              "there are no pairs", store.path(), stride);
}

PairIndex::Pair PairIndex::At(uint64_t i) const {
  GDLAM_ASSERT(i < total_, "pair {} of {}", i, total_);
  const size_t k = size_t(std::upper_bound(start_.begin(), start_.end(), i) - start_.begin()) - 1;
  return {episode_[k], int64_t(i - start_[k])};
}

}  // namespace gdlam::data
