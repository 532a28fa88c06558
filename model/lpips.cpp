#include "model/lpips.h"

#include <spdlog/spdlog.h>

#include <set>

#include "common/error.h"        // GDLAM_CHECK
#include "common/safetensors.h"  // SafetensorsFile, ToFloat32
#include "model/device.h"       // SmallConstant

namespace gdlam::model {

namespace {
// VGG-16 feature indices per LPIPS slice (torchvision numbering kept by the reference) and the
// conv widths; each slice ends at a ReLU whose output is compared.
struct Conv {
  int index, in, out;
};
const std::vector<std::vector<Conv>>& VggSlices() {
  static const std::vector<std::vector<Conv>> s = {
      {{0, 3, 64}, {2, 64, 64}},
      {{5, 64, 128}, {7, 128, 128}},
      {{10, 128, 256}, {12, 256, 256}, {14, 256, 256}},
      {{17, 256, 512}, {19, 512, 512}, {21, 512, 512}},
      {{24, 512, 512}, {26, 512, 512}, {28, 512, 512}}};
  return s;
}
}  // namespace

LpipsImpl::LpipsImpl() {
  auto net = register_module("net", std::make_shared<torch::nn::Module>());
  for (size_t s = 0; s < VggSlices().size(); ++s) {
    auto slice = net->register_module("slice" + std::to_string(s + 1), std::make_shared<torch::nn::Module>());
    slices_.emplace_back();
    for (const auto& c : VggSlices()[s])
      slices_.back().push_back(slice->register_module(std::to_string(c.index),
                                                      torch::nn::Conv2d(torch::nn::Conv2dOptions(c.in, c.out, 3).padding(1))));
    auto lin = register_module("lin" + std::to_string(s), std::make_shared<torch::nn::Module>());
    auto model = lin->register_module("model", std::make_shared<torch::nn::Module>());
    auto one = model->register_module("1", std::make_shared<torch::nn::Module>());
    lins_.push_back(one->register_parameter("weight", torch::ones({1, VggSlices()[s].back().out, 1, 1})));
  }
  train(false);
}

void LpipsImpl::train(bool) {
  torch::nn::Module::train(false);
  for (auto& p : parameters()) p.set_requires_grad(false);
}

void LpipsImpl::LoadSafetensors(const std::string& path) {
  auto file = SafetensorsFile::Open(path);
  std::vector<std::string> problems;
  torch::NoGradGuard g;
  for (auto& item : named_parameters(true)) {
    auto it = file->tensors().find(item.key());
    if (it == file->tensors().end()) {
      problems.push_back("missing " + item.key());
      continue;
    }
    if (it->second.shape != item.value().sizes().vec()) {
      problems.push_back("mis-shaped " + item.key());
      continue;
    }
    auto v = ToFloat32(it->second, path + ": " + item.key());
    item.value().copy_(torch::from_blob(v.data(), item.value().sizes(), torch::kFloat));
  }
  std::string list;
  for (size_t i = 0; i < problems.size() && i < 8; ++i) list += (i ? ", " : "") + problems[i];
  GDLAM_CHECK(problems.empty(), "{}: not LPIPS-VGG weights ({} problem(s): {})", path, problems.size(), list);
  spdlog::info("{}: LPIPS (VGG-16) weights loaded", path);
}

torch::Tensor LpipsImpl::forward(const torch::Tensor& x, const torch::Tensor& y) {
  // The reference's scaling layer, then per slice: unit-normalise channels, squared difference,
  // learned 1x1 weighting, spatial mean; summed over slices.
  const auto on = torch::TensorOptions().device(x.device());  // on the images' device (a GPU's)
  const auto shift = SmallConstant({-0.030f, -0.088f, -0.188f}, on).view({1, 3, 1, 1});
  const auto scale = SmallConstant({0.458f, 0.448f, 0.450f}, on).view({1, 3, 1, 1});
  auto a = (x - shift) / scale, b = (y - shift) / scale;
  torch::Tensor total = torch::zeros({x.size(0)}, on);
  for (size_t s = 0; s < slices_.size(); ++s) {
    if (s > 0) {
      a = torch::max_pool2d(a, 2, 2);
      b = torch::max_pool2d(b, 2, 2);
    }
    for (auto& conv : slices_[s]) {
      a = torch::relu(conv(a));
      b = torch::relu(conv(b));
    }
    auto na = a / (a.pow(2).sum(1, true).sqrt() + 1e-10);
    auto nb = b / (b.pow(2).sum(1, true).sqrt() + 1e-10);
    auto d = torch::conv2d((na - nb).pow(2), lins_[s]);  // [B, 1, h, w]
    total = total + d.mean({1, 2, 3});
  }
  return total;
}

}  // namespace gdlam::model
