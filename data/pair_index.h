// Pairs (x_t, x_{t+s}) of one episode store (DESIGN 6): every (episode, t) with t + s inside the
// episode, numbered episode by episode.
#pragma once

#include <cstdint>
#include <vector>

#include "data/episode_store.h"  // EpisodeStore

namespace gdlam::data {

class PairIndex {
 public:
  PairIndex(const EpisodeStore& store, int stride);
  uint64_t size() const { return total_; }
  int stride() const { return stride_; }
  struct Pair {
    int episode;
    int64_t t;
  };
  Pair At(uint64_t i) const;

 private:
  int stride_;
  std::vector<uint64_t> start_;  // [episode] first pair index
  std::vector<int> episode_;     // [episode with pairs] its store index
  uint64_t total_ = 0;
};

}  // namespace gdlam::data
