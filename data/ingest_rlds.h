// RLDS / TFDS TFRecord datasets (issue 12), as Bridge V2 and the Open X-Embodiment datasets ship
// them, read natively with no TensorFlow:
//   <dir>/dataset_info.json                         name, splits and their shard lengths
//   <dir>/features.json                             the feature tree (steps/observation/..., steps/action)
//   <dir>/<name>-<split>.tfrecord-00000-of-00032    TFRecord shards, one tf.train.Example per episode
// An episode's per-step features are flattened lists: encoded JPEG/PNG bytes, one per step, for
// an image; T x A floats for the action. Damage (a bad CRC, a truncated shard, a missing key, an
// undecodable image) is named by shard and record and skipped, or fails when strict.
#pragma once

#include <string>
#include <vector>

#include "data/ingest_sink.h"  // IngestOptions, IngestReport
#include "proto/config.pb.h"   // pb::Config

namespace gdlam::data {

struct RldsOptions {
  std::string image_key;   // "steps/observation/image_0"; empty = the first image feature (printed)
  std::string action_key;  // empty = "steps/action" when it is a numeric tensor, else none
  std::string split = "train";
  double fps = 0;          // TFDS records none; 0 = data.default_fps
};

IngestReport IngestRlds(const std::vector<std::string>& dirs, const std::string& out_dir, const pb::Config& cfg,
                        const RldsOptions& format, const IngestOptions& options);

/// An episode as the layout writer takes it: encoded images (one per step) and actions [T, A].
struct RldsEpisode {
  std::vector<std::string> images;  // JPEG or PNG bytes
  int action_dim = 0;
  std::vector<float> actions;
  std::string file_path;            // episode_metadata/file_path
};

/// Writes a dataset directory in TFDS's layout (what the tests and bench/ read back): one image
/// feature steps/observation/<image_key> of `encoding` ("jpeg" or "png") and height x width,
/// steps/action [A] float32, steps/is_first, and the episodes spread over `shards` shards.
void WriteRlds(const std::string& dir, const std::string& name, const std::vector<RldsEpisode>& episodes, int shards,
               const std::string& image_key, const std::string& encoding, int height, int width);

}  // namespace gdlam::data
