// robomimic and LIBERO HDF5 files (issue 12) into the episode store, actions kept.
//
// Layout read (robomimic's names):
//   data                      attributes: total (frames), env_args (JSON text), ...
//   data/demo_<k>             attribute num_samples; demos in numeric order (demo_10 after demo_9)
//   data/demo_<k>/obs/<cam>   uint8 [T, H, W, 3] RGB images (other obs keys are ignored)
//   data/demo_<k>/actions     float [T, A]
//   mask/<split>              optional list of demo names ("train", "valid", ...)
// A file, demo or key that is missing or damaged is named and skipped (or fails when strict).
#pragma once

#include <map>
#include <string>
#include <vector>

#include "data/ingest_sink.h"  // IngestOptions, IngestReport
#include "proto/config.pb.h"   // pb::Config

namespace gdlam::data {

struct RobomimicOptions {
  std::string camera;     // obs key; empty = the first camera listed in the first demo (printed)
  std::string split;      // mask/<split> names the demos to read; empty = every demo
  double fps = 0;         // the files record none; 0 = data.default_fps
  bool rotate_180 = false;  // LIBERO renders its cameras upside down
};

IngestReport IngestRobomimic(const std::vector<std::string>& files, const std::string& out_dir, const pb::Config& cfg,
                             const RobomimicOptions& format, const IngestOptions& options);

/// A demo as the layout writer takes it: frames [T, H, W, 3] RGB per camera, actions [T, A].
struct RobomimicDemo {
  std::string name;  // "demo_3"
  int64_t num_frames = 0;
  int height = 0, width = 0, action_dim = 0;
  std::map<std::string, std::vector<uint8_t>> cameras;  // obs key -> frames
  std::vector<double> actions;
};

/// Writes a file in robomimic's layout (what the tests and bench/ read back): data attributes
/// total and env_args, a low-dimensional obs key beside the cameras, and the masks given.
void WriteRobomimic(const std::string& path, const std::vector<RobomimicDemo>& demos, const std::string& env_args,
                    const std::map<std::string, std::vector<std::string>>& masks);

}  // namespace gdlam::data
