// Data-path benchmark (issue 2), as ratios measured side by side in one run:
//   synth:  frames/s generated at 64 px on one core (target: >= 2000)
//   loader: pairs/s from HDF5 with prefetching threads vs a plain in-memory copy of the same
//           bytes (uint8 frames -> normalised float), and the largest difference between them.
// Usage: bench_data [--config configs/smoke.pbtxt] [--seconds 3]
#include <opencv2/core.hpp>  // cv::setNumThreads

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <string>

#include "common/error.h"      // UserError
#include "config/config.h"     // config::Load
#include "data/pair_loader.h"  // PairLoader, BuildBatch
#include "data/synth_world.h"  // GenerateSynthEpisode, WriteSynthDataset

using namespace gdlam;
using Clock = std::chrono::steady_clock;

static double Since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

int main(int argc, char** argv) {
  std::string cfg_path = "configs/smoke.pbtxt";
  double seconds = 3;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--config")) cfg_path = argv[i + 1];
    if (!std::strcmp(argv[i], "--seconds")) seconds = std::atof(argv[i + 1]);
  }
  try {
    cv::setNumThreads(1);
    pb::Config cfg = config::Load(cfg_path, {"data.image_size=64", "synth.episode_length=200", "synth.num_episodes=40"});

    // 1. Synthetic world generation, one core.
    int64_t frames = 0;
    auto t0 = Clock::now();
    for (int e = 0; Since(t0) < seconds; ++e) frames += GenerateSynthEpisode(cfg.synth(), 64, data::SynthSplit::kId, e).num_frames;
    const double synth_fps = double(frames) / Since(t0);
    std::printf("synth    %8.0f frames/s at 64 px, one core (target >= 2000: %s)\n", synth_fps,
                synth_fps >= 2000 ? "met" : "NOT met");

    // 2. Loader from HDF5 vs the same bytes copied from memory.
    const auto dir = (std::filesystem::temp_directory_path() / "gdlam_bench_data").string();
    data::WriteSynthDataset(cfg, dir, data::SynthSplit::kId);
    auto store = data::EpisodeStore::Open(dir);
    const auto sources = data::Mixture::Single(*store, cfg.data().stride());
    data::LoaderOptions opt;
    opt.per_worker_batch = cfg.train().batch_size();
    opt.state.seed = 1;
    int64_t pairs = 0;
    {
      data::PairLoader loader(*sources, cfg.data(), opt);
      loader.Next();  // threads warm
      t0 = Clock::now();
      while (Since(t0) < seconds) pairs += loader.Next().size;
    }
    const double loader_rate = double(pairs) / Since(t0);

    // Reference: the episodes already in memory; per pair, copy both frames and normalise.
    std::vector<data::Episode> eps;
    for (size_t e = 0; e < store->episodes().size(); ++e) eps.push_back(store->ReadEpisode(int(e)));
    data::PairIndex index(*store, cfg.data().stride());
    const size_t plane = 64 * 64;
    std::vector<float> dst(plane * 3 * 2);
    data::Batch check;
    data::BuildBatch(*sources, cfg.data(), opt, 0, &check);
    float max_diff = 0;
    int64_t ref_pairs = 0;
    t0 = Clock::now();
    for (uint64_t step = 0; Since(t0) < seconds; ++step) {
      for (int b = 0; b < opt.per_worker_batch; ++b, ++ref_pairs) {
        const auto p = index.At((step * uint64_t(opt.per_worker_batch) + uint64_t(b)) % index.size());
        for (int w = 0; w < 2; ++w) {
          const uint8_t* src = eps[size_t(p.episode)].frames.data() + size_t(p.t + w * cfg.data().stride()) * plane * 3;
          for (size_t i = 0; i < plane; ++i)
            for (int c = 0; c < 3; ++c) dst[size_t(w) * 3 * plane + size_t(c) * plane + i] = float(src[i * 3 + size_t(c)]);
        }
      }
    }
    const double ref_rate = double(ref_pairs) / Since(t0);
    // Same bytes, same layout: the loader's first pair against the reference conversion.
    {
      const auto p = index.At(check.pair[0]);
      const uint8_t* src = eps[size_t(p.episode)].frames.data() + size_t(p.t) * plane * 3;
      for (size_t i = 0; i < plane; ++i)
        for (int c = 0; c < 3; ++c) {
          const float mean[3] = {0.485f, 0.456f, 0.406f}, sd[3] = {0.229f, 0.224f, 0.225f};
          const float want = (src[i * 3 + size_t(c)] / 255.0f - mean[c]) / sd[c];
          max_diff = std::max(max_diff, std::abs(want - check.x_t[size_t(c) * plane + i]));
        }
    }
    std::printf("loader   %8.0f pairs/s from HDF5, %d thread(s), prefetch %d\n", loader_rate, cfg.data().loader_threads(),
                cfg.data().prefetch_batches());
    std::printf("memcpy   %8.0f pairs/s copying the same bytes from memory\n", ref_rate);
    std::printf("ratio    %8.3f (loader / in-memory copy); largest difference %.2g\n", loader_rate / ref_rate, max_diff);
  } catch (const UserError& e) {
    std::fprintf(stderr, "bench_data: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
