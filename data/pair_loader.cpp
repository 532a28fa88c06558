#include "data/pair_loader.h"

#include <algorithm>
#include <condition_variable>
#include <exception>
#include <map>
#include <mutex>
#include <thread>

#include "common/error.h"             // GDLAM_CHECK
#include "data/net_action.h"          // NetRelativeAction, NetFactors
#include "sharding/sample_order.h"    // MixtureOrder, StepPosition

namespace gdlam::data {

void FrameScaleShift(pb::DataConfig::Normalize normalize, int c, float* scale, float* shift) {
  // uint8 -> float: x' = (x / 255 - mean_c) / std_c (ImageNet statistics, as DINOv2 expects).
  const float mean[3] = {0.485f, 0.456f, 0.406f}, sd[3] = {0.229f, 0.224f, 0.225f};
  const bool imagenet = normalize == pb::DataConfig::IMAGENET;
  *scale = imagenet ? 1.0f / (255.0f * sd[c]) : 1.0f / 255.0f;
  *shift = imagenet ? -mean[c] / sd[c] : 0.0f;
}

void NormalizeFrame(const uint8_t* rgb, int height, int width, pb::DataConfig::Normalize normalize, float* dst) {
  const size_t plane = size_t(height) * size_t(width);
  for (int c = 0; c < 3; ++c) {
    float scale, shift;
    FrameScaleShift(normalize, c, &scale, &shift);
    for (size_t i = 0; i < plane; ++i) dst[size_t(c) * plane + i] = float(rgb[i * 3 + size_t(c)]) * scale + shift;
  }
}

namespace {
// Sizes `out` for B pairs of H x W frames with A action and K factor columns; `raw`: frames as
// stored, and tokens too when `half` (a float16 cache).
void Shape(int B, int H, int W, int A, int K, size_t tokens, bool raw, bool half, Batch* out) {
  const size_t plane = size_t(H) * size_t(W);
  out->size = B;
  out->height = H;
  out->width = W;
  out->step = 0;
  out->x_t.resize(raw ? 0 : size_t(B) * 3 * plane);
  out->x_t1.resize(raw ? 0 : size_t(B) * 3 * plane);
  out->rgb_t.resize(raw ? size_t(B) * 3 * plane : 0);
  out->rgb_t1.resize(raw ? size_t(B) * 3 * plane : 0);
  const bool bits = raw && half;
  out->h_t.resize(bits ? size_t(B) * tokens : 0);
  out->h_t1.resize(bits ? size_t(B) * tokens : 0);
  out->net_action.resize(size_t(B) * size_t(A));
  out->factors.resize(size_t(B) * size_t(K));
  out->pair.resize(size_t(B));
  out->source.assign(size_t(B), 0);
  out->position.assign(size_t(B), 0);
  out->episode.resize(size_t(B));
  out->t.resize(size_t(B));
  out->u_t.resize(bits ? 0 : size_t(B) * tokens);
  out->u_t1.resize(bits ? 0 : size_t(B) * tokens);
}

// Sample b of `out`: pair `id` of `store` at the stride of `pairs`. A and K are the batch's
// columns (0 = none); mean and sd are Appendix B's statistics of the source.
void FillOne(const EpisodeStore& store, const PairIndex& pairs, const std::vector<double>& mean,
             const std::vector<double>& sd, const std::vector<std::string>& factor_reduce, const pb::DataConfig& data,
             uint64_t id, int b, int A, int K, const FeatureCache* cache, std::vector<uint8_t>* frame, Batch* out) {
  const int H = out->height, W = out->width, s = pairs.stride();
  const size_t plane = size_t(H) * size_t(W);
  const size_t tokens = cache ? size_t(cache->tokens() * cache->dim()) : 0;  // floats per frame
  const auto p = pairs.At(id);
  out->pair[size_t(b)] = id;
  out->episode[size_t(b)] = p.episode;
  out->t[size_t(b)] = p.t;
  for (int which = 0; which < 2; ++which) {
    const int64_t t = p.t + (which ? s : 0);
    auto& rgb = which ? out->rgb_t1 : out->rgb_t;
    if (!rgb.empty()) {  // raw: the device normalises
      store.ReadFrame(p.episode, t, rgb.data() + size_t(b) * 3 * plane);
    } else {
      store.ReadFrame(p.episode, t, frame->data());
      NormalizeFrame(frame->data(), H, W, data.normalize(), (which ? out->x_t1 : out->x_t).data() + size_t(b) * 3 * plane);
    }
    if (!cache) continue;
    auto& bits = which ? out->h_t1 : out->h_t;
    if (!bits.empty()) cache->ReadTokenBits(p.episode, t, bits.data() + size_t(b) * tokens);
    else cache->ReadTokens(p.episode, t, (which ? out->u_t1 : out->u_t).data() + size_t(b) * tokens);
  }
  // Appendix B over the s steps a_t .. a_{t+s-1} that lead from x_t to x_{t+s}.
  if (A > 0)
    NetRelativeAction(store.actions(p.episode).data() + size_t(p.t) * size_t(A), s, A, mean, sd, data.action_eps(),
                      out->net_action.data() + size_t(b) * size_t(A));
  if (K > 0)
    NetFactors(store.factors(p.episode).data() + size_t(p.t) * size_t(K), s, factor_reduce,
               out->factors.data() + size_t(b) * size_t(K));
}
}  // namespace

void BuildBatch(const Mixture& sources, const pb::DataConfig& data, const LoaderOptions& opt, uint64_t step, Batch* out) {
  const int B = opt.per_worker_batch;
  GDLAM_ASSERT(step >= opt.state.next_step, "step {} before the loader's start {}", step, opt.state.next_step);
  const uint64_t position = opt.state.position + sharding::StepPosition(step - opt.state.next_step, opt.world, B);
  const auto picks = sources.Order(opt.state.seed).WorkerBatch(position, opt.world, opt.rank, B);
  const int A = sources.action_dim(), K = int(sources.factor_names().size());
  const FeatureCache* cache = opt.cache;
  Shape(B, sources.height(), sources.width(), A, K, cache ? size_t(cache->tokens() * cache->dim()) : 0, opt.raw_inputs,
        cache && cache->float16(), out);
  std::vector<uint8_t> frame(size_t(sources.height()) * size_t(sources.width()) * 3);
  for (int b = 0; b < B; ++b) {
    const auto& src = sources.source(picks[size_t(b)].source);
    FillOne(*src.store, src.pairs, src.action_mean, src.action_std, sources.factor_reduce(), data, picks[size_t(b)].pair, b,
            A, K, cache, &frame, out);
    out->source[size_t(b)] = picks[size_t(b)].source;
    out->position[size_t(b)] = position + uint64_t(opt.rank) * uint64_t(B) + uint64_t(b);
  }
  out->step = step;
}

void FillPairs(const EpisodeStore& store, const PairIndex& pairs, const pb::DataConfig& data,
               const std::vector<uint64_t>& ids, Batch* out, const FeatureCache* cache) {
  const int B = int(ids.size()), A = store.action_dim(), K = int(store.factor_names().size());
  Shape(B, store.height(), store.width(), A, K, cache ? size_t(cache->tokens() * cache->dim()) : 0, false, false, out);
  std::vector<uint8_t> frame(size_t(store.height()) * size_t(store.width()) * 3);
  const auto& stats = store.action_stats();
  for (int b = 0; b < B; ++b)
    FillOne(store, pairs, stats.mean, stats.std, store.factor_reduce(), data, ids[size_t(b)], b, A, K, cache, &frame, out);
}

struct PairLoader::Impl {
  const Mixture& sources;
  pb::DataConfig data;
  LoaderOptions options;
  std::mutex mu;
  std::condition_variable cv;
  std::map<uint64_t, Batch> ready;     // [step]
  std::exception_ptr error;
  uint64_t next_claim = 0, next_out = 0;
  bool stop = false;
  std::vector<std::thread> threads;

