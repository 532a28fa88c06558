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
#include "data/mixture.h"        // Mixture
#include "data/synth_world.h"    // WriteSynthDataset
#include "data/ingest_lerobot.h"   // IngestLerobot
#include "data/ingest_rlds.h"      // IngestRlds
#include "data/ingest_robomimic.h" // IngestRobomimic
#include "data/video_ingest.h"     // Ingest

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
  auto* cmd = app->add_subcommand("ingest", "turn videos, image folders and robot datasets into the episode store");
  cmd->footer(
      "Formats (--format):\n"
      "  video      video files and folders of images; actions from <clip>.actions.csv/.npy beside each\n"
      "  robomimic  robomimic / LIBERO HDF5 files: data/demo_<k>/obs/<camera> and actions, demos in numeric\n"
      "             order; --split reads the demos listed in mask/<split>; data attributes kept\n"
      "  rlds       TFDS/RLDS dataset directories (dataset_info.json, features.json, <name>-<split>.tfrecord-*),\n"
      "             read without TensorFlow: CRCs checked, images decoded with OpenCV\n"
      "  lerobot    LeRobot v2 dataset folders (meta/info.json, meta/episodes.jsonl, videos/chunk-*/...).\n"
      "             Debian has no Parquet reader: export the actions once per episode as\n"
      "             <dataset>/actions/episode_000000.npy (or .csv), [length, A], e.g. in Python:\n"
      "               for f in sorted(glob('data/chunk-*/episode_*.parquet')):\n"
      "                   np.save('actions/' + basename(f)[:-8] + '.npy', np.stack(pd.read_parquet(f)['action']))\n"
      "             Without that folder the episodes are ingested without actions.\n"
      "A damaged file, record or demo is named and skipped (--strict fails instead); a summary ends the run.");
  auto args = std::make_shared<ConfigArgs>();
  auto out = std::make_shared<std::string>();
  auto inputs = std::make_shared<std::vector<std::string>>();
  auto opt = std::make_shared<data::IngestOptions>();
  auto format = std::make_shared<std::string>("video");
  auto robomimic = std::make_shared<data::RobomimicOptions>();
  auto rlds = std::make_shared<data::RldsOptions>();
  auto lerobot = std::make_shared<data::LerobotOptions>();
  auto camera = std::make_shared<std::string>();
  auto split = std::make_shared<std::string>();
  auto fps = std::make_shared<double>(0);
  args->Add(cmd, false);
  cmd->add_option("--out", *out, "dataset directory")->required();
  cmd->add_option("--format", *format, "video, robomimic, rlds or lerobot")
      ->check(CLI::IsMember({"video", "robomimic", "rlds", "lerobot"}))
      ->capture_default_str();
  cmd->add_flag("--strict", opt->strict, "fail on the first damaged source, record or demo instead of skipping it");
  cmd->add_option("--max-episode-frames", opt->max_episode_frames, "cut longer runs into episodes of this length")
      ->check(CLI::Range(int64_t(2), int64_t(1) << 40))
      ->capture_default_str();
  cmd->add_option("--camera", *camera, "robomimic obs key or lerobot video key (default: the first camera listed)");
  cmd->add_option("--split", *split, "robomimic: read the demos of mask/<split>; rlds: the split's shards (default train)");
  cmd->add_option("--image-key", rlds->image_key, "rlds image feature, e.g. steps/observation/image_0 (default: the first)");
  cmd->add_option("--action-key", rlds->action_key, "rlds action feature (default: steps/action)");
  cmd->add_option("--actions-dir", lerobot->actions_dir, "lerobot: folder of episode_*.npy/.csv actions (default: "
                  "<dataset>/actions)");
  cmd->add_option("--fps", *fps, "robomimic, rlds: frames per second of the recordings (they store none; default "
                  "data.default_fps)")->check(CLI::PositiveNumber);
  cmd->add_flag("--rotate-180", robomimic->rotate_180, "robomimic: turn every image by 180 degrees (LIBERO renders "
                "its cameras upside down)");
  cmd->add_option("inputs", *inputs, "videos and image folders, HDF5 files, or dataset directories (per --format)")
      ->required();
  cmd->callback([=] {
    const pb::Config cfg = args->Load();
    data::IngestReport r;
    if (*format == "robomimic") {
      robomimic->camera = *camera;
      robomimic->split = *split;
      robomimic->fps = *fps;
      r = data::IngestRobomimic(*inputs, *out, cfg, *robomimic, *opt);
    } else if (*format == "rlds") {
      if (!split->empty()) rlds->split = *split;
      rlds->fps = *fps;
      r = data::IngestRlds(*inputs, *out, cfg, *rlds, *opt);
    } else if (*format == "lerobot") {
      lerobot->camera = *camera;
      r = data::IngestLerobot(*inputs, *out, cfg, *lerobot, *opt);
    } else {
      r = data::Ingest(*inputs, *out, cfg, *opt);
    }
    std::printf("%s\n", data::Summary(r, *out, cfg.data().image_size()).c_str());
  });
}

