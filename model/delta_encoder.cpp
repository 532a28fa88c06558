#include "model/delta_encoder.h"

namespace gdlam::model {

DeltaEncoderLayerImpl::DeltaEncoderLayerImpl(const DeltaEncoderOptions& o) {
  const int64_t D = o.dim();
  norm1 = register_module("norm1", torch::nn::LayerNorm(torch::nn::LayerNormOptions({D})));
  self_attn = register_module("self_attn", Attention(AttentionOptions(D, o.heads())));
  ls1 = register_module("ls1", LayerScale(D, o.layer_scale_init()));
  norm2 = register_module("norm2", torch::nn::LayerNorm(torch::nn::LayerNormOptions({D})));
  cross_attn = register_module("cross_attn", Attention(AttentionOptions(D, o.heads())));
  ls2 = register_module("ls2", LayerScale(D, o.layer_scale_init()));
  norm3 = register_module("norm3", torch::nn::LayerNorm(torch::nn::LayerNormOptions({D})));
  mlp = register_module("mlp", Mlp(D, int64_t(double(D) * o.mlp_ratio())));
  ls3 = register_module("ls3", LayerScale(D, o.layer_scale_init()));
}

torch::Tensor DeltaEncoderLayerImpl::forward(torch::Tensor h, const torch::Tensor& u) {
  auto n = norm1(h);
  h = h + ls1(self_attn(n, n));     // SA over the patch grid
  h = h + ls2(cross_attn(norm2(h), u));  // CA: queries the stream, keys/values the frozen u_t
  return h + ls3(mlp(norm3(h)));
}

DeltaEncoderImpl::DeltaEncoderImpl(const DeltaEncoderOptions& o) : options(o) {
  const int64_t D = o.dim(), d = o.latent_dim();
  layers = register_module("layers", torch::nn::ModuleList());
  for (int64_t i = 0; i < o.depth(); ++i) {
    auto layer = DeltaEncoderLayer(o);
    layers->push_back(layer);
    layer_fns_.push_back([l = layer.get()](const std::vector<torch::Tensor>& in) { return l->forward(in[0], in[1]); });
  }
  film_norm = register_module("film_norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({D})));
  film = register_module("film", torch::nn::Linear(D, 2 * D));
  {
    torch::NoGradGuard g;
    film->weight.zero_();  // section "Tokenizer...": a zero-initialised projection predicts (gamma, beta)
    film->bias.zero_();
  }
  out_norm = register_module("out_norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({D})));
  compress_norm = register_module("compress_norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({D})));
  compress_attn = register_module("compress_attn", Attention(AttentionOptions(D, o.heads())));
  compress_conv = register_module("compress_conv", torch::nn::Conv2d(torch::nn::Conv2dOptions(D, d, 3).padding(1)));
}

torch::Tensor DeltaEncoderImpl::Fuse(const torch::Tensor& u) {
  // u: [B, P, D] (frozen, no grad) -> z: [B, P, D]
  auto h = u;
  for (const auto& fn : layer_fns_) h = options.checkpoint() ? Checkpointed(fn, {h, u}) : fn({h, u});
  auto gb = film(film_norm(h)).chunk(2, -1);  // gamma, beta: [B, P, D]
  return out_norm(u * (1 + gb[0]) + gb[1]);   // z_t = LN(u_t (1 + gamma) + beta)
}

torch::Tensor DeltaEncoderImpl::Compress(const torch::Tensor& z) {
  // z: [B, P, D] -> c: [B, P, d] on the unit sphere S^{d-1}
  const int64_t B = z.size(0), G = options.grid(), D = z.size(2);
  auto n = compress_norm(z);
  auto h = z + compress_attn(n, n);                                   // attention
  auto grid = h.transpose(1, 2).reshape({B, D, G, G});
  auto c = compress_conv(grid).flatten(2).transpose(1, 2);           // conv to d channels
  return torch::nn::functional::normalize(c, torch::nn::functional::NormalizeFuncOptions().dim(-1).eps(1e-6));
}

DeltaEncoding DeltaEncoderImpl::forward(const torch::Tensor& u) {
  auto z = Fuse(u);
  return {z, Compress(z)};
}

}  // namespace gdlam::model
