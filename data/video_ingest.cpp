#include "data/video_ingest.h"

#include <opencv2/imgcodecs.hpp>  // cv::imread
#include <opencv2/imgproc.hpp>    // cv::resize, cv::cvtColor
#include <opencv2/videoio.hpp>    // cv::VideoCapture

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <cstdlib>
#include <cstring>
#include <optional>
#include <sstream>

#include "common/error.h"         // GDLAM_CHECK, UserError
#include "common/npy.h"           // ReadNpy
#include "data/ingest_sink.h"     // IngestSink

namespace gdlam::data {

namespace fs = std::filesystem;

namespace {

bool IsImage(const fs::path& p) {
  std::string e = p.extension().string();
  std::transform(e.begin(), e.end(), e.begin(), ::tolower);
  return e == ".png" || e == ".jpg" || e == ".jpeg" || e == ".bmp" || e == ".tif" || e == ".tiff" || e == ".webp";
}

bool IsVideo(const fs::path& p) {
  std::string e = p.extension().string();
  std::transform(e.begin(), e.end(), e.begin(), ::tolower);
  return e == ".mp4" || e == ".avi" || e == ".mkv" || e == ".mov" || e == ".webm" || e == ".m4v" || e == ".mpg" ||
         e == ".mpeg";
}

std::vector<fs::path> ImagesIn(const fs::path& dir) {
  std::vector<fs::path> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec))
    if (e.is_regular_file() && IsImage(e.path())) out.push_back(e.path());
  std::sort(out.begin(), out.end());
  return out;
}

struct Source {
  std::string path;
  bool is_folder = false;
  std::string action_file;  // empty = none
};

std::optional<std::string> Sidecar(const Source& s) {
  const fs::path p(s.path);
  const std::vector<fs::path> candidates =
      s.is_folder ? std::vector<fs::path>{p / "actions.csv", p / "actions.npy"}
                  : std::vector<fs::path>{p.parent_path() / (p.stem().string() + ".actions.csv"),
                                          p.parent_path() / (p.stem().string() + ".actions.npy")};
  for (const auto& c : candidates)
    if (fs::exists(c)) return c.string();
  return std::nullopt;
}

std::vector<Source> ExpandInputs(const std::vector<std::string>& inputs, IngestReport* report, bool strict) {
  std::vector<Source> out;
  auto skip = [&](const std::string& msg) {
    if (strict) throw UserError(msg);
    report->warnings.push_back(msg);
    spdlog::warn("{}", msg);
    ++report->sources;
    ++report->sources_skipped;
    ++report->skipped["missing input"];
  };
  for (const auto& in : inputs) {
    std::error_code ec;
    const fs::path p(in);
    if (!fs::exists(p, ec)) {
      skip(fmt::format("{}: no such file or directory", in));
      continue;
    }
    if (fs::is_directory(p, ec)) {
      if (!ImagesIn(p).empty()) {
        out.push_back({p.string(), true, ""});
        continue;
      }
      // A folder of videos and image folders, one level deep.
      std::vector<fs::path> entries;
      for (const auto& e : fs::directory_iterator(p, ec)) entries.push_back(e.path());
      std::sort(entries.begin(), entries.end());
      size_t before = out.size();
      for (const auto& e : entries) {
        if (fs::is_directory(e, ec) && !ImagesIn(e).empty()) out.push_back({e.string(), true, ""});
        else if (fs::is_regular_file(e, ec) && IsVideo(e)) out.push_back({e.string(), false, ""});
      }
      if (out.size() == before) skip(fmt::format("{}: folder holds no images, videos or image folders", in));
      continue;
    }
    out.push_back({p.string(), false, ""});
  }
  for (auto& s : out) s.action_file = Sidecar(s).value_or("");
  return out;
}

}  // namespace

