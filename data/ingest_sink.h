// What every ingest format hands its frames to (issue 12): letterboxing to data.image_size,
// episodes cut at a gap or at the length limit, the stride check, the dataset writer, and the
// report. Problems are named by the reader (file, record or demo) and either skipped and counted
// by reason, or thrown when strict. Episodes are compressed and written on a background thread
// while the reader fills the next one, so memory is two episodes at most.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <exception>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <opencv2/core.hpp>   // cv::Mat

#include "data/dataset_writer.h"  // DatasetWriter
#include "data/episode_store.h"   // Episode
#include "proto/config.pb.h"      // pb::Config

namespace gdlam::data {

struct IngestOptions {
  bool strict = false;                 // fail the run on the first bad source
  int64_t max_episode_frames = 2000;   // longer runs are cut into episodes of this length
};

struct IngestReport {
  int sources = 0, sources_skipped = 0;  // files (videos, HDF5 files, shards) and those unreadable
  int64_t items = 0, items_skipped = 0;  // demos, records or episodes inside them
  int64_t episodes = 0, frames = 0, failed_frames = 0, short_pieces = 0;
  int files = 0;
  double seconds = 0;
  double letterbox_s = 0;                  // of which: letterboxing frames
  double write_s = 0;                      // compressing and writing, on a thread beside the reading
  std::map<std::string, int64_t> skipped;  // reason ("bad CRC", "missing key") -> count
  std::vector<std::string> warnings;       // one line per problem, naming the source
};

/// One printed summary line per fact: episodes, frames and rate; what was skipped and why.
std::string Summary(const IngestReport& r, const std::string& out_dir, int image_size);

class IngestSink {
 public:
  IngestSink(const std::string& out_dir, const pb::Config& cfg, const IngestOptions& options, IngestReport* report);
  ~IngestSink();
  IngestSink(const IngestSink&) = delete;
  IngestSink& operator=(const IngestSink&) = delete;

  /// A problem with `reason` (a short category) described by `message` (naming file and record):
  /// thrown as UserError when strict, else logged, kept in the report and counted.
  void Problem(const std::string& reason, const std::string& message);

  /// Starts an episode of a source. `name` goes into Episode::source with the frame range;
  /// action_dim 0 = no actions. Every episode of a dataset has the same action_dim.
  /// False (and a Problem) when its action_dim differs from the dataset's: skip the episode.
  /// `expected_frames` (when the reader knows it) sizes the episode's buffer once.
  bool Begin(const std::string& name, int action_dim, double fps,
             std::vector<std::pair<std::string, std::string>> attributes = {}, int64_t expected_frames = 0);
  /// Frame `index` of the source episode: an 8-bit image of any size (RGB when `rgb`, else BGR,
  /// as OpenCV decodes), and its action row (action_dim floats, or nullptr without actions).
  void Frame(int64_t index, const cv::Mat& image, bool rgb, const float* action);
  /// Frames are missing here (an undecodable image): the episode is split rather than stitched.
  void Gap();
  /// Ends the episode begun last. Returns the number of episodes it gave.
  int64_t End();

  /// Writes the last file and moves the dataset into place (UserError when nothing was written).
  void Commit();

 private:
  void Flush();
  void Reserve();              // cur_'s buffers for reserve_ frames
  void Hand(Episode episode);  // to the writer thread, once it is idle
  void WaitIdle(std::unique_lock<std::mutex>* lock);
  void WriteLoop();
  std::string out_dir_;
  int size_, stride_;
  IngestOptions options_;
  IngestReport* report_;
  double default_fps_;
  DatasetWriter writer_;
  Episode cur_;
  std::string name_;
  int64_t first_ = 0, given_ = 0, reserve_ = 0;
  int action_dim_ = -1;        // of the dataset, once one episode is written
  std::string action_dim_from_;
  // The writer thread and its one episode in flight.
  std::mutex mu_;
  std::condition_variable cv_;
  std::unique_ptr<Episode> pending_;
  bool busy_ = false, stop_ = false;
  double write_s_ = 0;
  std::exception_ptr error_;
  std::thread thread_;
};

/// Letterboxes an 8-bit image (1, 3 or 4 channels; RGB order when `rgb`) into a size x size RGB
/// square: scaled to fit, aspect kept, padded black.
cv::Mat LetterboxToRgb(const cv::Mat& image, int size, bool rgb);

/// "demo_10" after "demo_9": names compared by their runs of digits as numbers.
bool NaturalLess(const std::string& a, const std::string& b);

}  // namespace gdlam::data
