// Auxiliary pixel decoder (section "Disentanglement Objectives", L_rec; DESIGN 5.5): compressed
// tokens [B, P, d] -> image [B, 3, H, W] in the loader's normalised pixel space. Used by the
// anchor loss (x_t from z_t) and the pixel loss (x_{t+1} from the predicted tokens).
#pragma once

#include <torch/torch.h>

namespace gdlam::model {

class PixelDecoderImpl : public torch::nn::Module {
 public:
  PixelDecoderImpl(int64_t latent_dim, int64_t width, int64_t grid, int64_t patch);
  torch::Tensor forward(const torch::Tensor& c);

  int64_t width_, grid_, patch_;
  torch::nn::Linear in_proj{nullptr}, to_pixels{nullptr};
  torch::nn::Conv2d conv1{nullptr}, conv2{nullptr};
};
TORCH_MODULE(PixelDecoder);

}  // namespace gdlam::model
