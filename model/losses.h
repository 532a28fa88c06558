// The GDLAM objective (section "Disentanglement Objectives", Appendix E):
//   L = L_rec + beta L_KL + lambda_mx L_mx + lambda_gs L_gs + lambda_ge L_ge + lambda_orth L_orth
// Shapes: a, mu, logvar [B, N, tau, d] (a_t^(k) with tau tokens per group), gates [B, N, P].
// Each term is averaged over the batch; a_bar^(k) is group k's latent pooled over its tokens.
#pragma once

#include <torch/torch.h>

namespace gdlam::model {

/// Per-group KL(N(mu, exp(logvar)) || N(0, I)), summed over the group's tau x d values and
/// averaged over the batch: [N].
torch::Tensor LossKlPerGroup(const torch::Tensor& mu, const torch::Tensor& logvar);

/// L_mx = 2 / (N (N - 1)) sum_{k < k'} cos(a_bar^(k), a_bar^(k'))^2; 0 when N = 1.
torch::Tensor LossMx(const torch::Tensor& a);

/// L_gs = 1/N sum_k ||a^(k)||_1.
torch::Tensor LossGs(const torch::Tensor& a);

/// L_ge = 1/(N P) sum_k sum_n Gate_n^(k).
torch::Tensor LossGe(const torch::Tensor& gates);

/// L_orth = sum_{k != sc} <a_bar^(sc), a_bar^(k)>^2; 0 without a static group (sc < 0).
torch::Tensor LossOrth(const torch::Tensor& a, int64_t static_group);

/// Latent loss parts against the stop-gradient target: MSE, and mean (1 - cosine) per token.
torch::Tensor LossLatentMse(const torch::Tensor& pred, const torch::Tensor& target);
torch::Tensor LossLatentCos(const torch::Tensor& pred, const torch::Tensor& target);

/// Weights of one step (the coordinator anneals them, Appendix D).
struct LossWeights {
  double pixel_mse = 1, pixel_lpips = 1, anchor = 1, latent_mse = 1, latent_cos = 1;
  double beta_kl = 0, lambda_mx = 0, lambda_gs = 0, lambda_ge = 0, lambda_orth = 0;
};

/// Every term of one step, each returned separately for logging (scalars), and the total.
struct LossTerms {
  torch::Tensor total, rec, pixel_mse, pixel_lpips, anchor, latent_mse, latent_cos;
  torch::Tensor kl, kl_per_group, mx, gs, ge, orth;
};

}  // namespace gdlam::model
