#include "eval/gate_maps.h"

#include "common/error.h"  // GDLAM_CHECK

namespace gdlam::eval {

GateShapes GateMapShapes(const torch::Tensor& gates) {
  GDLAM_CHECK(gates.dim() == 3 && gates.size(1) >= 2, "gate maps must be [B, N >= 2, P], got {} dimension(s) and {} group(s)", gates.dim(),
              gates.dim() > 1 ? gates.size(1) : 0);
  const int64_t N = gates.size(1), P = gates.size(2);
  auto g = gates.to(torch::kDouble);
  auto mass = g.sum(2, /*keepdim=*/true);  // [B, N, 1]
  auto p = torch::where(mass > 0, g / mass.clamp_min(1e-300), torch::full_like(g, 1.0 / double(P)));
  auto plogp = torch::where(p > 0, p * p.clamp_min(1e-300).log(), torch::zeros_like(p));
  GateShapes s;
  s.mean = g.mean(2).to(torch::kFloat);
  s.coverage = ((-plogp.sum(2)).exp() / double(P)).to(torch::kFloat);
  auto tv = 0.5 * (p.unsqueeze(2) - p.unsqueeze(1)).abs().sum(3);  // [B, N, N]
  s.distance = (tv.sum({1, 2}) / double(N * (N - 1))).to(torch::kFloat);  // each k != l pair counted twice
  return s;
}

}  // namespace gdlam::eval
