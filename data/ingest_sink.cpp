#include "data/ingest_sink.h"

#include <hdf5.h>                // H5is_library_threadsafe
#include <opencv2/imgproc.hpp>  // cv::resize, cv::cvtColor

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <cstring>

#include "common/error.h"  // GDLAM_CHECK, UserError

namespace gdlam::data {

cv::Mat LetterboxToRgb(const cv::Mat& image, int size, bool rgb) {
  cv::Mat src = image;
  if (src.depth() != CV_8U) src.convertTo(src, CV_8U, src.depth() == CV_16U ? 1.0 / 257 : 1.0);
  if (src.channels() == 1) cv::cvtColor(src, src, rgb ? cv::COLOR_GRAY2RGB : cv::COLOR_GRAY2BGR);
  if (src.channels() == 4) cv::cvtColor(src, src, rgb ? cv::COLOR_RGBA2RGB : cv::COLOR_BGRA2BGR);
  cv::Mat out;
  if (src.cols == size && src.rows == size) {
    out = src.clone();  // the common case of robot datasets stored at the training resolution
  } else {
    const double s = double(size) / std::max(src.cols, src.rows);
    const int w = std::max(1, int(std::lround(src.cols * s))), h = std::max(1, int(std::lround(src.rows * s)));
    cv::Mat resized;
    cv::resize(src, resized, cv::Size(w, h), 0, 0, s < 1 ? cv::INTER_AREA : cv::INTER_LINEAR);
    out = cv::Mat(size, size, CV_8UC3, cv::Scalar(0, 0, 0));
    resized.copyTo(out(cv::Rect((size - w) / 2, (size - h) / 2, w, h)));
  }
  if (!rgb) cv::cvtColor(out, out, cv::COLOR_BGR2RGB);
  return out;
}

bool NaturalLess(const std::string& a, const std::string& b) {
  size_t i = 0, j = 0;
  while (i < a.size() && j < b.size()) {
    if (std::isdigit(static_cast<unsigned char>(a[i])) && std::isdigit(static_cast<unsigned char>(b[j]))) {
      size_t i2 = i, j2 = j;
      while (i2 < a.size() && std::isdigit(static_cast<unsigned char>(a[i2]))) ++i2;
      while (j2 < b.size() && std::isdigit(static_cast<unsigned char>(b[j2]))) ++j2;
      // Compare the numbers without overflow: strip leading zeros, then by length, then digits.
      size_t ia = i, jb = j;
      while (ia + 1 < i2 && a[ia] == '0') ++ia;
      while (jb + 1 < j2 && b[jb] == '0') ++jb;
      const std::string na = a.substr(ia, i2 - ia), nb = b.substr(jb, j2 - jb);
      if (na.size() != nb.size()) return na.size() < nb.size();
      if (na != nb) return na < nb;
      i = i2;
      j = j2;
      continue;
    }
    if (a[i] != b[j]) return a[i] < b[j];
    ++i;
    ++j;
  }
  return a.size() - i < b.size() - j;
}

std::string Summary(const IngestReport& r, const std::string& out_dir, int image_size) {
  std::string s = fmt::format("ingest: {} episodes, {} frames ({}x{}) from {} of {} source file(s) in {} file(s) to {}",
                              r.episodes, r.frames, image_size, image_size, r.sources - r.sources_skipped, r.sources,
                              r.files, out_dir);
  if (r.seconds > 0) s += fmt::format(": {:.0f} frames/s", r.frames / r.seconds);
  if (r.items > 0) s += fmt::format("\ningest: {} of {} demo(s)/record(s) read", r.items - r.items_skipped, r.items);
  if (r.sources_skipped || r.items_skipped || r.failed_frames || r.short_pieces) {
    s += fmt::format("\ningest: skipped {} source file(s), {} demo(s)/record(s); {} frame(s) failed to decode; {} piece(s) "
                     "too short", r.sources_skipped, r.items_skipped, r.failed_frames, r.short_pieces);
    for (const auto& [why, n] : r.skipped) s += fmt::format("\n  {:>6}  {}", n, why);
    s += "\ningest: see the warnings above for each one";
  }
  return s;
}

IngestSink::IngestSink(const std::string& out_dir, const pb::Config& cfg, const IngestOptions& options,
                       IngestReport* report)
    : out_dir_(out_dir),
      size_(cfg.data().image_size()),
      stride_(cfg.data().stride()),
      options_(options),
      report_(report),
      default_fps_(cfg.data().default_fps()),
      writer_(out_dir, cfg.data().episodes_per_file(),
              WriterOptions{cfg.data().chunk_frames(), cfg.data().compression_level()}) {
  // Writing beside the reading needs HDF5's thread-safe build (Debian's); without it, write inline.
  hbool_t safe = 0;
  if (H5is_library_threadsafe(&safe) >= 0 && safe) thread_ = std::thread([this] { WriteLoop(); });
}

IngestSink::~IngestSink() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stop_ = true;
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();  // before writer_ goes (it removes an uncommitted staging directory)
}

void IngestSink::WriteLoop() {
  std::unique_lock<std::mutex> lock(mu_);
  while (true) {
    cv_.wait(lock, [&] { return stop_ || pending_; });
    if (stop_) return;  // unwinding after an error: the staging directory goes, so does pending_
    std::unique_ptr<Episode> ep = std::move(pending_);
    lock.unlock();
    const auto t0 = std::chrono::steady_clock::now();
    std::exception_ptr error;
    try {
      writer_.Add(*ep);
    } catch (...) {
      error = std::current_exception();
    }
    ep.reset();
    lock.lock();
    write_s_ += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (error && !error_) error_ = error;
    busy_ = false;
    cv_.notify_all();
  }
}

