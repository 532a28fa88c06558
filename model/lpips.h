// LPIPS (Zhang et al. 2018, VGG-16 variant), the perceptual half of the pixel loss (section
// "Disentanglement Objectives": "MSE + LPIPS"). Optional: its weights cannot be downloaded here,
// so it loads a safetensors file the user supplies (model.pixel_decoder.lpips_weights), named as
// the reference `lpips.LPIPS(net="vgg")` state dict: net.slice{1..5}.{i}.weight|bias and
// lin{0..4}.model.1.weight. Without a file the loss is off and says so once.
#pragma once

#include <torch/torch.h>

#include <string>
#include <vector>

namespace gdlam::model {

class LpipsImpl : public torch::nn::Module {
 public:
  LpipsImpl();
  void LoadSafetensors(const std::string& path);
  /// x, y: [B, 3, H, W] in [-1, 1] -> per-sample distance [B]. The network is frozen.
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& y);
  void train(bool on = true) override;

 private:
  std::vector<std::vector<torch::nn::Conv2d>> slices_;  // [slice][conv]
  std::vector<torch::Tensor> lins_;                       // [slice] 1x1 weights [1, C, 1, 1]
};
TORCH_MODULE(Lpips);

}  // namespace gdlam::model
