// How the spatial gates differ between groups: the paper's Fig. "gates" claims groups settle on
// disjoint regions, and issue 10's target asks for gates "neither all shut nor all open, with
// different maps per group". Not a paper metric; a reading of the gate maps as distributions.
#pragma once

#include <torch/torch.h>

namespace gdlam::eval {

/// Per-sample shape statistics of gates [B, N, P] (N >= 2). Each map g_k is read as the
/// distribution p_k = g_k / sum_p g_k over the P tokens (a map that is all zero: uniform).
struct GateShapes {
  torch::Tensor mean;      // [B, N] mean gate value
  torch::Tensor coverage;  // [B, N] exp(entropy of p_k) / P: 1 = spread evenly, 1/P = one token
  torch::Tensor distance;  // [B] total-variation distance 0.5 sum_p |p_k - p_l|, mean over k < l:
                           //     0 = every group has the same map shape, 1 = disjoint maps
};

GateShapes GateMapShapes(const torch::Tensor& gates);

}  // namespace gdlam::eval
