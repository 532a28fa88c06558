// Data subcommands: synth, ingest, inspect.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <map>

#include "apps/commands.h"
#include "common/error.h"        // UserError
#include "checkpoints/checkpoint.h"  // ListCheckpoints, VerifyCheckpoint
#include "config/config.h"       // config::Load
#include "data/episode_store.h"  // EpisodeStore
#include "data/synth_world.h"    // WriteSynthDataset
#include "data/video_ingest.h"   // Ingest

namespace gdlam::apps {

void ConfigArgs::Add(CLI::App* cmd, bool required) {
  auto* opt = cmd->add_option("--config", path, "text-format config (configs/*.pbtxt)");
  if (required) opt->required();
  cmd->add_option("--set", overrides, "override a config field, e.g. --set model.num_groups=8 (repeatable)")
      ->expected(1)
      ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
}

pb::Config ConfigArgs::Load(const std::string& weights) const {
  if (path.empty()) return config::LoadFromString("", "(defaults)", overrides, weights);
  return config::Load(path, overrides, weights);
}

void AddSynth(CLI::App* app) {
  auto* cmd = app->add_subcommand("synth", "generate the synthetic tabletop world (DESIGN 6)");
  auto args = std::make_shared<ConfigArgs>();
  auto out = std::make_shared<std::string>();
  auto split = std::make_shared<std::string>("id");
  args->Add(cmd, true);
  cmd->add_option("--out", *out, "dataset directory (default: data.path)");
  cmd->add_option("--split", *split, "id, or ood (new textures, colours and layout; same causes)")
      ->check(CLI::IsMember({"id", "ood"}));
  auto video = std::make_shared<std::string>();
  auto video_episodes = std::make_shared<int>(4);
  cmd->add_option("--video", *video, "also write the first episodes as a video (+ .actions.csv sidecar)");
  cmd->add_option("--video-episodes", *video_episodes, "episodes in that video")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  cmd->callback([=] {
    const pb::Config cfg = args->Load();
    const std::string dir = out->empty() ? cfg.data().path() : *out;
    const auto s = *split == "ood" ? data::SynthSplit::kOod : data::SynthSplit::kId;
    if (cfg.synth().episode_length() <= cfg.data().stride())
      spdlog::warn("synth.episode_length = {} gives no pair at data.stride = {}: the dataset cannot be trained on",
                   cfg.synth().episode_length(), cfg.data().stride());
    const auto sum = data::WriteSynthDataset(cfg, dir, s);
    std::printf("synth: wrote %lld episodes, %lld frames (%dx%d, split %s) in %d file(s) to %s: %.0f frames/s\n",
                (long long)sum.episodes, (long long)sum.frames, cfg.data().image_size(), cfg.data().image_size(),
                split->c_str(), sum.files, dir.c_str(), sum.frames / std::max(sum.seconds, 1e-9));
    if (!video->empty()) {
      const int64_t n = data::WriteSynthVideo(cfg, *video, s, *video_episodes);
      std::printf("synth: wrote %lld frames as the video %s (actions beside it)\n", (long long)n, video->c_str());
    }
  });
}

void AddIngest(CLI::App* app) {
  auto* cmd = app->add_subcommand("ingest", "turn videos and image folders into the episode store");
  auto args = std::make_shared<ConfigArgs>();
  auto out = std::make_shared<std::string>();
  auto inputs = std::make_shared<std::vector<std::string>>();
  auto opt = std::make_shared<data::IngestOptions>();
  args->Add(cmd, false);
  cmd->add_option("--out", *out, "dataset directory")->required();
  cmd->add_flag("--strict", opt->strict, "fail on the first unreadable source instead of skipping it");
  cmd->add_option("--max-episode-frames", opt->max_episode_frames, "cut longer runs into episodes of this length")
      ->check(CLI::Range(int64_t(2), int64_t(1) << 40))
      ->capture_default_str();
  cmd->add_option("inputs", *inputs, "video files (mp4, avi, mkv, ...) and folders of images")->required();
  cmd->callback([=] {
    const pb::Config cfg = args->Load();
    const auto r = data::Ingest(*inputs, *out, cfg, *opt);
    std::printf("ingest: %lld episodes, %lld frames (%dx%d) from %d of %d source(s) in %d file(s) to %s\n",
                (long long)r.episodes, (long long)r.frames, cfg.data().image_size(), cfg.data().image_size(),
                r.sources - r.sources_skipped, r.sources, r.files, out->c_str());
    if (r.sources_skipped || r.failed_frames || r.short_pieces)
      std::printf("ingest: %d source(s) skipped, %lld frame(s) failed to decode, %lld piece(s) too short (see warnings)\n",
                  r.sources_skipped, (long long)r.failed_frames, (long long)r.short_pieces);
  });
}

void AddInspect(CLI::App* app) {
  auto* cmd = app->add_subcommand("inspect", "print what a dataset or a training run holds");
  auto path = std::make_shared<std::string>();
  cmd->add_option("path", *path, "dataset directory, episode file, or run directory")->required();
  cmd->callback([=] {
    namespace fs = std::filesystem;
    if (fs::exists(fs::path(*path) / "config.pbtxt") || !checkpoints::ListCheckpoints(*path).empty()) {
      // A training run: list its checkpoints and verify every checksum.
      const auto list = checkpoints::ListCheckpoints(*path);
      std::printf("run %s: %zu checkpoint(s)\n", path->c_str(), list.size());
      int damaged = 0;
      for (const auto& c : list) {
        pb::Manifest m;
        std::string why;
        const bool ok = checkpoints::VerifyCheckpoint(c.dir, &m, &why);
        uint64_t bytes = 0;
        for (const auto& f : m.files()) bytes += f.bytes();
        if (ok) std::printf("  %s  step %lld  %d worker(s)  %.2f MB  ok\n", fs::path(c.dir).filename().c_str(),
                            (long long)m.step(), m.world_size(), bytes / 1e6);
        else std::printf("  %s  DAMAGED: %s\n", fs::path(c.dir).filename().c_str(), why.c_str()), ++damaged;
      }
      GDLAM_CHECK(damaged == 0, "{}: {} damaged checkpoint(s) (resume --resume auto uses the newest good one)", *path, damaged);
      return;
    }
    auto store = data::EpisodeStore::Open(*path);
    const auto& eps = store->episodes();
    std::map<std::string, int> splits, files;
    int64_t min_t = INT64_MAX, max_t = 0;
    for (const auto& e : eps) {
      ++splits[e.split];
      ++files[e.file];
      min_t = std::min(min_t, e.num_frames);
      max_t = std::max(max_t, e.num_frames);
    }
    std::printf("dataset %s\n", path->c_str());
    std::printf("  files        %zu\n", files.size());
    std::printf("  episodes     %zu (", eps.size());
    bool first = true;
    for (const auto& [name, n] : splits) std::printf("%s%s: %d", first ? "" : ", ", name.c_str(), n), first = false;
    std::printf(")\n  frames       %lld (per episode %lld..%lld)\n", (long long)store->total_frames(), (long long)min_t,
                (long long)max_t);
    std::printf("  resolution   %dx%d RGB\n", store->width(), store->height());
    const auto& st = store->action_stats();
    if (store->action_dim() > 0) {
      std::printf("  actions      %d-D over %lld frames%s\n", store->action_dim(), (long long)st.count,
                  store->action_dim() == 7 ? " (6 end-effector deltas + gripper, Appendix B)" : "");
      std::printf("    mean      ");
      for (double m : st.mean) std::printf(" %+.4f", m);
      std::printf("\n    std       ");
      for (double s : st.std) std::printf(" %.4f", s);
      std::printf("\n");
    } else {
      std::printf("  actions      none (action-free video)\n");
    }
    const auto& names = store->factor_names();
    std::printf("  factors      %zu", names.size());
    for (size_t k = 0; k < names.size(); ++k) std::printf("%s%s", k ? ", " : ": ", names[k].c_str());
    std::printf("\n  masks        %zu", store->mask_names().size());
    for (size_t k = 0; k < store->mask_names().size(); ++k)
      std::printf("%s%s", k ? ", " : ": ", store->mask_names()[k].c_str());
    std::printf("\n");
  });
}

}  // namespace gdlam::apps
