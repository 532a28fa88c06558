// Video ingest (issue 2): real videos (anything OpenCV's FFmpeg backend reads) and folders of
// images become episodes of the store, letterboxed to the configured square resolution.
//
// Per-episode actions are optional sidecar files, one row per source frame:
//   clip.mp4          -> clip.actions.csv or clip.actions.npy beside it
//   frames_dir/       -> frames_dir/actions.csv or frames_dir/actions.npy
// A source that cannot be read is reported by name and skipped (or fails the run when strict);
// frames that fail to decode split the episode at the gap; pieces with no pair are skipped.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include <opencv2/core.hpp>   // cv::Mat

#include "data/ingest_sink.h"  // IngestOptions, IngestReport
#include "proto/config.pb.h"    // pb::Config

namespace gdlam::data {

/// Ingests `inputs` into the dataset directory `out_dir` (replaced as a whole on success).
IngestReport Ingest(const std::vector<std::string>& inputs, const std::string& out_dir, const pb::Config& cfg,
                    const IngestOptions& options);

/// What a decoder hands each frame to: the source frame index and the BGR image as decoded.
/// `gap` marks frames missing before the next one; `stop(index)` returns true when no more are
/// wanted (checked before each read).
struct FrameSink {
  std::function<void(int64_t index, const cv::Mat& bgr)> frame;
  std::function<void()> gap;
  std::function<bool(int64_t index)> stop;
};

/// Decodes a video frame by frame into `out` (memory: one frame), numbering frames by their
/// timestamps where the container has them, so frames the demuxer drops show as a gap, not as
/// a shift. `on_open` gets the container's frame rate first. Problems found go to `notes`.
/// Returns false when the file is not a readable video.
bool DecodeVideo(const std::string& path, const std::function<void(double fps)>& on_open, const FrameSink& out,
                 int64_t* decoded, int64_t* failed, std::vector<std::string>* notes);

/// Reads an action table (CSV with an optional header line, or .npy [T, A]); UserError on damage.
std::vector<float> ReadActionFile(const std::string& path, int64_t* rows, int* cols);

}  // namespace gdlam::data
