// Gate leakage of Table "Sensitivity": the fraction of the dynamic groups' gate mass that falls
// on the static background, using the synthetic world's per-pixel cause masks.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <vector>

namespace gdlam::eval {

/// Background fraction of each token patch [B, P]: masks [B, H, W] bitfields, `bit` the
/// background bit, `grid` the token grid side (H and W divide by it).
torch::Tensor BackgroundPerToken(const torch::Tensor& masks, int bit, int64_t grid);

/// Per sample: sum over dynamic groups g, tokens p of Gate_gp * bg_p over the same sum of Gate_gp
/// (dynamic = every group but `static_group`; -1 = no static group). gates [B, N, P].
/// Returns [B]; a sample whose dynamic gates are all zero scores 0.
torch::Tensor GateLeakage(const torch::Tensor& gates, const torch::Tensor& background, int static_group);

}  // namespace gdlam::eval