bool DecodeVideo(const std::string& path, const std::function<void(double fps)>& on_open, const FrameSink& out,
                 int64_t* decoded, int64_t* failed, std::vector<std::string>* notes) {
  cv::VideoCapture cap;
  try {
    if (!cap.open(path, cv::CAP_FFMPEG)) return false;
  } catch (const cv::Exception&) {
    return false;
  }
  const double fps = cap.get(cv::CAP_PROP_FPS);
  on_open(fps);
  const int64_t announced = int64_t(cap.get(cv::CAP_PROP_FRAME_COUNT));
  int64_t index = 0, consecutive_fail = 0;
  cv::Mat frame;
  while (!out.stop(index)) {
    bool ok = false;
    try {
      ok = cap.read(frame) && !frame.empty();
    } catch (const cv::Exception&) {
      ok = false;
    }
    if (ok) {
      // Containers with timestamps (mp4, mkv) reveal frames the demuxer dropped without an error:
      // number each frame by its timestamp. AVI timestamps count packets, so a cut there shows
      // only as fewer frames than announced (reported below).
      const double msec = cap.get(cv::CAP_PROP_POS_MSEC);
      if (fps > 0 && msec > 0) {
        const int64_t by_time = std::llround(msec * fps / 1000.0);
        if (by_time > index) {
          *failed += by_time - index;
          notes->push_back(fmt::format("{}: frames {}..{} are missing; episode split there", path, index, by_time - 1));
          consecutive_fail = 1;  // forces the split below
          index = by_time;
          if (out.stop(index)) break;
        }
      }
      if (consecutive_fail > 0) out.gap();  // a gap: split rather than stitch
      out.frame(index, frame);
      ++*decoded;
      consecutive_fail = 0;
      ++index;
      continue;
    }
    // A failed read past the announced end (or with no count) is the end of the stream.
    if (announced <= 0 || index >= announced - 1) break;
    ++*failed;
    ++index;
    if (++consecutive_fail >= 32) {
      // The decoder gave up: the rest of the file is missing or unreadable.
      *failed += std::max<int64_t>(0, announced - index);
      notes->push_back(fmt::format("{}: decoding stopped at frame {} of {} announced (file truncated or damaged)", path,
                                   index - consecutive_fail, announced));
      break;
    }
  }
  if (*decoded > 0 && announced > 0 && *decoded < announced && notes->empty() && !out.stop(index))
    notes->push_back(fmt::format("{}: decoded {} of {} announced frames; if frames are missing inside the file, an action "
                                 "file for it may be out of step after them", path, *decoded, announced));
  return true;
}

namespace {

void DecodeFolder(const std::string& dir, const FrameSink& out, int64_t* decoded, int64_t* failed,
                  std::vector<std::string>* notes) {
  const auto images = ImagesIn(dir);
  for (size_t i = 0; i < images.size() && !out.stop(int64_t(i)); ++i) {
    cv::Mat img;
    try {
      img = cv::imread(images[i].string(), cv::IMREAD_COLOR);
    } catch (const cv::Exception&) {
    }
    if (img.empty()) {
      ++*failed;
      notes->push_back(fmt::format("{}: cannot decode image, episode split here", images[i].string()));
      out.gap();
      continue;
    }
    out.frame(int64_t(i), img);
    ++*decoded;
  }
}

// Frames a source announces before decoding (video frame count, images in a folder); -1 unknown.
int64_t AnnouncedFrames(const Source& src) {
  if (src.is_folder) return int64_t(ImagesIn(src.path).size());
  cv::VideoCapture cap;
  try {
    if (!cap.open(src.path, cv::CAP_FFMPEG)) return -1;
  } catch (const cv::Exception&) {
    return -1;
  }
  const double n = cap.get(cv::CAP_PROP_FRAME_COUNT);
  return n > 0 ? int64_t(n) : -1;
}

}  // namespace

std::vector<float> ReadActionFile(const std::string& path, int64_t* rows, int* cols) {
  if (fs::path(path).extension() == ".npy") {
    NpyArray a = ReadNpy(path);
    GDLAM_CHECK(a.shape.size() == 2 && a.shape[1] > 0, "{}: expected a 2-D array [frames, action_dim]", path);
    *rows = a.shape[0];
    *cols = int(a.shape[1]);
    for (size_t i = 0; i < a.data.size(); ++i)
      GDLAM_CHECK(std::isfinite(a.data[i]), "{}: non-finite value at row {}, column {}", path, i / size_t(*cols),
                  i % size_t(*cols));
    return std::move(a.data);
  }
  std::ifstream in(path);
  GDLAM_CHECK(in.good(), "{}: cannot open action file", path);
  std::vector<float> out;
  std::string line;
  int64_t r = 0, line_no = 0;
  *cols = -1;
  while (std::getline(in, line)) {
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.find_first_not_of(" \t") == std::string::npos) continue;
    std::vector<float> vals;
    std::stringstream ss(line);
    std::string cell;
    bool numeric = true;
    while (std::getline(ss, cell, ',')) {
      try {
        size_t used = 0;
        const float v = std::stof(cell, &used);
        if (cell.find_first_not_of(" \t", used) != std::string::npos) numeric = false;
        vals.push_back(v);
      } catch (const std::exception&) {
        numeric = false;
      }
    }
    if (!numeric) {
      GDLAM_CHECK(r == 0 && line_no == 1, "{}:{}: not a row of numbers", path, line_no);
      continue;  // header
    }
    if (*cols < 0) *cols = int(vals.size());
    GDLAM_CHECK(int(vals.size()) == *cols, "{}:{}: {} columns, the first row has {}", path, line_no, vals.size(), *cols);
    for (float v : vals) GDLAM_CHECK(std::isfinite(v), "{}:{}: non-finite value", path, line_no);
    out.insert(out.end(), vals.begin(), vals.end());
    ++r;
  }
  GDLAM_CHECK(r > 0, "{}: holds no action rows", path);
  *rows = r;
  return out;
}

