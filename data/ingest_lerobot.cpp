#include "data/ingest_lerobot.h"

#include <opencv2/videoio.hpp>  // cv::VideoWriter

#include <fmt/args.h>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include "common/error.h"        // GDLAM_CHECK, UserError
#include "common/npy.h"          // WriteNpy
#include "common/progress.h"     // Progress
#include "data/video_ingest.h"   // DecodeVideo, ReadActionFile

namespace gdlam::data {

namespace fs = std::filesystem;
using json = nlohmann::ordered_json;  // keeps the file's order: "the first camera listed"

namespace {

struct EpisodeLine {
  int64_t index = 0, length = 0;
  std::string tasks;
};

class DatasetReader {
 public:
  DatasetReader(const fs::path& root, const LerobotOptions& format, IngestSink* sink, IngestReport* report)
      : root_(root), sink_(sink), report_(report) {
    const fs::path info_path = root / "meta" / "info.json";
    std::ifstream in(info_path);
    GDLAM_CHECK(in.good(), "{}: cannot open (a LeRobot v2 dataset folder holds meta/info.json)", info_path.string());
    json info;
    try {
      info = json::parse(in);
      fps_ = info.at("fps").get<double>();
      chunks_size_ = info.value("chunks_size", int64_t(1000));
      GDLAM_CHECK(chunks_size_ > 0, "{}: chunks_size = {}, expected a positive number", info_path.string(), chunks_size_);
      video_path_ = info.at("video_path").get<std::string>();
      const std::string version = info.value("codebase_version", "");
      GDLAM_CHECK(version.rfind("v2", 0) == 0, "{}: codebase_version '{}'; this reader reads LeRobot v2.x (v3 packs "
                  "many episodes per file)", info_path.string(), version);
      camera_ = format.camera;
      std::string all;
      bool found = false;
      for (auto it = info.at("features").begin(); it != info.at("features").end(); ++it)
        if (it.value().value("dtype", "") == "video") {
          if (camera_.empty()) camera_ = it.key();
          found = found || it.key() == camera_;
          all += (all.empty() ? "" : ", ") + it.key();
        }
      GDLAM_CHECK(!all.empty(), "{}: no feature of dtype 'video'", info_path.string());
      GDLAM_CHECK(found, "{}: no video feature '{}' (cameras: {})", info_path.string(), camera_, all);
      spdlog::info("lerobot {}: reading camera '{}' (cameras: {}; --camera chooses)", root.string(), camera_, all);
    } catch (const json::exception& e) {
      throw UserError(fmt::format("{}: {}", info_path.string(), e.what()));
    }
    VideoPath(0);  // a template that does not format fails here, for the whole dataset
    actions_dir_ = format.actions_dir.empty() ? root / "actions" : fs::path(format.actions_dir);
    with_actions_ = fs::is_directory(actions_dir_);
    if (!with_actions_)
      spdlog::info("lerobot {}: no actions folder {}; ingesting without actions (export them per episode, see "
                   "gdlam ingest --help)", root.string(), actions_dir_.string());
    ReadEpisodes(root / "meta" / "episodes.jsonl");
  }

  const std::vector<EpisodeLine>& episodes() const { return episodes_; }

