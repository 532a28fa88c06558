// Schedules (DESIGN 2, STYLE "coordinator/"): small pure functions of (step, config), so a
// resumed run needs no state for them. Table "Main hyperparameters" / Appendix D: AdamW 2e-4
// with a cosine schedule (after a linear warm-up); beta 1e-4 -> 1e-3 and each lambda annealed.
#pragma once

#include <cstdint>

#include "proto/config.pb.h"    // pb::Config, pb::Anneal
#include "proto/messages.pb.h"  // pb::StepPlan

namespace gdlam::coordinator {

/// Learning rate of `step` (0-based): linear warm-up to train.lr over warmup_steps, then cosine
/// decay to lr * min_lr_ratio at train.steps.
double LearningRate(const pb::TrainConfig& t, int64_t step);

/// An annealed weight at `step`: `start` before begin_step, `end` from end_step on (end_step 0
/// means the last step), linear or cosine in between.
double Annealed(const pb::Anneal& a, int64_t step, int64_t total_steps);

/// The whole plan of one step, without checkpoint/stop decisions.
pb::StepPlan PlanStep(const pb::Config& cfg, int64_t step);

}  // namespace gdlam::coordinator