IngestReport Ingest(const std::vector<std::string>& inputs, const std::string& out_dir, const pb::Config& cfg,
                    const IngestOptions& options) {
  // FFmpeg's own messages ("moov atom not found") would interleave with ours; we report every
  // failure by file name instead. A user's setting of the variable wins.
  ::setenv("OPENCV_FFMPEG_LOGLEVEL", "-8", 0);
  const auto start = std::chrono::steady_clock::now();
  IngestReport report;
  const auto sources = ExpandInputs(inputs, &report, options.strict);
  IngestSink sink(out_dir, cfg, options, &report);
  // Decided before decoding, so the outcome does not depend on the order of the inputs: the
  // dataset has actions when any source has an action file.
  const bool with_actions = std::any_of(sources.begin(), sources.end(), [](const Source& s) { return !s.action_file.empty(); });
  for (const auto& src : sources) {
    ++report.sources;
    std::vector<std::string> notes;
    int64_t decoded = 0, failed = 0;
    auto skip = [&](const std::string& reason, const std::string& msg) {
      ++report.sources_skipped;
      sink.Problem(reason, msg);
    };
    if (with_actions && src.action_file.empty()) {
      skip("no action file", fmt::format("{}: has no action file while other inputs have one; skipped (ingest "
                                         "action-free videos into another dataset)", src.path));
      continue;
    }
    // Actions are read and checked before any frame is decoded.
    std::vector<float> actions;
    int64_t rows = 0;
    int cols = 0;
    if (!src.action_file.empty()) {
      try {
        actions = ReadActionFile(src.action_file, &rows, &cols);
        const int64_t announced = AnnouncedFrames(src);
        GDLAM_CHECK(announced < 0 || rows >= announced,
                    "{}: {} action rows, but {} announces {} frames (one row per frame expected)", src.action_file, rows,
                    src.path, announced);
      } catch (const UserError& e) {
        skip("bad actions", std::string(e.what()) + "; skipped");
        continue;
      }
    }
    const int adim = src.action_file.empty() ? 0 : cols;
    bool began = false, ran_out = false;
    const FrameSink out{
        [&](int64_t index, const cv::Mat& bgr) {
          if (adim > 0 && index >= rows) {  // a frame past the last action row: it and the rest are dropped
            ran_out = true;
            sink.Problem("actions ran out", fmt::format("{}: {} action rows, but {} has more frames; frames from {} on "
                                                        "are dropped", src.action_file, rows, src.path, index));
            return;
          }
          sink.Frame(index, bgr, false, adim > 0 ? actions.data() + size_t(index) * size_t(adim) : nullptr);
        },
        [&] { sink.Gap(); },
        [&](int64_t) { return !began || ran_out; }};
    auto begin = [&](double fps) { began = sink.Begin(src.path, adim, fps); };
    if (src.is_folder) {
      begin(0);
      if (began) DecodeFolder(src.path, out, &decoded, &failed, &notes);
    } else if (!DecodeVideo(src.path, begin, out, &decoded, &failed, &notes)) {
      skip("not a video", fmt::format("{}: cannot be opened as a video (empty, not a video, or an unsupported codec); "
                                      "skipped", src.path));
      continue;
    }
    if (!began) {
      ++report.sources_skipped;
      continue;
    }
    sink.End();
    for (const auto& n : notes) sink.Problem("decode problem", n);
    report.failed_frames += failed;
    if (decoded == 0) skip("nothing decoded", fmt::format("{}: no frame could be decoded; skipped", src.path));
  }
  sink.Commit();
  report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

}  // namespace gdlam::data
