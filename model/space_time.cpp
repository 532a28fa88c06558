#include "model/space_time.h"

#include <cmath>
#include <utility>

#include "common/error.h"  // GDLAM_ASSERT
#include "model/device.h"  // SmallConstant

namespace gdlam::model {

torch::nn::Sequential InProjection(int64_t in, int64_t width) {
  return torch::nn::Sequential(torch::nn::LayerNorm(torch::nn::LayerNormOptions({in})), torch::nn::Linear(in, width),
                               torch::nn::LayerNorm(torch::nn::LayerNormOptions({width})));
}

torch::Tensor Patchify(const torch::Tensor& x, int64_t p) {
  const int64_t B = x.size(0), C = x.size(1), hn = x.size(2) / p, wn = x.size(3) / p;
  return x.reshape({B, C, hn, p, wn, p}).permute({0, 2, 4, 3, 5, 1}).reshape({B, hn * wn, p * p * C});
}

torch::Tensor Unpatchify(const torch::Tensor& patches, int64_t p, int64_t height, int64_t width) {
  const int64_t B = patches.size(0), hn = height / p, wn = width / p, C = patches.size(2) / (p * p);
  return patches.reshape({B, hn, wn, p, p, C}).permute({0, 5, 1, 3, 2, 4}).reshape({B, C, height, width});
}

namespace {
std::pair<torch::Tensor, torch::Tensor> ImagenetMoments(const torch::Tensor& like) {
  return {SmallConstant({0.485f, 0.456f, 0.406f}, like.options()).view({1, 3, 1, 1}),
          SmallConstant({0.229f, 0.224f, 0.225f}, like.options()).view({1, 3, 1, 1})};
}
}  // namespace

torch::Tensor ToUnitPixels(const torch::Tensor& x, bool imagenet) {
  if (!imagenet) return x;
  const auto [mean, sd] = ImagenetMoments(x);
  return x * sd + mean;
}

torch::Tensor FromUnitPixels(const torch::Tensor& x, bool imagenet) {
  if (!imagenet) return x;
  const auto [mean, sd] = ImagenetMoments(x);
  return (x - mean) / sd;
}

torch::Tensor Sinusoidal1d(int64_t len, int64_t dim) {
  auto pe = torch::zeros({len, dim});
  const auto position = torch::arange(len, torch::kFloat).unsqueeze(1);
  const auto div = torch::exp(torch::arange(0, dim, 2, torch::kFloat) * (-std::log(10000.0) / double(dim)));
  pe.slice(1, 0, dim, 2).copy_(torch::sin(position * div));
  pe.slice(1, 1, dim, 2).copy_(torch::cos(position * div).narrow(1, 0, dim / 2));
  return pe;
}

SpaceTimeBlockImpl::SpaceTimeBlockImpl(int64_t width, int64_t heads, bool temporal_attention, bool causal_time)
    : causal(causal_time) {
  norm1 = register_module("norm1", torch::nn::LayerNorm(torch::nn::LayerNormOptions({width})));
  spatial = register_module("spatial", Attention(AttentionOptions(width, heads)));
  if (temporal_attention) {
    norm2 = register_module("norm2", torch::nn::LayerNorm(torch::nn::LayerNormOptions({width})));
    temporal = register_module("temporal", Attention(AttentionOptions(width, heads)));
  }
  norm3 = register_module("norm3", torch::nn::LayerNorm(torch::nn::LayerNormOptions({width})));
  mlp = register_module("mlp", Mlp(width, 4 * width));
}

torch::Tensor SpaceTimeBlockImpl::forward(torch::Tensor x, torch::Tensor* spatial_weights) {
  const int64_t B = x.size(0), T = x.size(1), S = x.size(2), W = x.size(3);
  auto s = norm1(x.reshape({B * T, S, W}));
  if (spatial_weights) *spatial_weights = spatial->Weights(s, s);
  x = x + spatial(s, s).reshape({B, T, S, W});
  if (!temporal.is_empty()) {
    GDLAM_ASSERT(T == 2, "the temporal attention here is written for pairs, not {} frames", T);
    auto t = norm2(x).permute({0, 2, 1, 3}).reshape({B * S, 2, W});
    // Causal over the pair: frame t attends to itself only, frame t+1 to both.
    const auto first = t.narrow(1, 0, 1);
    auto out = causal ? torch::cat({temporal(first, first), temporal(t.narrow(1, 1, 1), t)}, 1) : temporal(t, t);
    x = x + out.reshape({B, S, 2, W}).permute({0, 2, 1, 3});
  }
  return x + mlp(norm3(x));
}

}  // namespace gdlam::model
