#include "model/layers.h"

#include <cmath>

namespace gdlam::model {

void SetAttentionKind(torch::nn::Module& root, AttentionKind kind) {
  // Not modules(include_self = true): a model being constructed is not yet in a shared_ptr.
  if (auto* user = dynamic_cast<AttentionUser*>(&root)) user->attention_kind = kind;
  for (const auto& m : root.modules(/*include_self=*/false))
    if (auto* user = dynamic_cast<AttentionUser*>(m.get())) user->attention_kind = kind;
}

torch::Tensor ScaledDotProductAttention(const torch::Tensor& q, const torch::Tensor& k, const torch::Tensor& v,
                                        AttentionKind kind) {
  if (kind == AttentionKind::kFused) return at::scaled_dot_product_attention(q, k, v);  // scale 1/sqrt(dh)
  // The 1/sqrt(dh) scale goes on q, not on the [.., Lq, Lk] scores: Lk / dh times fewer elements
  // to multiply forward and backward (issue 11's profile: 3% of the bench step).
  const double scale = 1.0 / std::sqrt(double(q.size(-1)));
  auto w = torch::softmax(torch::matmul(q * scale, k.transpose(-2, -1)), -1);
  return torch::matmul(w, v);
}

torch::Tensor MultiHeadAttention(const torch::Tensor& q, const torch::Tensor& k, const torch::Tensor& v,
                                 AttentionKind kind) {
  // [B, L, H, dh] -> [B, H, L, dh]
  auto o = ScaledDotProductAttention(q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2), kind);
  return o.transpose(1, 2).reshape({q.size(0), q.size(1), q.size(2) * q.size(3)});
}

AttentionImpl::AttentionImpl(const AttentionOptions& o) : options(o) {
  const int64_t kv = o.kv_dim() > 0 ? o.kv_dim() : o.dim();
  query = register_module("query", torch::nn::Linear(o.dim(), o.dim()));
  // No key bias: softmax is invariant to it (it shifts every score of a query equally), so its
  // true gradient is zero and Adam would turn rounding noise into updates.
  key = register_module("key", torch::nn::Linear(torch::nn::LinearOptions(kv, o.dim()).bias(false)));
  value = register_module("value", torch::nn::Linear(kv, o.dim()));
  out = register_module("out", torch::nn::Linear(o.dim(), o.dim()));
}

torch::Tensor AttentionImpl::forward(const torch::Tensor& x, const torch::Tensor& kv) {
  // x: [B, Lq, dim], kv: [B, Lk, kv_dim]
  const int64_t B = x.size(0), H = options.heads(), dh = options.dim() / H;
  auto q = query(x).view({B, x.size(1), H, dh});
  auto k = key(kv).view({B, kv.size(1), H, dh});
  auto v = value(kv).view({B, kv.size(1), H, dh});
  return out(MultiHeadAttention(q, k, v, attention_kind));
}

torch::Tensor AttentionImpl::Weights(const torch::Tensor& x, const torch::Tensor& kv) {
  const int64_t B = x.size(0), H = options.heads(), dh = options.dim() / H;
  const auto q = query(x).view({B, x.size(1), H, dh}).transpose(1, 2);  // [B, H, Lq, dh]
  const auto k = key(kv).view({B, kv.size(1), H, dh}).transpose(1, 2);  // [B, H, Lk, dh]
  return torch::softmax(torch::matmul(q, k.transpose(-2, -1)) / std::sqrt(double(dh)), -1);
}

MlpImpl::MlpImpl(int64_t dim, int64_t hidden) {
  fc1 = register_module("fc1", torch::nn::Linear(dim, hidden));
  fc2 = register_module("fc2", torch::nn::Linear(hidden, dim));
}

torch::Tensor MlpImpl::forward(const torch::Tensor& x) { return fc2(torch::gelu(fc1(x))); }

torch::Tensor Sinusoidal2d(int64_t grid_h, int64_t grid_w, int64_t dim) {
  const int64_t quarter = std::max<int64_t>(1, dim / 4);
  auto omega = torch::arange(quarter, torch::kFloat) / double(quarter);
  omega = 1.0 / torch::pow(10000.0, omega);  // [quarter]
  auto ys = torch::arange(grid_h, torch::kFloat), xs = torch::arange(grid_w, torch::kFloat);
  auto grid = torch::meshgrid({ys, xs}, "ij");
  auto y = grid[0].reshape({-1, 1}) * omega.reshape({1, -1});  // [P, quarter]
  auto x = grid[1].reshape({-1, 1}) * omega.reshape({1, -1});
  auto emb = torch::cat({torch::sin(y), torch::cos(y), torch::sin(x), torch::cos(x)}, 1);  // [P, 4*quarter]
  if (emb.size(1) < dim) emb = torch::cat({emb, torch::zeros({emb.size(0), dim - emb.size(1)})}, 1);
  return emb.narrow(1, 0, dim).contiguous();
}

torch::Tensor UniformInit(std::vector<int64_t> shape, int64_t fan_in) {
  const double bound = 1.0 / std::sqrt(double(fan_in));
  return torch::empty(shape).uniform_(-bound, bound);
}

int64_t CountParameters(const torch::nn::Module& m, bool trainable_only) {
  int64_t n = 0;
  for (const auto& p : m.parameters())
    if (!trainable_only || p.requires_grad()) n += p.numel();
  return n;
}

}  // namespace gdlam::model
