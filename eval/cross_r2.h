// Cross-R^2 (Appendix H, protocol (2), "Cross-group probing"): for each group k an MLP regressor
// with two hidden layers predicts group k's units from the concatenation of all other groups,
// trained on a train split (early-stopped on a validation slice of it) and scored on a disjoint
// test split by R^2_k; Cross-R^2 = (1/N) sum_k max(0, R^2_k). Low: each group carries
// information the others cannot reconstruct.
#pragma once

#include <cstdint>
#include <vector>

#include "eval/neural_estimate.h"  // NeuralEstimate, ProgressFn
#include "eval/split.h"            // Matrix
#include "proto/config.pb.h"       // pb::CrossR2Config

namespace gdlam::eval {

struct CrossR2Result {
  // value: Cross-R^2; best_val: mean over groups of the kept regressors' validation R^2;
  // steps: summed over groups.
  NeuralEstimate estimate;
  std::vector<double> r2_raw;  // [group] test R^2_k before the clip at 0
  std::vector<double> r2;      // [group] max(0, R^2_k)
};

/// Cross-R^2 of codes [N, C] whose columns are the groups in order, group_sizes[k] units each
/// (summing to C). Rows split train / validation / test = 0.8 / 0.2 of cfg.train_fraction and the
/// rest, with `seed` (which also seeds every regressor). A monolithic code is passed as two
/// halves by the caller. UserError: fewer than 2 groups, sizes not summing to C, non-finite
/// codes, too few rows, a group constant on the validation or test split, a diverging loss.
/// progress: steps count on over groups (group k's steps follow group k-1's).
CrossR2Result CrossR2(const Matrix& codes, const std::vector<int>& group_sizes, const pb::CrossR2Config& cfg,
                      uint64_t seed, const ProgressFn& progress = {});

/// Appendix H (2): the uniform mean over units of 1 - SSE_u / SST_u, SST_u about y's own column
/// mean. y, pred: [n, units]. Units constant in y (SST_u = 0, R^2 undefined) are left out;
/// UserError if none varies.
double MeanUnitR2(const Matrix& y, const Matrix& pred);

/// Appendix H (2): (1/N) sum_k max(0, R^2_k) over the groups' raw test R^2 [group].
double CrossR2FromGroups(const std::vector<double>& r2_raw);

}  // namespace gdlam::eval
