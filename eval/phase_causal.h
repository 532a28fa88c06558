// The causal phase of `gdlam eval` (Appendix H, Appendix C, Table "Sensitivity"): on the causal
// set, the response matrix by noise and by resampling, the group-swap sweep, next-frame fidelity,
// the gate maps' shapes and their leakage onto the background; pairs split over the ranks, sums
// added in batch order so the result is that of one process whatever the number of ranks.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "data/episode_store.h"     // EpisodeStore
#include "eval/causal.h"            // ResponseSums
#include "eval/checkpoint_model.h"  // LoadedModel
#include "eval/distributed.h"       // Ranks
#include "eval/fidelity.h"          // FidelitySums
#include "eval/phase_common.h"      // Clock, json

namespace gdlam::eval {

struct CausalResult {
  std::vector<ResponseSums> noise, resample, swap;  // [seed]
  FidelitySums fidelity;
  double leak_sum = 0, leak_count = 0;
  std::vector<double> gate_mean, gate_coverage;    // [N] sums over pairs (GDLAM with N >= 2 only)
  double gate_distance = 0, gate_count = 0;
  std::vector<float> codes;                        // [n, N' * U'] for Cross-R^2 (every rank)
  int64_t pairs = 0;                               // n: the causal set's size
};

/// The protocols on the pairs `causal` with the noise scale `sigma` per group; `with_masks`:
/// the store has background masks (gate leakage).
CausalResult RunCausal(LoadedModel& m, const data::EpisodeStore& store, const std::vector<uint64_t>& causal,
                       const std::vector<double>& sigma, const pb::EvalConfig& e, const Ranks& ranks, bool with_masks);

/// The report's "causal", "fidelity", "gate_maps" and "gate_leakage" entries and the response
/// and swap heatmaps in `out`; Cross-R^2 on the causal set's codes. What cannot be measured goes
/// to `skipped` with the reason (`data` names the store).
void ReportCausal(const CausalResult& causal, const std::string& gate, const pb::EvalConfig& e, const std::string& data,
                  const std::string& out, Clock* clock, json* report, json* skipped);

}  // namespace gdlam::eval
