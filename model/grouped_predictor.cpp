#include "model/grouped_predictor.h"

#include <cmath>

namespace gdlam::model {

namespace {
torch::nn::LayerNormOptions NoAffine(int64_t w) { return torch::nn::LayerNormOptions({w}).elementwise_affine(false); }
}  // namespace

GroupCrossAttentionImpl::GroupCrossAttentionImpl(int64_t width, int64_t h, int64_t groups, int64_t latent_dim,
                                                 int64_t tokens_per_group)
    : heads(h), tokens(tokens_per_group) {
  out = register_module("out", torch::nn::Linear(width, width));
  if (tokens > 1) {
    query = register_module("query", torch::nn::Linear(width, width));
    wk = register_parameter("wk", UniformInit({groups, latent_dim, width}, latent_dim));  // no key bias (layers.cpp)
  }
  wv = register_parameter("wv", UniformInit({groups, latent_dim, width}, latent_dim));
  bv = register_parameter("bv", UniformInit({groups, width}, latent_dim));
}

torch::Tensor GroupCrossAttentionImpl::forward(const torch::Tensor& x, const torch::Tensor& a) {
  // x: [B, P, W], a: [B, N, tau, d] -> [B, N, P, W]
  const int64_t B = x.size(0), P = x.size(1), W = x.size(2), N = a.size(1), T = a.size(2), dh = W / heads;
  if (tokens == 1) return GroupRows(a).unsqueeze(2).expand({B, N, P, W});
  auto q = query(x).view({B, P, heads, dh}).permute({0, 2, 1, 3}).unsqueeze(1);  // [B, 1, H, P, dh]
  auto k = torch::einsum("bntd,ndw->bntw", {a, wk}).reshape({B, N, T, heads, dh}).permute({0, 1, 3, 2, 4});
  auto v = (torch::einsum("bntd,ndw->bntw", {a, wv}) + bv.view({1, N, 1, W})).reshape({B, N, T, heads, dh}).permute({0, 1, 3, 2, 4});
  // One batched attention over the N groups: the stream's queries meet only group g's keys.
  // The fused kernels take no broadcast batch, so q is repeated over the groups.
  auto o = ScaledDotProductAttention(q.expand({B, N, heads, P, dh}).reshape({B * N, heads, P, dh}),
                                     k.reshape({B * N, heads, T, dh}), v.reshape({B * N, heads, T, dh}), attention_kind)
               .view({B, N, heads, P, dh})
               .permute({0, 1, 3, 2, 4})
               .reshape({B, N, P, W});
  return out(o);
}

torch::Tensor GroupCrossAttentionImpl::GroupRows(const torch::Tensor& a) {
  // softmax over one key is 1: every token receives out(V_g a_g)
  const int64_t N = a.size(1), W = wv.size(2);
  return out(torch::einsum("bntd,ndw->bnw", {a, wv}) + bv.view({1, N, W}));  // [B, N, W]
}

GroupedDiTBlockImpl::GroupedDiTBlockImpl(int64_t width, int64_t heads, double mlp_ratio, int64_t groups, int64_t latent_dim,
                                         int64_t tokens_per_group) {
  norm1 = register_module("norm1", torch::nn::LayerNorm(NoAffine(width)));
  self_attn = register_module("self_attn", Attention(AttentionOptions(width, heads)));
  norm2 = register_module("norm2", torch::nn::LayerNorm(NoAffine(width)));
  mlp = register_module("mlp", Mlp(width, int64_t(double(width) * mlp_ratio)));
  ada_ln = register_module("ada_ln", torch::nn::Linear(width, 6 * width));
  if (tokens_per_group > 1)
    norm_cross = register_module("norm_cross", torch::nn::LayerNorm(torch::nn::LayerNormOptions({width})));
  cross = register_module("cross", GroupCrossAttention(width, heads, groups, latent_dim, tokens_per_group));
  group_mod_w = register_parameter("group_mod_w", UniformInit({groups, latent_dim, 2 * width}, latent_dim));
  group_mod_b = register_parameter("group_mod_b", torch::zeros({groups, 2 * width}));
}

torch::Tensor GroupedDiTBlockImpl::forward(torch::Tensor x, const torch::Tensor& a_gc, const torch::Tensor& a,
                                           const torch::Tensor& gates) {
  // x: [B, P, W], a_gc: [B, W], a: [B, N, tau, d], gates: [B, N, P]
  // (i) global AdaLN: six modulation vectors regressed from a_gc, shared dynamics handled once.
  auto m = ada_ln(torch::silu(a_gc)).unsqueeze(1).chunk(6, -1);  // each [B, 1, W]
  auto n = Modulate(norm1(x), m[0], m[1]);
  x = x + m[2] * self_attn(n, n);
  // (iii) per-group shift/scale of each group's output, from a_g.
  auto gm = (torch::einsum("bnd,ndk->bnk", {a.mean(2), group_mod_w}) + group_mod_b).chunk(2, -1);  // [B, N, W]
  if (cross->tokens == 1) {
    // (ii) with tau = 1 each group's output is one row at every token, so (ii)-(iv) are
    // x + sum_g G_g[p] (o_g (1 + gamma_g) + beta_g) = x + G^T [B, P, N] @ rows [B, N, W]: one small
    // matmul instead of four passes over [B, N, P, W] forward and more backward (issue 11).
    auto rows = torch::addcmul(gm[0], cross->GroupRows(a), 1 + gm[1]);  // [B, N, W]
    x = x + torch::matmul(gates.transpose(1, 2), rows);
  } else {
    // (ii) per-group cross-attention, one batched call over the N groups.
    auto o = cross(norm_cross.is_empty() ? x : norm_cross(x), a);  // [B, N, P, W]
    o = torch::addcmul(gm[0].unsqueeze(2), o, 1 + gm[1].unsqueeze(2));
    // (iv) the spatial gate weights each group's output before it is summed into the stream.
    x = x + (gates.unsqueeze(-1) * o).sum(1);
  }
  return x + m[5] * mlp(Modulate(norm2(x), m[3], m[4]));
}

GroupedPredictorImpl::GroupedPredictorImpl(const GroupedPredictorOptions& o) : options(o) {
  const int64_t W = o.width(), d = o.latent_dim(), N = o.groups(), T = o.tokens_per_group();
  in_proj = register_module("in_proj", torch::nn::Linear(d, W));
  pos2d = register_buffer("pos2d", Sinusoidal2d(o.grid(), o.grid(), W));
  using GC = GroupedPredictorOptions::GlobalCondition;
  if (o.global_condition() == GC::kCodeFree)  // a_gc reads no code: initialised like a Linear bias
    agc_const = register_parameter("agc_const", UniformInit({W}, N * T * d));
  else  // a_gc pooled from [a^1 ... a^N]: their concatenation, or their mean over the groups
    agc_proj = register_module("agc_proj", torch::nn::Linear(o.global_condition() == GC::kMean ? T * d : N * T * d, W));
  blocks = register_module("blocks", torch::nn::ModuleList());
  for (int64_t i = 0; i < o.depth(); ++i) {
    auto block = GroupedDiTBlock(W, o.heads(), o.mlp_ratio(), N, d, T);
    blocks->push_back(block);
    block_fns_.push_back([b = block.get()](const std::vector<torch::Tensor>& in) { return b->forward(in[0], in[1], in[2], in[3]); });
  }
  out_norm = register_module("out_norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({W})));
  out_proj = register_module("out_proj", torch::nn::Linear(W, d));
  {
    torch::NoGradGuard g;  // zero-initialised output projection: training starts at the identity
    out_proj->weight.zero_();
    out_proj->bias.zero_();
  }
  gate = register_module("gate", SpatialGate(o.gate()));
}

Prediction GroupedPredictorImpl::forward(const torch::Tensor& z, const torch::Tensor& a) {
  // z: [B, P, d], a: [B, N, tau, d]
  auto x = in_proj(z) + pos2d;
  using GC = GroupedPredictorOptions::GlobalCondition;
  torch::Tensor a_gc;  // [B, W]
  switch (options.global_condition()) {
    case GC::kConcat: a_gc = agc_proj(a.flatten(1)); break;
    case GC::kMean: a_gc = agc_proj(a.mean(1).flatten(1)); break;
    case GC::kCodeFree: a_gc = agc_const.unsqueeze(0).expand({z.size(0), -1}); break;
  }
  auto gates = gate(a, z);  // [B, N, P], shared by every block
  for (size_t i = 0; i < blocks->size(); ++i)
    x = options.checkpoint() ? Checkpointed(block_fns_[i], {x, a_gc, a, gates}) : block_fns_[i]({x, a_gc, a, gates});
  auto delta = out_proj(out_norm(x));
  auto pred = torch::nn::functional::normalize(z + delta, torch::nn::functional::NormalizeFuncOptions().dim(-1).eps(1e-6));
  return {pred, gates};
}

}  // namespace gdlam::model
