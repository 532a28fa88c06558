#include "eval/fidelity.h"

namespace gdlam::eval {

std::pair<torch::Tensor, torch::Tensor> TokenMseCos(const torch::Tensor& pred, const torch::Tensor& target) {
  auto mse = (pred - target).pow(2).mean({1, 2});
  auto cos = torch::nn::functional::cosine_similarity(pred, target,
                                                      torch::nn::functional::CosineSimilarityFuncOptions().dim(-1).eps(1e-8))
                 .mean(1);
  return {mse, cos};
}

void AccumulateFidelity(model::LatentActionModel& m, const torch::Tensor& x_t, const torch::Tensor& x_t1,
                        const model::PairEncoding& pair, FidelitySums* out, DeviceReads* reads) {
  torch::NoGradGuard no_grad;
  const auto pred = m.PredictNext(pair.frame, pair.code);  // [B, P, F]
  auto [lm, lc] = TokenMseCos(pred, pair.future);
  // Appendix C: the predicted frame in the frozen tokenizer's space vs the true next frame's tokens.
  const auto target = m.Tokenize(x_t1);
  auto [tm, tc] = TokenMseCos(m.TokenizerSpace(pred), target);
  auto [cm, cc] = TokenMseCos(m.Tokenize(x_t), target);
  reads->AddTo(&out->latent_mse, lm.sum());
  reads->AddTo(&out->latent_cos, lc.sum());
  reads->AddTo(&out->tokenizer_mse, tm.sum());
  reads->AddTo(&out->tokenizer_cos, tc.sum());
  reads->AddTo(&out->copy_mse, cm.sum());
  reads->AddTo(&out->copy_cos, cc.sum());
  out->count += double(pair.code.size(0));
}

}  // namespace gdlam::eval
