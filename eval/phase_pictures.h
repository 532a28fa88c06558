// The pictures phase of `gdlam eval`: the spatial gates of the first held-out pairs (and over the
// run's checkpoints when a run directory is evaluated), and the probe's ID against OOD.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "data/episode_store.h"     // EpisodeStore
#include "eval/checkpoint_model.h"  // LoadedModel
#include "eval/phase_common.h"      // json
#include "eval/pictures.h"          // GateCell

namespace gdlam::eval {

/// The first eval.gate_frames pairs of `pairs`: their frames and gate maps.
struct GateFrames {
  std::vector<uint64_t> pairs;
  std::vector<GateCell> frames;                 // [frame], gate empty
  std::vector<std::vector<float>> gates;        // [frame][N * P]
};
GateFrames CaptureGateFrames(LoadedModel& m, const data::EpisodeStore& store, const std::vector<uint64_t>& pairs,
                             const pb::EvalConfig& e);

/// gates.png (rows groups, columns frames) and, when `checkpoint` is a run directory, gates over
/// training (the run's good checkpoints up to the evaluated one, at most 8).
void GatePictures(const GateFrames& g, LoadedModel& m, const data::EpisodeStore& store, const std::string& checkpoint,
                  const std::string& weights, const std::string& out);

/// probe_id_ood.png from the information section, when it has an OOD probe.
void ProbePicture(const json& info, const std::string& out, const std::string& name);

}  // namespace gdlam::eval