  void ReadEpisode(const EpisodeLine& e) {
    ++report_->items;
    const std::string video = VideoPath(e.index);
    const std::string where = fmt::format("{}: episode {}", root_.string(), e.index);
    auto skip = [&](const std::string& reason, const std::string& why) {
      ++report_->items_skipped;
      sink_->Problem(reason, fmt::format("{}: {}; skipped", where, why));
    };
    std::vector<float> actions;
    int A = 0;
    if (with_actions_) {
      const fs::path npy = actions_dir_ / fmt::format("episode_{:06d}.npy", e.index);
      const fs::path csv = actions_dir_ / fmt::format("episode_{:06d}.csv", e.index);
      if (!fs::exists(npy) && !fs::exists(csv))
        return skip("missing actions", fmt::format("no {} (or .csv)", npy.string()));
      try {
        int64_t rows = 0;
        actions = ReadActionFile(fs::exists(npy) ? npy.string() : csv.string(), &rows, &A);
        GDLAM_CHECK(rows == e.length, "{}: {} action rows for an episode of length {}", fs::exists(npy) ? npy.string() : csv.string(),
                    rows, e.length);
      } catch (const UserError& err) {
        return skip("bad actions", err.what());
      }
    }
    std::error_code ec;
    if (!fs::is_regular_file(video, ec)) return skip("missing video", video + " does not exist");
    // Frames 0 .. length-1 of the file, numbered by timestamp (DecodeVideo), so a frame the
    // decoder drops is a gap, never a shift of the frames against the action rows.
    bool began = false;
    int64_t decoded = 0, failed = 0;
    std::vector<std::string> notes;
    const FrameSink out{
        [&](int64_t t, const cv::Mat& bgr) {
          if (t < e.length) sink_->Frame(t, bgr, false, A > 0 ? actions.data() + size_t(t) * size_t(A) : nullptr);
        },
        [&] { sink_->Gap(); },
        [&](int64_t t) { return !began || t >= e.length; }};
    const bool opened = DecodeVideo(video, [&](double) {
      began = sink_->Begin(where, A, fps_, {{"dataset", root_.string()}, {"episode_index", std::to_string(e.index)},
                                            {"camera", camera_}, {"tasks", e.tasks}, {"video", video}}, e.length);
    }, out, &decoded, &failed, &notes);
    if (!opened) return skip("missing video", video + " cannot be opened as a video");
    if (!began) {
      ++report_->items_skipped;
      return;
    }
    if (decoded < e.length) {
      report_->failed_frames += e.length - decoded;
      sink_->Problem("short video", fmt::format("{}: {} decodes {} of the {} frames of meta/episodes.jsonl; the frames it "
                                                "has are kept", where, video, decoded, e.length));
    }
    sink_->End();
  }

 private:
  // meta/info.json's video_path template for an episode of the chosen camera.
  std::string VideoPath(int64_t index) const {
    try {
      fmt::dynamic_format_arg_store<fmt::format_context> args;
      args.push_back(fmt::arg("episode_chunk", index / chunks_size_));
      args.push_back(fmt::arg("video_key", camera_));
      args.push_back(fmt::arg("episode_index", index));
      return (root_ / fmt::vformat(video_path_, args)).string();
    } catch (const fmt::format_error& err) {
      throw UserError(fmt::format("{}: video_path '{}' of meta/info.json does not format: {}", root_.string(), video_path_,
                                  err.what()));
    }
  }

  void ReadEpisodes(const fs::path& path) {
    std::ifstream in(path);
    GDLAM_CHECK(in.good(), "{}: cannot open", path.string());
    std::string line;
    int64_t n = 0;
    while (std::getline(in, line)) {
      ++n;
      if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
      try {
        const json j = json::parse(line);
        EpisodeLine e;
        e.index = j.at("episode_index").get<int64_t>();
        e.length = j.at("length").get<int64_t>();
        GDLAM_CHECK(e.index >= 0 && e.length > 0, "index {} length {}", e.index, e.length);
        if (j.contains("tasks"))
          for (const auto& t : j["tasks"]) e.tasks += (e.tasks.empty() ? "" : "; ") + t.get<std::string>();
        episodes_.push_back(e);
      } catch (const std::exception& err) {
        ++report_->items;
        ++report_->items_skipped;
        sink_->Problem("bad episode line", fmt::format("{}:{}: not an episode line ({}); skipped", path.string(), n,
                                                       err.what()));
      }
    }
  }

