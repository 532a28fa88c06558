#include "eval/gate_leakage.h"

#include "common/error.h"  // GDLAM_CHECK

namespace gdlam::eval {

torch::Tensor BackgroundPerToken(const torch::Tensor& masks, int bit, int64_t grid) {
  const int64_t B = masks.size(0), H = masks.size(1), W = masks.size(2);
  GDLAM_CHECK(H % grid == 0 && W % grid == 0, "mask {}x{} does not tile into a {}x{} token grid", H, W, grid, grid);
  auto bg = masks.to(torch::kInt32).bitwise_and(1 << bit).ne(0).to(torch::kFloat);  // [B, H, W]
  bg = bg.view({B, grid, H / grid, grid, W / grid}).mean({2, 4});                  // [B, G, G]
  return bg.reshape({B, grid * grid});
}

// Table "Sensitivity", "Leakage": dynamic-group gate mass on the static background.
torch::Tensor GateLeakage(const torch::Tensor& gates, const torch::Tensor& background, int static_group) {
  const int64_t N = gates.size(1);
  auto keep = torch::ones({N}, gates.options());
  if (static_group >= 0 && static_group < N) keep[static_group] = 0;
  auto g = gates * keep.view({1, N, 1});                          // [B, N, P]
  auto on_bg = (g * background.unsqueeze(1)).sum({1, 2});         // [B]
  auto total = g.sum({1, 2});
  return torch::where(total > 0, on_bg / total.clamp_min(1e-30), torch::zeros_like(total));
}

}  // namespace gdlam::eval
