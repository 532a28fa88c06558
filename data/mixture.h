// The training data as sources (issue 12): data.sources, each an episode store with its weight,
// stride and action statistics, or data.path alone as the one source. The loader draws a source
// and a pair of it per stream position (sharding::MixtureOrder).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "data/episode_store.h"     // EpisodeStore
#include "data/pair_index.h"        // PairIndex
#include "proto/config.pb.h"        // pb::DataConfig
#include "sharding/sample_order.h"  // MixtureOrder

namespace gdlam::data {

struct Source {
  std::string name;            // its path
  const EpisodeStore* store;
  PairIndex pairs;             // at the source's stride
  double share = 1;            // weight / sum of weights
  double fps = 0;              // of its episodes (0 when they differ)
  std::vector<double> action_mean, action_std;  // Appendix B statistics used for its actions
};

class Mixture {
 public:
  /// Opens data.sources (every store checked, strides resolved), or data.path as one source.
  static std::unique_ptr<Mixture> Open(const pb::DataConfig& data);
  /// One store the caller keeps alive, at `stride`, with its own statistics.
  static std::unique_ptr<Mixture> Single(const EpisodeStore& store, int stride);
  ~Mixture();

  int size() const { return int(sources_.size()); }
  const Source& source(int s) const { return sources_.at(size_t(s)); }
  int height() const { return height_; }
  int width() const { return width_; }
  /// Batches carry actions (factors) only when every source has the same action_dim (factor names).
  int action_dim() const { return action_dim_; }
  const std::vector<std::string>& factor_names() const { return factor_names_; }
  const std::vector<std::string>& factor_reduce() const { return factor_reduce_; }
  uint64_t total_pairs() const;
  sharding::MixtureOrder Order(uint64_t seed) const;

 private:
  Mixture() = default;
  void Finish();
  std::vector<std::unique_ptr<EpisodeStore>> owned_;
  std::vector<Source> sources_;
  int height_ = 0, width_ = 0, action_dim_ = 0;
  std::vector<std::string> factor_names_, factor_reduce_;
};

/// The stride of source `s` of data.sources in frames: stride, else round(stride_seconds * fps)
/// of its episodes (UserError when they record different rates), else data.stride.
int SourceStride(const pb::DataConfig& data, int s, const EpisodeStore& store);

}  // namespace gdlam::data
