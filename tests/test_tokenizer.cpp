// The DINOv2-with-registers tokenizer: Hugging Face parameter names, loading a model.safetensors
// the test writes, every mismatch named, config.json driving the architecture, frozen behaviour.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <set>

#include "common/error.h"        // UserError
#include "common/safetensors.h"  // WriteSafetensors
#include "model/tokenizer.h"     // Tokenizer, ResolveTokenizerArch

namespace gdlam::model {
namespace {

namespace fs = std::filesystem;

TokenizerArch Small(bool swiglu = false) {
  TokenizerArch a;
  a.hidden = 32;
  a.layers = 2;
  a.heads = 2;
  a.patch = 8;
  a.registers = 4;
  a.pretrained_grid = 6;  // 48 px pretrained, interpolated to the 32 px input (4x4 grid)
  a.swiglu = swiglu;
  a.image_size = 32;
  return a;
}

std::map<std::string, TensorToWrite> Dump(Tokenizer& t) {
  std::map<std::string, TensorToWrite> out;
  for (const auto& item : t->named_parameters()) {
    auto c = item.value().contiguous();
    out[item.key()] = {c.sizes().vec(), std::vector<float>(c.data_ptr<float>(), c.data_ptr<float>() + c.numel())};
  }
  return out;
}

fs::path Dir(const std::string& name) {
  auto d = fs::temp_directory_path() / ("gdlam_tok_" + name);
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

TEST(Tokenizer, UsesHuggingFaceParameterNames) {
  Tokenizer t(Small());
  std::set<std::string> names;
  for (const auto& item : t->named_parameters()) names.insert(item.key());
  for (const char* n : {"embeddings.cls_token", "embeddings.mask_token", "embeddings.register_tokens",
                        "embeddings.position_embeddings", "embeddings.patch_embeddings.projection.weight",
                        "encoder.layer.0.norm1.weight", "encoder.layer.0.attention.attention.query.weight",
                        "encoder.layer.0.attention.attention.key.bias", "encoder.layer.1.attention.output.dense.weight",
                        "encoder.layer.1.layer_scale1.lambda1", "encoder.layer.1.layer_scale2.lambda1",
                        "encoder.layer.0.mlp.fc1.weight", "encoder.layer.1.mlp.fc2.bias", "layernorm.weight"})
    EXPECT_TRUE(names.count(n)) << n;
  Tokenizer g(Small(true));  // SwiGLU (ViT-g) names and the reference's width rule
  bool has = false;
  for (const auto& item : g->named_parameters())
    if (item.key() == "encoder.layer.0.mlp.weights_in.weight") {
      has = true;
      EXPECT_EQ(item.value().size(0), 2 * ((int64_t(32 * 4 * 2 / 3) + 7) / 8 * 8));
    }
  EXPECT_TRUE(has);
}

TEST(Tokenizer, LoadsWeightsByNameAndDropsClassAndRegisters) {
  const auto dir = Dir("load");
  torch::manual_seed(1);
  Tokenizer a(Small());
  WriteSafetensors((dir / "model.safetensors").string(), Dump(a));
  torch::manual_seed(2);
  Tokenizer b(Small());
  auto x = torch::randn({2, 3, 32, 32});
  EXPECT_FALSE(torch::allclose(a(x), b(x)));
  b->LoadSafetensors((dir / "model.safetensors").string());
  auto ua = a(x), ub = b(x);
  EXPECT_TRUE(torch::equal(ua, ub));
  EXPECT_EQ(ua.sizes(), (std::vector<int64_t>{2, 16, 32}));  // 4x4 patch tokens only
  EXPECT_FALSE(ua.requires_grad());
  b->train(true);  // stays frozen
  EXPECT_FALSE(b->is_training());
}

TEST(Tokenizer, NamesEveryMissingUnexpectedAndMisshapedTensor) {
  const auto dir = Dir("bad");
  Tokenizer a(Small());
  auto w = Dump(a);
  w.erase("encoder.layer.1.mlp.fc2.bias");
  w["encoder.layer.0.extra.weight"] = {{2}, {1, 2}};
  w["layernorm.weight"] = {{31}, std::vector<float>(31, 1.0f)};
  WriteSafetensors((dir / "model.safetensors").string(), w);
  try {
    a->LoadSafetensors((dir / "model.safetensors").string());
    FAIL() << "a mismatched file loaded";
  } catch (const UserError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("missing 1: encoder.layer.1.mlp.fc2.bias"), std::string::npos) << m;
    EXPECT_NE(m.find("unexpected 1: encoder.layer.0.extra.weight"), std::string::npos) << m;
    EXPECT_NE(m.find("mis-shaped 1: layernorm.weight (file 31, model 32)"), std::string::npos) << m;
  }
  std::ofstream(dir / "trunc.safetensors") << "12345";
  EXPECT_THROW(a->LoadSafetensors((dir / "trunc.safetensors").string()), UserError);
}

TEST(Tokenizer, ConfigJsonBesideTheWeightsSetsTheArchitecture) {
  const auto dir = Dir("json");
  std::ofstream(dir / "config.json") << R"({"hidden_size": 48, "num_hidden_layers": 3, "num_attention_heads": 3,
    "patch_size": 8, "num_register_tokens": 2, "mlp_ratio": 2, "use_swiglu_ffn": false, "layer_norm_eps": 1e-6,
    "image_size": 64, "hidden_act": "gelu"})";
  pb::TokenizerConfig cfg;  // defaults: ViT-L
  const auto arch = ResolveTokenizerArch(cfg, 32, (dir / "model.safetensors").string());
  EXPECT_EQ(arch.hidden, 48);
  EXPECT_EQ(arch.layers, 3);
  EXPECT_EQ(arch.registers, 2);
  EXPECT_EQ(arch.pretrained_grid, 8);
  EXPECT_DOUBLE_EQ(arch.mlp_ratio, 2);
  std::ofstream(dir / "config.json") << "{ not json";
  EXPECT_THROW(ResolveTokenizerArch(cfg, 32, (dir / "model.safetensors").string()), UserError);
}

}  // namespace
}  // namespace gdlam::model
