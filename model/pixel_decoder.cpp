#include "model/pixel_decoder.h"

namespace gdlam::model {

PixelDecoderImpl::PixelDecoderImpl(int64_t latent_dim, int64_t width, int64_t grid, int64_t patch)
    : width_(width), grid_(grid), patch_(patch) {
  in_proj = register_module("in_proj", torch::nn::Linear(latent_dim, width));
  conv1 = register_module("conv1", torch::nn::Conv2d(torch::nn::Conv2dOptions(width, width, 3).padding(1)));
  conv2 = register_module("conv2", torch::nn::Conv2d(torch::nn::Conv2dOptions(width, width, 3).padding(1)));
  to_pixels = register_module("to_pixels", torch::nn::Linear(width, patch * patch * 3));
}

torch::Tensor PixelDecoderImpl::forward(const torch::Tensor& c) {
  // c: [B, P, d] -> [B, 3, G*p, G*p]
  const int64_t B = c.size(0), G = grid_, p = patch_, C = width_;
  auto h = in_proj(c).transpose(1, 2).reshape({B, C, G, G});
  h = h + conv2(torch::gelu(conv1(torch::gelu(h))));  // spatial mixing between neighbouring tokens
  auto px = to_pixels(h.flatten(2).transpose(1, 2));   // [B, P, p*p*3]
  // Unpatchify: token (i, j) owns pixels [i*p, (i+1)*p) x [j*p, (j+1)*p).
  return px.view({B, G, G, p, p, 3}).permute({0, 5, 1, 3, 2, 4}).reshape({B, 3, G * p, G * p});
}

}  // namespace gdlam::model