  fs::path root_, actions_dir_;
  IngestSink* sink_;
  IngestReport* report_;
  double fps_ = 0;
  int64_t chunks_size_ = 1000;
  std::string video_path_, camera_;
  bool with_actions_ = false;
  std::vector<EpisodeLine> episodes_;
};

}  // namespace

IngestReport IngestLerobot(const std::vector<std::string>& roots, const std::string& out_dir, const pb::Config& cfg,
                           const LerobotOptions& format, const IngestOptions& options) {
  ::setenv("OPENCV_FFMPEG_LOGLEVEL", "-8", 0);  // failures are reported by file, not by FFmpeg
  const auto start = std::chrono::steady_clock::now();
  IngestReport report;
  IngestSink sink(out_dir, cfg, options, &report);
  std::vector<std::unique_ptr<DatasetReader>> readers;
  int64_t total = 0;
  for (const auto& r : roots) {
    ++report.sources;
    try {
      readers.push_back(std::make_unique<DatasetReader>(r, format, &sink, &report));
    } catch (const UserError& e) {  // its metadata are missing or damaged: the whole folder
      ++report.sources_skipped;
      sink.Problem("damaged dataset", std::string(e.what()) + "; dataset skipped");
      continue;
    }
    for (const auto& e : readers.back()->episodes()) total += e.length;
  }
  Progress progress("ingest lerobot", double(total), "frames");
  for (auto& r : readers)
    for (const auto& e : r->episodes()) {
      r->ReadEpisode(e);
      progress.Update(double(report.frames + report.failed_frames));
    }
  sink.Commit();
  report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

void WriteLerobot(const std::string& root, const std::vector<LerobotEpisode>& episodes, const std::string& camera,
                  int height, int width, double fps, const std::string& fourcc) {
  const fs::path r(root);
  fs::create_directories(r / "meta");
  const int A = episodes.empty() ? 0 : episodes[0].action_dim;
  json features = json::object();
  features[camera] = {{"dtype", "video"}, {"shape", {height, width, 3}}, {"names", {"height", "width", "channels"}}};
  features["observation.state"] = {{"dtype", "float32"}, {"shape", {7}}};
  if (A > 0) features["action"] = {{"dtype", "float32"}, {"shape", {A}}};
  int64_t total = 0;
  std::ofstream lines(r / "meta" / "episodes.jsonl");
  for (size_t e = 0; e < episodes.size(); ++e) {
    const auto& ep = episodes[e];
    const fs::path dir = r / "videos" / "chunk-000" / camera;
    fs::create_directories(dir);
    const std::string path = (dir / fmt::format("episode_{:06d}.mp4", e)).string();
    cv::VideoWriter w(path, cv::CAP_FFMPEG, cv::VideoWriter::fourcc(fourcc[0], fourcc[1], fourcc[2], fourcc[3]), fps,
                      cv::Size(width, height));
    GDLAM_CHECK(w.isOpened(), "{}: cannot write a video with fourcc {}", path, fourcc);
    for (const auto& f : ep.frames) w.write(cv::Mat(height, width, CV_8UC3, const_cast<uint8_t*>(f.data())));
    w.release();
    if (A > 0) {
      fs::create_directories(r / "actions");
      WriteNpy((r / "actions" / fmt::format("episode_{:06d}.npy", e)).string(), {int64_t(ep.frames.size()), A},
               ep.actions.data());
    }
    lines << json{{"episode_index", e}, {"tasks", {ep.task}}, {"length", ep.frames.size()}}.dump() << "\n";
    total += int64_t(ep.frames.size());
  }
  json info = {{"codebase_version", "v2.0"}, {"robot_type", "test"}, {"total_episodes", episodes.size()},
               {"total_frames", total}, {"chunks_size", 1000}, {"fps", fps},
               {"data_path", "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"},
               {"video_path", "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"},
               {"features", features}};
  std::ofstream(r / "meta" / "info.json") << info.dump(2);
}

}  // namespace gdlam::data
