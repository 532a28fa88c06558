// The encoding phase of `gdlam eval`: which held-out pairs go to which protocol, the stride a
// store is paired at, the plan announced before the long steps, and the encoded pairs as a
// grouped code.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "data/episode_store.h"     // EpisodeStore
#include "eval/checkpoint_model.h"  // LoadedModel
#include "eval/encode.h"            // EncodedPairs
#include "eval/phase_common.h"      // CodeSet, json
#include "eval/plan.h"              // PlanItem

namespace gdlam::eval {

struct PairSets {
  std::vector<uint64_t> probe, mi, causal;
};

/// Disjoint probing (Appendix A), MI / probe (Appendix B) and causal (Appendix H) sets from a
/// seeded permutation of every pair; scaled down together when the data hold fewer pairs.
PairSets ChoosePairs(uint64_t n, const pb::EvalConfig& e, json* notes);

/// The pooled code of encoded pairs with its groups (Appendix A scores a monolithic code as one).
CodeSet GroupedCodes(const EncodedPairs& e);

/// The stride of held-out store k of n for a run (issue 12): that of the training source with the
/// same path, else of training source k when the run trained on n sources, else data.stride.
/// `why` says which.
int StrideFor(const pb::DataConfig& run, const std::string& path, size_t k, size_t n, std::string* why);

/// The plan of a checkpoint evaluation: encoding and the causal protocols timed on one small
/// batch of the model itself, the estimators by PlanEstimators.
std::vector<PlanItem> PlanCheckpoint(LoadedModel& m, const data::EpisodeStore& store, const PairSets& sets,
                                     int64_t ood_pairs, const pb::EvalConfig& e);

}  // namespace gdlam::eval
