#include "model/tokenizer.h"

#include <fmt/ranges.h>    // fmt::join
#include <spdlog/spdlog.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>

#include "common/crc32c.h"       // Crc32c
#include "common/error.h"        // GDLAM_CHECK, UserError
#include "common/safetensors.h"  // SafetensorsFile, ToFloat32
#include "config/config.h"       // ApplyTokenizerJson

namespace gdlam::model {

namespace fs = std::filesystem;
using Holder = torch::nn::Module;  // an empty module that only gives a name level

TokenizerArch ResolveTokenizerArch(const pb::TokenizerConfig& cfg_in, int image_size, const std::string& weights) {
  // config.json beside the weights wins (config::Load has usually applied it already; then
  // nothing differs and nothing is logged twice).
  pb::TokenizerConfig cfg = cfg_in;
  const std::string json_path = config::ApplyTokenizerJson(weights, &cfg);
  TokenizerArch a;
  a.kind = cfg.kind();
  a.hidden = cfg.hidden_size();
  a.layers = cfg.num_layers();
  a.heads = cfg.num_heads();
  a.patch = cfg.patch_size();
  a.registers = cfg.num_register_tokens();
  a.mlp_ratio = cfg.mlp_ratio();
  a.swiglu = cfg.use_swiglu();
  a.eps = cfg.layer_norm_eps();
  a.pretrained_grid = cfg.pretrained_grid();
  a.image_size = image_size;
  if (json_path.empty()) return a;
  GDLAM_CHECK(a.hidden % a.heads == 0, "{}: hidden_size {} is not divisible by num_attention_heads {}", json_path,
              a.hidden, a.heads);
  GDLAM_CHECK(image_size % a.patch == 0, "data.image_size = {} is not a multiple of the weights' patch_size {} ({})",
              image_size, a.patch, json_path);
  return a;
}

LayerScaleImpl::LayerScaleImpl(int64_t dim, double init) {
  lambda1 = register_parameter("lambda1", torch::full({dim}, init));
}

VitLayerImpl::VitLayerImpl(const TokenizerArch& a) : heads_(a.heads), swiglu_(a.swiglu) {
  const int64_t D = a.hidden;
  norm1 = register_module("norm1", torch::nn::LayerNorm(torch::nn::LayerNormOptions({D}).eps(a.eps)));
  auto attention = register_module("attention", std::make_shared<Holder>());
  auto self = attention->register_module("attention", std::make_shared<Holder>());
  query = self->register_module("query", torch::nn::Linear(D, D));
  key = self->register_module("key", torch::nn::Linear(D, D));
  value = self->register_module("value", torch::nn::Linear(D, D));
  dense = attention->register_module("output", std::make_shared<Holder>())->register_module("dense", torch::nn::Linear(D, D));
  layer_scale1 = register_module("layer_scale1", LayerScale(D));
  norm2 = register_module("norm2", torch::nn::LayerNorm(torch::nn::LayerNormOptions({D}).eps(a.eps)));
  auto mlp = register_module("mlp", std::make_shared<Holder>());
  int64_t hidden = int64_t(double(D) * a.mlp_ratio);
  if (a.swiglu) {
    hidden = (int64_t(double(hidden) * 2.0 / 3.0) + 7) / 8 * 8;  // the reference's SwiGLU width rule
    fc1 = mlp->register_module("weights_in", torch::nn::Linear(D, 2 * hidden));
    fc2 = mlp->register_module("weights_out", torch::nn::Linear(hidden, D));
  } else {
    fc1 = mlp->register_module("fc1", torch::nn::Linear(D, hidden));
    fc2 = mlp->register_module("fc2", torch::nn::Linear(hidden, D));
  }
  layer_scale2 = register_module("layer_scale2", LayerScale(D));
}

torch::Tensor VitLayerImpl::forward(torch::Tensor x) {
  // x: [B, L, D]
  const int64_t B = x.size(0), L = x.size(1), D = x.size(2), dh = D / heads_;
  auto h = norm1(x);
  auto q = query(h).view({B, L, heads_, dh}), k = key(h).view({B, L, heads_, dh}), v = value(h).view({B, L, heads_, dh});
  auto attn = MultiHeadAttention(q, k, v, attention_kind);  // [B, L, D]
  x = x + layer_scale1(dense(attn));
  h = norm2(x);
  if (swiglu_) {
    auto parts = fc1(h).chunk(2, -1);
    h = fc2(torch::silu(parts[0]) * parts[1]);
  } else {
    h = fc2(torch::gelu(fc1(h)));
  }
  return x + layer_scale2(h);
}

TokenizerImpl::TokenizerImpl(const TokenizerArch& arch) : arch_(arch) {
  const int64_t D = arch.hidden;
  auto embeddings = register_module("embeddings", std::make_shared<Holder>());
  projection = embeddings->register_module("patch_embeddings", std::make_shared<Holder>())
                   ->register_module("projection", torch::nn::Conv2d(torch::nn::Conv2dOptions(3, D, arch.patch).stride(arch.patch)));
  if (arch.kind == pb::TokenizerConfig::DINOV2) {
    // Random initial values for the weight-free (test/demo) tokenizer, as the reference does.
    cls_token = embeddings->register_parameter("cls_token", torch::randn({1, 1, D}) * 0.02);
    mask_token = embeddings->register_parameter("mask_token", torch::zeros({1, D}));
    register_tokens = embeddings->register_parameter("register_tokens", torch::randn({1, arch.registers, D}) * 0.02);
    const int64_t g0 = arch.pretrained_grid;
    position_embeddings = embeddings->register_parameter("position_embeddings", torch::randn({1, g0 * g0 + 1, D}) * 0.02);
    auto list = torch::nn::ModuleList();
    for (int64_t i = 0; i < arch.layers; ++i) {
      layers_.push_back(VitLayer(arch));
      list->push_back(layers_.back());
    }
    register_module("encoder", std::make_shared<Holder>())->register_module("layer", list);
    layernorm = register_module("layernorm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({D}).eps(arch.eps)));
  }
  train(false);
}

void TokenizerImpl::train(bool) {
  torch::nn::Module::train(false);
  for (auto& p : parameters()) p.set_requires_grad(false);
}

torch::Tensor TokenizerImpl::PositionEmbeddings(int64_t gh, int64_t gw) {
  const int64_t g0 = arch_.pretrained_grid, D = arch_.hidden;
  if (gh == g0 && gw == g0) return position_embeddings;
  // As the reference: bicubic, align_corners = false, antialiased (37 -> 16 is a downsampling).
  auto patch = position_embeddings.narrow(1, 1, g0 * g0).reshape({1, g0, g0, D}).permute({0, 3, 1, 2});
  namespace F = torch::nn::functional;
  patch = F::interpolate(patch, F::InterpolateFuncOptions()
                                    .size(std::vector<int64_t>{gh, gw})
                                    .mode(torch::kBicubic)
                                    .align_corners(false)
                                    .antialias(true));
  patch = patch.permute({0, 2, 3, 1}).reshape({1, gh * gw, D});
  return torch::cat({position_embeddings.narrow(1, 0, 1), patch}, 1);
}

torch::Tensor TokenizerImpl::forward(const torch::Tensor& x) {
  // x: [B, 3, H, W] -> u: [B, P, D], P = (H / patch) * (W / patch)
  torch::NoGradGuard no_grad;
  const int64_t B = x.size(0), gh = x.size(2) / arch_.patch, gw = x.size(3) / arch_.patch;
  auto t = projection(x).flatten(2).transpose(1, 2);  // [B, P, D]
  if (arch_.kind == pb::TokenizerConfig::PATCH) return t;
  t = torch::cat({cls_token.expand({B, 1, arch_.hidden}), t}, 1) + PositionEmbeddings(gh, gw);
  t = torch::cat({t.narrow(1, 0, 1), register_tokens.expand({B, arch_.registers, arch_.hidden}), t.narrow(1, 1, gh * gw)}, 1);
  for (auto& layer : layers_) t = layer(t);
  t = layernorm(t);
  return t.narrow(1, 1 + arch_.registers, gh * gw).contiguous();  // drop class and register tokens
}

void TokenizerImpl::LoadSafetensors(const std::string& path) {
  auto file = SafetensorsFile::Open(path);
  // Checkpoints saved from a task model carry the base model under a prefix.
  std::string prefix;
  for (const auto& [name, t] : file->tensors())
    if (name.rfind("dinov2_with_registers.", 0) == 0) prefix = "dinov2_with_registers.";
  std::map<std::string, const TensorView*> in_file;
  for (const auto& [name, t] : file->tensors())
    if (prefix.empty() || name.rfind(prefix, 0) == 0) in_file[name.substr(prefix.size())] = &t;
  std::vector<std::string> missing, misshaped, unexpected;
  auto params = named_parameters(true);
  std::set<std::string> ours;
  for (const auto& item : params) {
    ours.insert(item.key());
    auto it = in_file.find(item.key());
    if (it == in_file.end()) {
      missing.push_back(item.key());
      continue;
    }
    const auto& shape = it->second->shape;
    if (shape != item.value().sizes().vec()) {
      misshaped.push_back(fmt::format("{} (file {}, model {})", item.key(), fmt::join(shape, "x"),
                                      fmt::join(item.value().sizes().vec(), "x")));
      continue;
    }
  }
  for (const auto& [name, t] : in_file)
    if (!ours.count(name)) unexpected.push_back(name);
  auto list = [](const std::vector<std::string>& v) {
    std::string s;
    for (size_t i = 0; i < v.size() && i < 8; ++i) s += (i ? ", " : "") + v[i];
    if (v.size() > 8) s += fmt::format(" and {} more", v.size() - 8);
    return s;
  };
  std::string problems;
  if (!missing.empty()) problems += fmt::format(" missing {}: {};", missing.size(), list(missing));
  if (!misshaped.empty()) problems += fmt::format(" mis-shaped {}: {};", misshaped.size(), list(misshaped));
  if (!unexpected.empty()) problems += fmt::format(" unexpected {}: {};", unexpected.size(), list(unexpected));
  GDLAM_CHECK(problems.empty(), "{}: does not match the configured tokenizer (hidden {}, {} layers, patch {}, {} registers):{}"
              " check model.tokenizer or put Hugging Face's config.json beside the weights", path, arch_.hidden,
              arch_.layers, arch_.patch, arch_.registers, problems);
  torch::NoGradGuard no_grad;
  for (auto& item : params) {
    const auto values = ToFloat32(*in_file.at(item.key()), path + ": " + item.key());
    item.value().copy_(torch::from_blob(const_cast<float*>(values.data()), item.value().sizes(), torch::kFloat));
  }
  spdlog::info("{}: loaded {} tokenizer tensors", path, params.size());
}

Tokenizer BuildFrozenTokenizer(const pb::Config& cfg, const std::string& weights_arg, TokenizerArch* arch) {
  const auto& t = cfg.model().tokenizer();
  const std::string weights = weights_arg.empty() ? t.weights() : weights_arg;
  *arch = ResolveTokenizerArch(t, cfg.data().image_size(), weights);
  Tokenizer tok(*arch);
  if (!weights.empty()) {
    GDLAM_CHECK(arch->kind == pb::TokenizerConfig::DINOV2, "{}: weights given but model.tokenizer.kind is PATCH", weights);
    tok->LoadSafetensors(weights);
  } else if (arch->kind == pb::TokenizerConfig::DINOV2) {
    spdlog::info("tokenizer: no weights given (--weights or model.tokenizer.weights): random DINOv2-shaped weights");
  }
  return tok;
}

std::pair<torch::Tensor, torch::Tensor> PairTokens(TokenizerImpl& t, const torch::Tensor& x_t, const torch::Tensor& x_t1,
                                                   const torch::Tensor& u_t, const torch::Tensor& u_t1) {
  GDLAM_ASSERT(u_t.defined() == u_t1.defined(), "cached tokens for one frame of the pair only");
  if (u_t.defined()) return {u_t, u_t1};
  const int64_t B = x_t.size(0);
  const auto u = t.forward(torch::cat({x_t, x_t1}, 0));
  return {u.narrow(0, 0, B), u.narrow(0, B, B)};
}

std::string TokenizerHashOf(TokenizerImpl& t) {
  uint32_t crc = 0;
  auto add = [&](const std::string& name, const torch::Tensor& v) {
    crc = Crc32c(name.data(), name.size(), crc);
    const auto sizes = v.sizes().vec();
    crc = Crc32c(sizes.data(), sizes.size() * sizeof(int64_t), crc);
    const auto c = v.detach().to(torch::kCPU, torch::kFloat).contiguous();
    crc = Crc32c(c.data_ptr(), size_t(c.numel()) * sizeof(float), crc);
  };
  for (const auto& p : t.named_parameters()) add(p.key(), p.value());
  for (const auto& b : t.named_buffers()) add(b.key(), b.value());
  return fmt::format("crc32c:{:08x}", crc);
}

}  // namespace gdlam::model
