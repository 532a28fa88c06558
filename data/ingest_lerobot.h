// LeRobot v2 dataset folders (issue 12) into the episode store:
//   meta/info.json        fps, chunks_size, video_path template, features (camera keys: dtype "video")
//   meta/episodes.jsonl   one line per episode: episode_index, length, tasks
//   videos/chunk-000/<camera>/episode_000000.mp4   frames 0 .. length-1 of each episode
// Debian has no Parquet reader, so the actions (data/chunk-*/episode_*.parquet) come from files
// the user exports, one per episode: <actions-dir>/episode_000000.npy (or .csv), [length, A]. With
// no actions folder the dataset is ingested without actions.
#pragma once

#include <string>
#include <vector>

#include "data/ingest_sink.h"  // IngestOptions, IngestReport
#include "proto/config.pb.h"   // pb::Config

namespace gdlam::data {

struct LerobotOptions {
  std::string camera;       // video key; empty = the first video feature of info.json (printed)
  std::string actions_dir;  // empty = <dataset>/actions
};

IngestReport IngestLerobot(const std::vector<std::string>& roots, const std::string& out_dir, const pb::Config& cfg,
                           const LerobotOptions& format, const IngestOptions& options);

/// An episode as the layout writer takes it: BGR frames of one camera, actions [T, A] (A = 0: none).
struct LerobotEpisode {
  std::vector<std::vector<uint8_t>> frames;  // [T] height x width x 3 BGR
  int action_dim = 0;
  std::vector<float> actions;
  std::string task;
};

/// Writes a dataset folder in LeRobot v2's layout (what the tests and bench/ read back): the
/// videos with OpenCV's `fourcc` in .mp4 files, meta/info.json, meta/episodes.jsonl, and the
/// actions as actions/episode_*.npy (the export the reader expects).
void WriteLerobot(const std::string& root, const std::vector<LerobotEpisode>& episodes, const std::string& camera,
                  int height, int width, double fps, const std::string& fourcc = "mp4v");

}  // namespace gdlam::data
