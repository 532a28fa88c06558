// The synthetic tabletop world (DESIGN 6): a rendered scene whose changes come from independent
// causes, each with its own random stream, so disentanglement metrics have a ground truth.
//
// Causes and their per-step factors (row t = the change from frame t to t+1):
//   end effector   ee_dx ee_dy ee_dz (depth, seen as size) ee_droll ee_dpitch ee_dyaw
//   gripper        gripper (command, 1 = open)
//   object         object_dx object_dy: moves only while the end effector touches it; the push
//                  direction has its own stream, so it is uncorrelated with the arm's motion
//   camera/base    pan_dx pan_dy: shifts the whole scene (with fixed_regions only the table)
//   distractor     distractor_dx distractor_dy
//   appearance     light_d hue_d: slow lighting / colour drift (the "static" cause)
// The 7-D action is [ee_dx ee_dy ee_dz ee_droll ee_dpitch ee_dyaw gripper]. Masks mark the
// visible pixels of the end effector, the object, the distractor and the background.
// synth.world_version picks how the end effector is drawn (2: every action dimension and its
// sign visible); synth.fixed_regions keeps each cause in its own part of the frame.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "data/episode_store.h"  // Episode
#include "proto/config.pb.h"     // pb::SynthConfig, pb::Config

namespace gdlam::data {

enum class SynthSplit { kId, kOod };

const std::vector<std::string>& SynthFactorNames();  // [K]
const std::vector<std::string>& SynthMaskNames();    // [mask bit]
constexpr int kSynthActionDim = 7;

/// Generates episode `index`; a pure function of (cfg, image_size, split, index).
Episode GenerateSynthEpisode(const pb::SynthConfig& cfg, int image_size, SynthSplit split, int64_t index);

/// An end-effector pose: position and depth z in [0, 1] as frame fractions, angles in radians,
/// opening in [0, 1] (1 = open).
struct SynthPose {
  double x = 0.5, y = 0.5, z = 0.5, roll = 0, pitch = 0, yaw = 0, opening = 1;
};

struct SynthFrame {
  std::vector<uint8_t> rgb;   // [size, size, 3]
  std::vector<uint8_t> mask;  // [size, size], bits as in Episode::masks
};

/// Frame 0 of episode `index` with the end effector moved to `pose` (everything else as
/// generated), so a test can set one action dimension and look at what it changes.
SynthFrame RenderSynthPose(const pb::SynthConfig& cfg, int size, SynthSplit split, int64_t index, const SynthPose& pose);

/// Pixels of two same-size frames whose colour differs by more than `levels` in some channel.
int ChangedPixels(const SynthFrame& a, const SynthFrame& b, int levels);

struct SynthSummary {
  int64_t episodes = 0, frames = 0;
  int files = 0;
  double seconds = 0;  // generation + writing
};

/// Writes cfg.synth().num_episodes episodes into `out_dir` (replacing an earlier gdlam dataset
/// there as a whole, never leaving a mix or a partial file).
SynthSummary WriteSynthDataset(const pb::Config& cfg, const std::string& out_dir, SynthSplit split);

/// Writes the first `episodes` episodes back to back as a video (codec from the extension: mp4v
/// for .mp4, MJPG otherwise) and their actions as the ingest sidecar `<stem>.actions.csv`, so
/// the ingest path can be tried on a real file with known actions. Returns the frame count.
int64_t WriteSynthVideo(const pb::Config& cfg, const std::string& path, SynthSplit split, int episodes);

}  // namespace gdlam::data