void IngestSink::WaitIdle(std::unique_lock<std::mutex>* lock) {
  cv_.wait(*lock, [&] { return !busy_; });
  if (error_) std::rethrow_exception(error_);  // a write failed (disk full?): stop here
}

void IngestSink::Hand(Episode episode) {
  if (!thread_.joinable()) {
    const auto t0 = std::chrono::steady_clock::now();
    writer_.Add(episode);
    write_s_ += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return;
  }
  std::unique_lock<std::mutex> lock(mu_);
  WaitIdle(&lock);
  pending_ = std::make_unique<Episode>(std::move(episode));
  busy_ = true;
  cv_.notify_all();
}

void IngestSink::Problem(const std::string& reason, const std::string& message) {
  if (options_.strict) throw UserError(message);
  spdlog::warn("{}", message);
  report_->warnings.push_back(message);
  ++report_->skipped[reason];
}

bool IngestSink::Begin(const std::string& name, int action_dim, double fps,
                       std::vector<std::pair<std::string, std::string>> attributes, int64_t expected_frames) {
  GDLAM_ASSERT(name_.empty(), "IngestSink::Begin({}) inside {}", name, name_);
  if (action_dim_ >= 0 && action_dim != action_dim_) {  // fixed by the first episode written
    Problem("action dimension differs",
            fmt::format("{}: {} action columns, but {} has {} (one dataset holds one action space); skipped", name,
                        action_dim, action_dim_from_, action_dim_));
    return false;
  }
  name_ = name;
  given_ = 0;
  cur_ = Episode();
  cur_.height = cur_.width = size_;
  cur_.action_dim = action_dim;
  cur_.fps = fps > 0 && std::isfinite(fps) ? fps : default_fps_;
  cur_.split = "ingest";
  cur_.attributes = std::move(attributes);
  reserve_ = std::max<int64_t>(0, std::min(expected_frames, options_.max_episode_frames));
  Reserve();
  return true;
}

void IngestSink::Reserve() {
  if (reserve_ == 0) return;
  cur_.frames.reserve(size_t(reserve_) * size_t(size_) * size_t(size_) * 3);
  cur_.actions.reserve(size_t(reserve_) * size_t(std::max(cur_.action_dim, 0)));
}

void IngestSink::Frame(int64_t index, const cv::Mat& image, bool rgb, const float* action) {
  GDLAM_ASSERT(!name_.empty(), "IngestSink::Frame outside an episode");
  if (cur_.num_frames > 0 && index != first_ + cur_.num_frames) Flush();  // frames skipped: a gap
  if (cur_.num_frames == 0) first_ = index;
  const auto t0 = std::chrono::steady_clock::now();
  const cv::Mat rgb_image = LetterboxToRgb(image, size_, rgb);
  const size_t plane = size_t(size_) * size_t(size_) * 3;
  GDLAM_ASSERT(rgb_image.isContinuous() && rgb_image.total() * rgb_image.elemSize() == plane, "letterbox size");
  cur_.frames.insert(cur_.frames.end(), rgb_image.data, rgb_image.data + plane);
  if (cur_.action_dim > 0) cur_.actions.insert(cur_.actions.end(), action, action + cur_.action_dim);
  report_->letterbox_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  ++cur_.num_frames;
  if (cur_.num_frames >= options_.max_episode_frames) Flush();
}

void IngestSink::Gap() { Flush(); }

int64_t IngestSink::End() {
  Flush();
  name_.clear();
  return given_;
}

void IngestSink::Flush() {
  const int64_t n = cur_.num_frames;
  if (n == 0) return;
  if (n <= stride_) {
    ++report_->short_pieces;
    const auto msg = fmt::format("{}: frames {}..{} ({} frames) are fewer than data.stride + 1 = {}; skipped", name_,
                                 first_, first_ + n - 1, n, stride_ + 1);
    report_->warnings.push_back(msg);
    spdlog::info("{}", msg);
  } else {
    cur_.source = fmt::format("{} frames {}..{}", name_, first_, first_ + n - 1);
    if (action_dim_ < 0) {
      action_dim_ = cur_.action_dim;
      action_dim_from_ = name_;
    }
    Episode next;  // the same metadata, a fresh buffer: cur_'s goes to the writer thread
    next.height = cur_.height;
    next.width = cur_.width;
    next.action_dim = cur_.action_dim;
    next.fps = cur_.fps;
    next.split = cur_.split;
    next.attributes = cur_.attributes;
    Hand(std::move(cur_));
    cur_ = std::move(next);
    Reserve();
    ++report_->episodes;
    report_->frames += n;
    ++given_;
    return;
  }
  cur_.frames.clear();
  cur_.actions.clear();
  cur_.num_frames = 0;
}

void IngestSink::Commit() {
  GDLAM_CHECK(report_->episodes > 0, "{}: nothing to write: no input gave an episode with more than data.stride = {} frames",
              out_dir_, stride_);
  {
    std::unique_lock<std::mutex> lock(mu_);
    WaitIdle(&lock);
    report_->write_s = write_s_;
  }
  report_->files = writer_.Commit();
}

}  // namespace gdlam::data
