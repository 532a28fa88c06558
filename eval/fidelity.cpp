#include "eval/fidelity.h"

namespace gdlam::eval {

std::pair<torch::Tensor, torch::Tensor> TokenMseCos(const torch::Tensor& pred, const torch::Tensor& target) {
  auto mse = (pred - target).pow(2).mean({1, 2});
  auto cos = torch::nn::functional::cosine_similarity(pred, target,
                                                      torch::nn::functional::CosineSimilarityFuncOptions().dim(-1).eps(1e-8))
                 .mean(1);
  return {mse, cos};
}

void AccumulateFidelity(model::GdlamModel& m, const torch::Tensor& x_t1, const torch::Tensor& c_t,
                        const torch::Tensor& c_t1, const torch::Tensor& a, FidelitySums* out) {
  torch::NoGradGuard no_grad;
  const auto pred = m->Predict(c_t, a).z;  // [B, P, d]
  auto [lm, lc] = TokenMseCos(pred, c_t1);
  // Appendix C: the predicted frame re-embedded by the frozen tokenizer vs the true next frame's tokens.
  auto [tm, tc] = TokenMseCos(m->Tokenize(m->Decode(pred)), m->Tokenize(x_t1));
  out->latent_mse += lm.sum().item<double>();
  out->latent_cos += lc.sum().item<double>();
  out->tokenizer_mse += tm.sum().item<double>();
  out->tokenizer_cos += tc.sum().item<double>();
  out->count += double(a.size(0));
}

}  // namespace gdlam::eval
