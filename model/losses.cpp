#include "model/losses.h"

#include "model/precision.h"  // Fp32: every term in float32, whatever train.precision

namespace gdlam::model {

namespace {
torch::Tensor Pooled(const torch::Tensor& a) { return Fp32(a).mean(2); }  // [B, N, d]
}  // namespace

torch::Tensor LossKlPerGroup(const torch::Tensor& mu_in, const torch::Tensor& logvar_in) {
  const auto mu = Fp32(mu_in), logvar = Fp32(logvar_in);
  // 0.5 * sum (mu^2 + sigma^2 - 1 - log sigma^2), per group, batch mean
  auto kl = 0.5 * (mu.pow(2) + logvar.exp() - 1 - logvar);  // [B, N, tau, d]
  return kl.sum({2, 3}).mean(0);
}

torch::Tensor LossMx(const torch::Tensor& a) {
  Fp32Scope fp32;  // its matmul too, not only its inputs, under bf16 autocast
  const int64_t N = a.size(1);
  if (N < 2) return torch::zeros({}, a.options());
  auto u = torch::nn::functional::normalize(Pooled(a), torch::nn::functional::NormalizeFuncOptions().dim(-1).eps(1e-8));
  auto cos = torch::matmul(u, u.transpose(1, 2));  // [B, N, N]
  auto upper = torch::triu(torch::ones({N, N}, a.options()), 1);
  return ((cos.pow(2) * upper).sum({1, 2}) * (2.0 / double(N * (N - 1)))).mean();
}

torch::Tensor LossGs(const torch::Tensor& a) {
  return Fp32(a).abs().sum({2, 3}).mean(1).mean(0);  // 1/N sum_k ||a^(k)||_1
}

torch::Tensor LossGe(const torch::Tensor& gates) { return Fp32(gates).mean({1, 2}).mean(0); }

torch::Tensor LossOrth(const torch::Tensor& a, int64_t static_group) {
  const int64_t N = a.size(1);
  if (static_group < 0 || N < 2) return torch::zeros({}, a.options());
  auto p = Pooled(a);                                // [B, N, d]
  auto sc = p.select(1, static_group).unsqueeze(1);  // [B, 1, d]
  auto dots = (p * sc).sum(-1);                      // [B, N]: <a_sc, a_k>
  auto mask = torch::ones({N}, a.options());
  mask[static_group] = 0;  // k != sc
  return (dots.pow(2) * mask).sum(1).mean();
}

torch::Tensor LossLatentMse(const torch::Tensor& pred, const torch::Tensor& target) {
  return (Fp32(pred) - Fp32(target.detach())).pow(2).mean();
}

torch::Tensor LossLatentCos(const torch::Tensor& pred, const torch::Tensor& target) {
  auto cos = torch::nn::functional::cosine_similarity(
      Fp32(pred), Fp32(target.detach()), torch::nn::functional::CosineSimilarityFuncOptions().dim(-1).eps(1e-8));
  return (1 - cos).mean();
}

}  // namespace gdlam::model