  Impl(const Mixture& s, const pb::DataConfig& d, LoaderOptions o) : sources(s), data(d), options(o) {
    next_claim = next_out = o.state.next_step;
  }

  void Run() {
    while (true) {
      uint64_t step;
      {
        std::unique_lock<std::mutex> lock(mu);
        cv.wait(lock, [&] { return stop || next_claim < next_out + uint64_t(data.prefetch_batches()); });
        if (stop) return;
        step = next_claim++;
      }
      Batch b;
      try {
        BuildBatch(sources, data, options, step, &b);
      } catch (...) {
        std::lock_guard<std::mutex> lock(mu);
        if (!error) error = std::current_exception();
        cv.notify_all();
        return;
      }
      std::lock_guard<std::mutex> lock(mu);
      ready.emplace(step, std::move(b));
      cv.notify_all();
    }
  }
};

PairLoader::PairLoader(const Mixture& sources, const pb::DataConfig& data, LoaderOptions options)
    : impl_(new Impl(sources, data, options)) {
  GDLAM_ASSERT(options.world > 0 && options.rank >= 0 && options.rank < options.world && options.per_worker_batch > 0,
               "loader options");
  for (int i = 0; i < data.loader_threads(); ++i) impl_->threads.emplace_back([this] { impl_->Run(); });
}

PairLoader::~PairLoader() {
  {
    std::lock_guard<std::mutex> lock(impl_->mu);
    impl_->stop = true;
  }
  impl_->cv.notify_all();
  for (auto& t : impl_->threads) t.join();
}

Batch PairLoader::Next() {
  std::unique_lock<std::mutex> lock(impl_->mu);
  const uint64_t want = impl_->next_out;
  impl_->cv.wait(lock, [&] { return impl_->ready.count(want) > 0 || impl_->error; });
  auto it = impl_->ready.find(want);
  if (it == impl_->ready.end()) std::rethrow_exception(impl_->error);
  Batch b = std::move(it->second);
  impl_->ready.erase(it);
  ++impl_->next_out;
  impl_->cv.notify_all();
  return b;
}

LoaderState PairLoader::state() const {
  std::lock_guard<std::mutex> lock(impl_->mu);
  const auto& start = impl_->options.state;
  const auto& o = impl_->options;
  return {start.seed, impl_->next_out,
          start.position + sharding::StepPosition(impl_->next_out - start.next_step, o.world, o.per_worker_batch)};
}

}  // namespace gdlam::data
