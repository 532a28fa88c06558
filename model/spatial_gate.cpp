#include "model/spatial_gate.h"

#include "common/error.h"   // GDLAM_CHECK
#include "model/layers.h"  // UniformInit
#include "model/precision.h"  // BilinearMatrix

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
  if (o.reads_tokens()) wz = register_parameter("wz", torch::zeros({N, d}));
  if (o.matmul_upsample() && o.gate_grid() != o.grid())
    upsample_matrix = register_buffer("upsample_matrix", BilinearMatrix(o.gate_grid(), o.grid()));
  if (o.uniform())  // Table "arch-abl", "uniform gate": the gate has nothing to learn
    for (auto& p : parameters()) p.set_requires_grad(false);
}

torch::Tensor SpatialGateImpl::forward(const torch::Tensor& a, const torch::Tensor& z) {
  // a: [B, N, tau, d], z: [B, P, d] -> gates: [B, N, P]
  const int64_t B = a.size(0), N = options.groups(), G = options.grid(), g = options.gate_grid();
  if (options.uniform()) return torch::ones({B, N, G * G}, a.options());
  auto pooled = a.mean(2);  // [B, N, d]: the gate pools its group latent
  auto h = torch::gelu(torch::einsum("bnd,ndh->bnh", {pooled, w1}) + b1);
  h = torch::gelu(torch::einsum("bnh,nhk->bnk", {h, w2}) + b2);
  auto logits = torch::einsum("bnh,nhk->bnk", {h, w3}) + b3;  // [B, N, g*g]
  namespace F = torch::nn::functional;
  auto upsample = [&](torch::Tensor m) {  // [B * N, 1, g, g] -> [B, N, G * G]
    if (g != G && upsample_matrix.defined()) {
      const auto r = upsample_matrix.to(m.scalar_type());
      m = torch::matmul(torch::matmul(r, m), r.t());
    } else if (g != G) {
      m = F::interpolate(m, F::InterpolateFuncOptions()
                                .size(std::vector<int64_t>{G, G})
                                .mode(torch::kBilinear)
                                .align_corners(false));
    }
    return m.reshape({B, N, G * G});
  };
  // Softmax over [logit_1 .. logit_N, 0] (groups compete for each cell) or N sigmoids.
  auto squash = [&](const torch::Tensor& l) {  // [B, N, K] logits -> [B, N, K] gates
    if (!options.compete()) return torch::sigmoid(l);
    auto with_none = torch::cat({l, torch::zeros({B, 1, l.size(2)}, l.options())}, 1);
    return torch::softmax(with_none, 1).narrow(1, 0, N);
  };
  if (options.reads_tokens()) {
    GDLAM_CHECK(z.defined() && z.size(1) == G * G, "the token-reading gate needs the predictor's {} input tokens",
                G * G);
    auto at_tokens = upsample(logits.reshape({B * N, 1, g, g})) + torch::einsum("bpd,nd->bnp", {z, wz});
    return squash(at_tokens);
  }
  // The paper's order: sigmoid on the g x g mask, then bilinear upsampling to the token grid.
  return upsample(squash(logits).reshape({B * N, 1, g, g}));
}

}  // namespace gdlam::model
