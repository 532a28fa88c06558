// Held-out pairs through the trained encoder (DESIGN 8), and the latent-action export of
// `gdlam encode` for downstream world-model and VLA pretraining (layout: README "Exporting
// latent actions").
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "common/progress.h"        // Progress::Callback
#include "data/episode_store.h"     // EpisodeStore
#include "eval/checkpoint_model.h"  // LoadedModel
#include "eval/distributed.h"       // Ranks
#include "eval/split.h"             // Matrix

namespace gdlam::eval {

/// Per pair (rows in the order of `pair`): each group's latent [n, G, U] with U = tau * d units.
struct EncodedPairs {
  int64_t n = 0;
  int groups = 0, units = 0;        // G, U
  int action_dim = 0, num_factors = 0;
  std::vector<float> code;          // the eval-mode code the predictor consumes (GDLAM: renorm(mu))
  bool variational = false;         // a posterior below (GDLAM); else code only
  std::vector<float> mu, logvar;    // the posterior's mean and (clamped) log-variance
  std::vector<float> sample;        // renorm(mu + exp(logvar / 2) * eps), eps seeded per pair
  std::vector<float> net_action;    // [n, A] Appendix B net relative action (A = 0: none)
  std::vector<float> factors;       // [n, K] ground-truth pair factors (synthetic data)
  std::vector<int64_t> pair, episode, t;

  /// The pooled code [n, G * U] (Appendix B: all groups concatenated).
  Matrix Pooled() const;
  Matrix Actions() const;  // [n, A]
  Matrix Factors() const;  // [n, K]
};

/// Encodes the pairs `pairs` (indices into the store's PairIndex at the model's stride) in
/// batches; under MPI each rank encodes its slice and rank 0 receives all rows. `seed` keys the
/// export's posterior samples by pair index, so they do not depend on batching or ranks.
EncodedPairs EncodePairs(LoadedModel& m, const data::EpisodeStore& store, const std::vector<uint64_t>& pairs,
                         int batch_size, uint64_t seed, const Ranks& ranks, const gdlam::Progress::Callback& progress = {});

/// Writes an export file atomically (HDF5; see README for the layout).
void WriteEncodeFile(const std::string& path, const EncodedPairs& e, const LoadedModel& m,
                     const std::string& data_path);

/// Checks the dataset fits the checkpoint's model (frame size); a UserError naming both if not.
void CheckDataMatchesModel(const data::EpisodeStore& store, const LoadedModel& m);

}  // namespace gdlam::eval
