#include "model/spatial_gate.h"

#include "model/layers.h"  // UniformInit

#include <cmath>

namespace gdlam::model {

SpatialGateImpl::SpatialGateImpl(const SpatialGateOptions& o) : options(o) {
  const int64_t N = o.groups(), d = o.latent_dim(), h = o.hidden(), g2 = o.gate_grid() * o.gate_grid();
  w1 = register_parameter("w1", UniformInit({N, d, h}, d));
  b1 = register_parameter("b1", UniformInit({N, h}, d));
  w2 = register_parameter("w2", UniformInit({N, h, h}, h));
  b2 = register_parameter("b2", UniformInit({N, h}, h));
  if (o.nonzero_init()) {  // Table "ablation", "non-zero gate init"
    w3 = register_parameter("w3", UniformInit({N, h, g2}, h));
    b3 = register_parameter("b3", torch::zeros({N, g2}));
  } else {
    w3 = register_parameter("w3", torch::zeros({N, h, g2}));
    b3 = register_parameter("b3", torch::full({N, g2}, o.init_bias()));
  }
  if (o.uniform())  // Table "arch-abl", "uniform gate": the gate has nothing to learn
    for (auto& p : parameters()) p.set_requires_grad(false);
}

torch::Tensor SpatialGateImpl::forward(const torch::Tensor& a) {
  // a: [B, N, tau, d] -> gates: [B, N, P]
  const int64_t B = a.size(0), N = options.groups(), G = options.grid(), g = options.gate_grid();
  if (options.uniform()) return torch::ones({B, N, G * G}, a.options());
  auto pooled = a.mean(2);  // [B, N, d]: the gate pools its group latent
  auto h = torch::gelu(torch::einsum("bnd,ndh->bnh", {pooled, w1}) + b1);
  h = torch::gelu(torch::einsum("bnh,nhk->bnk", {h, w2}) + b2);
  auto logits = torch::einsum("bnh,nhk->bnk", {h, w3}) + b3;  // [B, N, g*g]
  torch::Tensor mask;
  if (options.compete()) {  // softmax over [logit_1 .. logit_N, 0]: groups compete for each cell
    auto with_none = torch::cat({logits, torch::zeros({B, 1, g * g}, logits.options())}, 1);
    mask = torch::softmax(with_none, 1).narrow(1, 0, N).reshape({B * N, 1, g, g});
  } else {
    mask = torch::sigmoid(logits).reshape({B * N, 1, g, g});
  }
  namespace F = torch::nn::functional;
  if (g != G)
    mask = F::interpolate(mask, F::InterpolateFuncOptions()
                                    .size(std::vector<int64_t>{G, G})
                                    .mode(torch::kBilinear)
                                    .align_corners(false));
  return mask.reshape({B, N, G * G});
}

}  // namespace gdlam::model
