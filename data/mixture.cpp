#include "data/mixture.h"

#include <spdlog/spdlog.h>

#include <cmath>

#include "common/error.h"  // GDLAM_CHECK

namespace gdlam::data {

int SourceStride(const pb::DataConfig& data, int s, const EpisodeStore& store) {
  const auto& src = data.sources(s);
  if (src.stride() > 0) return src.stride();
  if (src.stride_seconds() <= 0) return data.stride();
  double fps = 0;
  for (const auto& e : store.episodes()) {
    GDLAM_CHECK(fps == 0 || e.fps == fps, "data.sources[{}] ({}): stride_seconds needs one frame rate, but its episodes "
                "record {} and {} fps; give stride in frames", s, src.path(), fps, e.fps);
    fps = e.fps;
  }
  const int frames = int(std::lround(src.stride_seconds() * fps));
  GDLAM_CHECK(frames >= 1, "data.sources[{}] ({}): stride_seconds = {} at {} fps is less than one frame", s, src.path(),
              src.stride_seconds(), fps);
  return frames;
}

namespace {
double CommonFps(const EpisodeStore& store) {
  double fps = 0;
  for (const auto& e : store.episodes()) {
    if (fps != 0 && e.fps != fps) return 0;
    fps = e.fps;
  }
  return fps;
}
}  // namespace

std::unique_ptr<Mixture> Mixture::Open(const pb::DataConfig& data) {
  std::unique_ptr<Mixture> m(new Mixture());
  if (data.sources_size() == 0) {
    m->owned_.push_back(EpisodeStore::Open(data.path()));
    const auto& st = m->owned_.back()->action_stats();
    m->sources_.push_back(
        {data.path(), m->owned_.back().get(), PairIndex(*m->owned_.back(), data.stride()), 1.0, CommonFps(*m->owned_.back()),
         st.mean, st.std});
    m->Finish();
    return m;
  }
  double total = 0;
  for (const auto& s : data.sources()) total += s.weight();
  for (int k = 0; k < data.sources_size(); ++k) {
    const auto& src = data.sources(k);
    m->owned_.push_back(EpisodeStore::Open(src.path()));
    const EpisodeStore& store = *m->owned_.back();
    GDLAM_CHECK(store.height() == data.image_size() && store.width() == data.image_size(),
                "data.sources[{}] ({}): {}x{} frames, data.image_size is {} (ingest it again at that size)", k, src.path(),
                store.width(), store.height(), data.image_size());
    std::vector<double> mean(src.action_mean().begin(), src.action_mean().end()),
        sd(src.action_std().begin(), src.action_std().end());
    if (!mean.empty()) {
      GDLAM_CHECK(int(mean.size()) == store.action_dim(), "data.sources[{}] ({}): {} action_mean values for {}-D actions",
                  k, src.path(), mean.size(), store.action_dim());
    } else {
      mean = store.action_stats().mean;
      sd = store.action_stats().std;
    }
    m->sources_.push_back({src.path(), &store, PairIndex(store, SourceStride(data, k, store)), src.weight() / total,
                           CommonFps(store), mean, sd});
  }
  m->Finish();
  return m;
}

std::unique_ptr<Mixture> Mixture::Single(const EpisodeStore& store, int stride) {
  std::unique_ptr<Mixture> m(new Mixture());
  const auto& st = store.action_stats();
  m->sources_.push_back({store.path(), &store, PairIndex(store, stride), 1.0, CommonFps(store), st.mean, st.std});
  m->Finish();
  return m;
}

Mixture::~Mixture() = default;

void Mixture::Finish() {
  const EpisodeStore& first = *sources_[0].store;
  height_ = first.height();
  width_ = first.width();
  action_dim_ = first.action_dim();
  factor_names_ = first.factor_names();
  factor_reduce_ = first.factor_reduce();
  for (const auto& s : sources_) {
    GDLAM_CHECK(s.store->height() == height_ && s.store->width() == width_, "{}: {}x{} frames, {} has {}x{}", s.name,
                s.store->width(), s.store->height(), sources_[0].name, width_, height_);
    if (s.store->action_dim() != action_dim_) action_dim_ = 0;
    if (s.store->factor_names() != factor_names_ || s.store->factor_reduce() != factor_reduce_) {
      factor_names_.clear();
      factor_reduce_.clear();
    }
  }
  if (sources_.size() > 1 && action_dim_ == 0 && first.action_dim() > 0)
    spdlog::info("mixture: the sources' action spaces differ, so batches carry no actions (training needs none)");
}

uint64_t Mixture::total_pairs() const {
  uint64_t n = 0;
  for (const auto& s : sources_) n += s.pairs.size();
  return n;
}

sharding::MixtureOrder Mixture::Order(uint64_t seed) const {
  std::vector<uint64_t> sizes;
  std::vector<double> weights;
  for (const auto& s : sources_) {
    sizes.push_back(s.pairs.size());
    weights.push_back(s.share);
  }
  return sharding::MixtureOrder(sizes, weights, seed);
}

}  // namespace gdlam::data