namespace {
// Each source's configured share, the share of the first 100,000 stream positions, its frames,
// fps and stride (issue 12).
void InspectMixture(const pb::Config& cfg) {
  const auto mix = data::Mixture::Open(cfg.data());
  const auto order = mix->Order(cfg.train().seed());
  const uint64_t N = 100000;
  std::vector<uint64_t> drawn(size_t(mix->size()), 0);
  for (uint64_t p = 0; p < N; ++p) ++drawn[size_t(order.At(p).source)];
  std::printf("mixture of %d sources (data.sources), %llu pairs, %dx%d RGB, actions %s\n", mix->size(),
              (unsigned long long)mix->total_pairs(), mix->width(), mix->height(),
              mix->action_dim() > 0 ? fmt::format("{}-D in every source", mix->action_dim()).c_str()
                                    : "not common to all sources (batches carry none)");
  int w = 4;
  for (int s = 0; s < mix->size(); ++s) w = std::max(w, int(mix->source(s).name.size()));
  std::printf("  %-3s %-*s %8s %8s %9s %7s %11s %10s\n", "#", w, "path", "weight", "drawn", "episodes", "fps", "stride",
              "pairs");
  for (int s = 0; s < mix->size(); ++s) {
    const auto& src = mix->source(s);
    const int stride = src.pairs.stride();
    const std::string fps = src.fps > 0 ? fmt::format("{:g}", src.fps) : "mixed";
    const std::string st = src.fps > 0 ? fmt::format("{} ({:.2f} s)", stride, stride / src.fps) : std::to_string(stride);
    std::printf("  %-3d %-*s %7.1f%% %7.1f%% %9zu %7s %11s %10llu\n", s, w, src.name.c_str(), 100 * src.share,
                100.0 * double(drawn[size_t(s)]) / double(N), src.store->episodes().size(), fps.c_str(), st.c_str(),
                (unsigned long long)src.pairs.size());
  }
  std::printf("  (drawn: share of the first %llu stream positions at train.seed = %llu)\n", (unsigned long long)N,
              (unsigned long long)cfg.train().seed());
}
void InspectDataset(const std::string& dataset) {
  {
    namespace fs = std::filesystem;
    const auto path = &dataset;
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
    if (!eps.empty() && !eps[0].attributes.empty()) {
      std::printf("  first episode's source metadata\n");
      for (const auto& [k, v] : eps[0].attributes)
        std::printf("    %-12s %s\n", k.c_str(), v.size() > 100 ? (v.substr(0, 100) + "...").c_str() : v.c_str());
    }
  }
}

}  // namespace

void AddInspect(CLI::App* app) {
  auto* cmd = app->add_subcommand("inspect", "print what a dataset, a training mixture or a training run holds");
  auto path = std::make_shared<std::string>();
  auto args = std::make_shared<ConfigArgs>();
  args->Add(cmd, false);
  cmd->add_option("path", *path, "dataset directory, episode file, or run directory (or --config: its data)");
  cmd->callback([=] {
    namespace fs = std::filesystem;
    if (path->empty()) {
      GDLAM_CHECK(!args->path.empty(), "gdlam inspect needs a path or --config (whose data.sources or data.path it shows)");
      const pb::Config cfg = args->Load();
      if (cfg.data().sources_size() == 0) return InspectDataset(cfg.data().path());
      return InspectMixture(cfg);
    }
    InspectDataset(*path);
  });
}

}  // namespace gdlam::apps
