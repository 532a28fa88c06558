#include "worker/precompute.h"

#include <spdlog/spdlog.h>

#include <chrono>
#include <filesystem>

#include "common/error.h"     // GDLAM_CHECK
#include "common/progress.h"  // Progress
#include "data/pair_loader.h"   // NormalizeFrame
#include "model/precision.h"   // AutocastScope, Fp32

namespace gdlam::worker {

data::FeatureIdentity FeatureIdentityOf(model::LatentActionModel& m, const pb::Config& cfg) {
  data::FeatureIdentity id;
  id.tokenizer_hash = m.TokenizerHash();
  id.tokenizer_kind = pb::TokenizerConfig::Kind_Name(cfg.model().tokenizer().kind());
  id.image_size = cfg.data().image_size();
  id.normalize = pb::DataConfig::Normalize_Name(cfg.data().normalize());
  id.tokens = m.grid() * m.grid();
  id.dim = m.token_width();
  return id;
}

PrecomputeSummary Precompute(model::LatentActionModel& m, const pb::Config& cfg, const data::EpisodeStore& store,
                             const PrecomputeOptions& o) {
  namespace fs = std::filesystem;
  const auto t0 = std::chrono::steady_clock::now();
  GDLAM_CHECK(store.height() == cfg.data().image_size() && store.width() == cfg.data().image_size(),
              "{}: frames are {}x{} but data.image_size is {}", store.path(), store.height(), store.width(),
              cfg.data().image_size());
  std::error_code ec;
  fs::create_directories(o.out, ec);
  GDLAM_CHECK(!ec && fs::is_directory(o.out), "--out {}: cannot create the directory ({})", o.out, ec.message());
  const auto id = FeatureIdentityOf(m, cfg);
  const auto files = data::StoreFiles(store);
  PrecomputeSummary sum;
  std::vector<size_t> mine;
  int64_t pending_frames = 0;
  for (size_t f = size_t(o.rank); f < files.size(); f += size_t(o.world)) {
    ++sum.shards;
    if (data::FeatureShardDone(o.out, store, files[f], id)) {
      ++sum.skipped;
      continue;
    }
    mine.push_back(f);
    for (int e : files[f].episodes) pending_frames += store.episodes()[size_t(e)].num_frames;
  }
  m.eval();
  torch::NoGradGuard no_grad;
  const torch::Device device = m.parameters().front().device();  // gdlam precompute --device moved it
  const int S = cfg.data().image_size();
  const size_t plane = size_t(S) * size_t(S);
  Progress progress("precompute: tokenizer", double(pending_frames), "frames");
  std::vector<uint8_t> rgb(plane * 3);
  for (size_t f : mine) {
    data::FeatureShardWriter w(o.out, store, files[f], id, o.float32);
    for (size_t k = 0; k < files[f].episodes.size(); ++k) {
      const int e = files[f].episodes[k];
      const int64_t T = store.episodes()[size_t(e)].num_frames;
      std::vector<torch::Tensor> parts;
      for (int64_t t0b = 0; t0b < T; t0b += o.batch) {  // fixed chunks from t = 0: the same values on a rerun
        const int64_t n = std::min<int64_t>(o.batch, T - t0b);
        auto x = torch::empty({n, 3, S, S}, torch::kFloat);
        float* px = x.data_ptr<float>();
        for (int64_t i = 0; i < n; ++i) {  // the loader's normalisation: the tokens equal the training path's
          store.ReadFrame(e, t0b + i, rgb.data());
          data::NormalizeFrame(rgb.data(), S, S, cfg.data().normalize(), px + size_t(i) * 3 * plane);
        }
        torch::Tensor tokens;
        {
          model::AutocastScope autocast(device, o.precision);
          tokens = m.Tokenize(x.to(device));
        }
        parts.push_back(model::Fp32(tokens).cpu());
        sum.frames += n;
        progress.Update(double(sum.frames));
      }
      auto u = torch::cat(parts, 0).contiguous();  // [T, P, D]
      GDLAM_ASSERT(u.size(1) == id.tokens && u.size(2) == id.dim, "tokenizer gave [{}, {}] per frame", u.size(1), u.size(2));
      if (o.float32) {
        w.Add(int(k), u.data_ptr<float>(), nullptr);
      } else {
        auto h = u.to(torch::kHalf).contiguous();
        w.Add(int(k), nullptr, reinterpret_cast<const uint16_t*>(h.data_ptr<at::Half>()));
      }
    }
    w.Commit();
    ++sum.written;
  }
  sum.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return sum;
}

}  // namespace gdlam::worker
