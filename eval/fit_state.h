// The state of an early-stopped fit's loop (eval/mlp_regressor.h, TrainWithEarlyStopping), saved
// to a file so that a fit killed part way (the supervised ceiling trains for hours on two cores)
// continues from where the file was written and ends with the uninterrupted fit's numbers, bit
// for bit: the weights, the best weights so far, Adam's moments, the epoch's row order and
// position, the generator's state, and the early-stopping counters.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <string>
#include <vector>

namespace gdlam::eval {

struct FitState {
  int step = 0;           // steps done
  int64_t pos = 0;        // rows of `order` visited in this epoch
  torch::Tensor order;    // [n_train] int64, this epoch's shuffle
  torch::Tensor rng;      // the generator's state (torch::Generator::get_state)
  double best_val = 0, last_val = 0;
  int best_step = 0, bad = 0;  // bad: validations since the last improvement
};

/// Writes the loop's state to `path` atomically: params and best are the live and the best
/// weights, `opt` the optimiser; `key` names the fit (its configuration and data), so that the
/// file cannot resume a different one.
void SaveFitState(const std::string& path, const std::string& key, const FitState& s,
                  const std::vector<torch::Tensor>& params, const std::vector<torch::Tensor>& best,
                  const torch::optim::Optimizer& opt);

/// False when `path` does not exist. Otherwise reads it into s (its order a permutation of
/// n_train rows, 0 <= pos <= n_train), copies its weights into params and best (same count and
/// shapes), its moments into opt and its generator state into gen, and returns true; a file of
/// another fit (key, weights' shapes, rows) or one that cannot be read is a UserError naming it.
bool LoadFitState(const std::string& path, const std::string& key, int64_t n_train, FitState* s,
                  const std::vector<torch::Tensor>& params, const std::vector<torch::Tensor>& best,
                  torch::optim::Optimizer* opt, torch::Generator* gen);

}  // namespace gdlam::eval
