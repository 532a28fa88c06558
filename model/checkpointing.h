// Activation checkpointing (issue 11, train.activation_checkpointing): a block runs without
// keeping its intermediate activations; backward runs it again with gradients on and
// back-propagates through the recomputation (re-entrant, as PyTorch's reentrant checkpoint).
// Costs one more forward of the block; keeps only its inputs. The recomputation runs under the
// autocast state of the forward (train.precision), so it computes the same values.
#pragma once

#include <torch/torch.h>

#include <functional>
#include <vector>

namespace gdlam::model {

using BlockFn = std::function<torch::Tensor(const std::vector<torch::Tensor>&)>;

/// fn(inputs), recomputed in backward. `fn` must outlive the backward (keep it in the module)
/// and be deterministic (the blocks here have no dropout). Without grad mode: fn(inputs).
torch::Tensor Checkpointed(const BlockFn& fn, const std::vector<torch::Tensor>& inputs);

}  // namespace gdlam::model
