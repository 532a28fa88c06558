#include "model/grouped_encoder.h"

#include <cmath>

namespace gdlam::model {

PerceiverLayerImpl::PerceiverLayerImpl(int64_t width, int64_t heads, double mlp_ratio) {
  norm1 = register_module("norm1", torch::nn::LayerNorm(torch::nn::LayerNormOptions({width})));
  self_attn = register_module("self_attn", Attention(AttentionOptions(width, heads)));
  norm2 = register_module("norm2", torch::nn::LayerNorm(torch::nn::LayerNormOptions({width})));
  cross_attn = register_module("cross_attn", Attention(AttentionOptions(width, heads)));
  norm3 = register_module("norm3", torch::nn::LayerNorm(torch::nn::LayerNormOptions({width})));
  mlp = register_module("mlp", Mlp(width, int64_t(double(width) * mlp_ratio)));
}

torch::Tensor PerceiverLayerImpl::forward(torch::Tensor q, const torch::Tensor& memory) {
  auto n = norm1(q);
  q = q + self_attn(n, n);                // SA among the N*tau queries
  q = q + cross_attn(norm2(q), memory);   // CA into both frames' tokens
  return q + mlp(norm3(q));
}

GroupedEncoderImpl::GroupedEncoderImpl(const GroupedEncoderOptions& o) : options(o) {
  const int64_t W = o.width(), d = o.latent_dim(), N = o.groups(), T = o.tokens_per_group();
  in_proj = register_module("in_proj", torch::nn::Linear(d, W));
  pos2d = register_buffer("pos2d", Sinusoidal2d(o.grid(), o.grid(), W));
  temporal = register_parameter("temporal", torch::randn({o.difference_memory() ? 3 : 2, W}) * 0.02);
  queries = register_parameter("queries", torch::randn({N * T, W}) * 0.02);
  prefix = register_parameter("prefix", torch::randn({N, W}) * 0.02);
  memory_norm = register_module("memory_norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({W})));
  layers = register_module("layers", torch::nn::ModuleList());
  for (int64_t i = 0; i < o.depth(); ++i) layers->push_back(PerceiverLayer(W, o.heads(), o.mlp_ratio()));
  out_norm = register_module("out_norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({W})));
  if (o.shared_bottleneck()) {
    shared_head = register_module("shared_head", torch::nn::Linear(N * T * W, N * T * 2 * d));
  } else {
    // One independent linear head per group, stored batched: group g only ever reads its own
    // slice, so no gradient of group g's latent can reach another group's head.
    const double bound = 1.0 / std::sqrt(double(W));
    head_weight = register_parameter("head_weight", torch::empty({N, W, 2 * d}).uniform_(-bound, bound));
    head_bias = register_parameter("head_bias", torch::empty({N, 2 * d}).uniform_(-bound, bound));
  }
  if (!std::isnan(o.logvar_init())) {  // the logvar half [d, 2d) of every head starts constant
    torch::NoGradGuard g;
    auto w = o.shared_bottleneck() ? shared_head->weight.view({N * T, 2 * d, N * T * W}).narrow(1, d, d)
                                   : head_weight.narrow(2, d, d);
    auto b = o.shared_bottleneck() ? shared_head->bias.view({N * T, 2 * d}).narrow(1, d, d) : head_bias.narrow(1, d, d);
    w.zero_();
    b.fill_(o.logvar_init());
  }
}

torch::Tensor GroupedEncoderImpl::Trunk(const torch::Tensor& c_t, const torch::Tensor& c_t1) {
  // c_t, c_t1: [B, P, d] -> queries [B, N*tau, W]
  const int64_t B = c_t.size(0), N = options.groups(), T = options.tokens_per_group(), W = options.width();
  auto m0 = in_proj(c_t) + pos2d + temporal[0];
  auto m1 = in_proj(c_t1) + pos2d + temporal[1];
  std::vector<torch::Tensor> parts = {m0, m1};
  // The difference tokens carry neither position nor the projection's bias: added to those, a
  // change of norm ~0.2 would be a small part of each token after the memory LayerNorm; alone,
  // the LayerNorm scales it up, so the queries see the change from the first step.
  if (options.difference_memory())
    parts.push_back(torch::nn::functional::linear(c_t1 - c_t, in_proj->weight) + temporal[2]);
  auto memory = memory_norm(torch::cat(parts, 1));  // [B, 2P or 3P, W]
  auto seed = queries.view({N, T, W}) + prefix.view({N, 1, W});  // group prefix seeds its queries
  auto q = seed.view({1, N * T, W}).expand({B, N * T, W});
  for (const auto& layer : *layers) q = layer->as<PerceiverLayer>()->forward(q, memory);
  return out_norm(q);
}

GroupLatents GroupedEncoderImpl::forward(const torch::Tensor& c_t, const torch::Tensor& c_t1, const torch::Tensor& eps) {
  const int64_t B = c_t.size(0), N = options.groups(), T = options.tokens_per_group(), d = options.latent_dim();
  auto q = Trunk(c_t, c_t1);  // [B, N*tau, W]
  torch::Tensor stats;        // [B, N, tau, 2d]
  if (options.shared_bottleneck()) {
    stats = shared_head(q.reshape({B, -1})).reshape({B, N, T, 2 * d});
  } else {
    auto qg = q.view({B, N, T, options.width()});
    stats = torch::einsum("bntw,nwo->bnto", {qg, head_weight}) + head_bias.view({1, N, 1, 2 * d});
  }
  auto parts = stats.chunk(2, -1);
  auto mu = parts[0].to(torch::kFloat);
  auto logvar = torch::clamp(parts[1].to(torch::kFloat), options.logvar_min(), options.logvar_max());  // clamp delta_g
  torch::Tensor a;
  if (is_training()) {
    const auto noise = eps.defined() ? eps.to(torch::kFloat) : torch::randn_like(mu);
    a = mu + torch::exp(0.5 * logvar) * noise;  // reparameterised in fp32 (Appendix D)
  } else {
    a = mu;
  }
  a = torch::nn::functional::normalize(a, torch::nn::functional::NormalizeFuncOptions().dim(-1).eps(1e-6));
  return {a, mu, logvar};
}

}  // namespace gdlam::model
