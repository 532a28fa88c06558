// What `gdlam eval` will run and roughly how long it takes at the chosen settings (issue 9),
// said before it starts: the paper's estimator settings take hours on a CPU. Each estimator's
// cost per unit of work (a training step, a tree, a pair) is measured here, a few units on random
// data of the run's real shapes, and multiplied by the work the settings ask for. Trainable
// estimators may stop early, so their times are upper bounds.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "proto/config.pb.h"  // pb::EvalConfig

namespace gdlam::eval {

/// The sizes of one evaluation.
struct EvalShape {
  int64_t probe_pairs = 0;         // Appendix A probing set (DCI)
  int64_t mi_pairs = 0;            // Appendix B set (KSG, MINE, BA, probe)
  int64_t cross_pairs = 0;         // Cross-R^2 rows (the causal set, or the codes)
  int units = 0;                   // pooled code width
  int cross_groups = 0;            // Cross-R^2 regressors per seed
  int action_dim = 0;              // MI target width (0: no MI estimators)
  std::vector<int> factor_sets;    // DCI factors per factor set (e.g. {7, 15})
};

struct PlanItem {
  std::string phase, work;
  double seconds = 0;
};

/// The estimator phases of `shape` under `e`, each with its measured-and-scaled duration.
std::vector<PlanItem> PlanEstimators(const pb::EvalConfig& e, const EvalShape& shape);

/// Times `run(k)` (which does k units of work) for a few units after one warm-up unit, and
/// returns seconds per unit.
double SecondsPerUnit(const std::function<void(int units)>& run, int units = 2);

/// Logs the plan (one line per phase and the total) at info level.
void AnnouncePlan(const std::vector<PlanItem>& items);

}  // namespace gdlam::eval
