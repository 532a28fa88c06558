// Config parsing (issue 2): every preset loads; each user mistake is one error naming the file,
// line and field.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "common/error.h"   // UserError
#include "config/config.h"  // config::Load, config::LoadFromString

namespace gdlam {
namespace {

namespace fs = std::filesystem;
const std::string kSrc = GDLAM_SOURCE_DIR;

std::string ErrorOf(const std::string& text, const std::vector<std::string>& overrides = {}) {
  try {
    config::LoadFromString(text, "bad.pbtxt", overrides);
  } catch (const UserError& e) {
    return e.what();
  }
  return "";
}

TEST(Config, EveryPresetAndAblationLoads) {
  int n = 0;
  for (const auto& dir : {kSrc + "/configs", kSrc + "/configs/ablations"})
    for (const auto& e : fs::directory_iterator(dir))
      if (e.path().extension() == ".pbtxt") {
        SCOPED_TRACE(e.path().string());
        EXPECT_NO_THROW(config::Load(e.path().string()));
        ++n;
      }
  EXPECT_GE(n, 17);  // smoke, paper, bench + 14 ablation rows
}

TEST(Config, PaperMatchesTableMainHyperparameters) {
  const auto c = config::Load(kSrc + "/configs/paper.pbtxt");
  EXPECT_EQ(c.model().num_groups(), 4);
  EXPECT_EQ(c.model().latent_dim(), 32);
  EXPECT_EQ(c.model().tokens_per_group(), 1);
  EXPECT_EQ(c.model().tokenizer().hidden_size(), 1024);  // ViT-L
  EXPECT_EQ(c.model().tokenizer().num_layers(), 24);
  EXPECT_EQ(c.model().delta_encoder().depth(), 6);
  EXPECT_EQ(c.model().grouped_encoder().depth(), 6);
  EXPECT_EQ(c.model().predictor().depth(), 12);
  EXPECT_EQ(c.train().batch_size(), 64);
  EXPECT_DOUBLE_EQ(c.train().lr(), 2e-4);
  EXPECT_DOUBLE_EQ(c.train().weight_decay(), 1e-2);
  EXPECT_DOUBLE_EQ(c.train().grad_clip(), 1.0);
  EXPECT_EQ(c.train().steps(), 430000);
  EXPECT_DOUBLE_EQ(c.loss().beta_kl().start(), 1e-4);
  EXPECT_DOUBLE_EQ(c.loss().beta_kl().end(), 1e-3);
  EXPECT_DOUBLE_EQ(c.loss().lambda_mx().end(), 0.1);
  EXPECT_DOUBLE_EQ(c.loss().lambda_orth().end(), 0.1);
  EXPECT_DOUBLE_EQ(c.loss().lambda_gs().end(), 0.05);
  EXPECT_DOUBLE_EQ(c.loss().lambda_ge().end(), 0.05);
}

TEST(Config, AblationChangesOnlyItsRow) {
  const auto base = config::Load(kSrc + "/configs/paper.pbtxt");
  const auto x2 = config::Load(kSrc + "/configs/ablations/weights_x2.pbtxt");
  EXPECT_DOUBLE_EQ(x2.loss().lambda_mx().end(), 0.2);
  EXPECT_EQ(x2.loss().lambda_mx().end_step(), base.loss().lambda_mx().end_step());  // merged, not replaced
  EXPECT_EQ(x2.model().predictor().depth(), 12);
  const auto g8 = config::Load(kSrc + "/configs/ablations/groups_8.pbtxt");
  EXPECT_EQ(g8.model().num_groups(), 8);
  EXPECT_EQ(g8.train().batch_size(), 64);
}

TEST(Config, OverridesSetFieldsByPath) {
  const auto c = config::LoadFromString("model { num_groups: 4 }", "x.pbtxt",
                                        {"model.num_groups=8", "data.path=/tmp/d", "train.lr=1e-3",
                                         "model.tokenizer.kind=PATCH", "train.steps=7"});
  EXPECT_EQ(c.model().num_groups(), 8);
  EXPECT_EQ(c.data().path(), "/tmp/d");
  EXPECT_DOUBLE_EQ(c.train().lr(), 1e-3);
  EXPECT_EQ(c.model().tokenizer().kind(), pb::TokenizerConfig::PATCH);
  EXPECT_EQ(c.train().steps(), 7);
}

TEST(Config, MisspeltFieldNamesFileLineAndField) {
  const auto e = ErrorOf("model {\n  num_groups: 4\n  num_grups: 8\n}\n");
  EXPECT_NE(e.find("bad.pbtxt:3:"), std::string::npos) << e;
  EXPECT_NE(e.find("num_grups"), std::string::npos) << e;
}

TEST(Config, WrongTypeNamesLine) {
  const auto e = ErrorOf("train {\n  steps: \"many\"\n}\n");
  EXPECT_NE(e.find("bad.pbtxt:2:"), std::string::npos) << e;
}

TEST(Config, OutOfRangeValuesNameFileLineAndField) {
  auto e = ErrorOf("data { stride: 1 }\nmodel {\n  num_groups: 0\n}\n");
  EXPECT_NE(e.find("bad.pbtxt:3: model.num_groups = 0, expected >= 1"), std::string::npos) << e;
  e = ErrorOf("train { lr: -0.1 }");
  EXPECT_NE(e.find("bad.pbtxt:1: train.lr = -0.1, expected > 0"), std::string::npos) << e;
  e = ErrorOf("\n\ndata { stride: 0 }");
  EXPECT_NE(e.find("bad.pbtxt:3: data.stride = 0"), std::string::npos) << e;
  e = ErrorOf("loss { anti_leak_p: 1.5 }");
  EXPECT_NE(e.find("loss.anti_leak_p = 1.5, expected <= 1"), std::string::npos) << e;
  e = ErrorOf("data { path: \"\" }");
  EXPECT_NE(e.find("data.path must not be empty"), std::string::npos) << e;
}

TEST(Config, OverrideErrorsNameTheOverride) {
  auto e = ErrorOf("", {"model.num_groups=abc"});
  EXPECT_NE(e.find("--set model.num_groups=abc"), std::string::npos) << e;
  e = ErrorOf("", {"model.num_grups=4"});
  EXPECT_NE(e.find("has no field 'num_grups'"), std::string::npos) << e;
  e = ErrorOf("", {"model=4"});
  EXPECT_NE(e.find("is a section"), std::string::npos) << e;
  e = ErrorOf("", {"model.num_groups"});
  EXPECT_NE(e.find("expected FIELD=VALUE"), std::string::npos) << e;
  e = ErrorOf("", {"model.num_groups=0"});
  EXPECT_NE(e.find("--set model.num_groups=0: model.num_groups = 0"), std::string::npos) << e;
}

TEST(Config, RelationsBetweenFields) {
  auto e = ErrorOf("model { num_groups: 2 static_group: 2 }");
  EXPECT_NE(e.find("model.static_group = 2"), std::string::npos) << e;
  e = ErrorOf("data { image_size: 100 } model { tokenizer { patch_size: 14 } }");
  EXPECT_NE(e.find("data.image_size = 100 is not a multiple"), std::string::npos) << e;
  e = ErrorOf("model { predictor { width: 100 num_heads: 3 } }");
  EXPECT_NE(e.find("model.predictor.width = 100 is not divisible"), std::string::npos) << e;
}

// Issue 9: the weights' config.json is applied before validation, so a patch-14 checkpoint at
// 70 px loads although the config says patch 8; an error names where each value came from.
TEST(Config, TokenizerConfigJsonIsAppliedBeforeValidation) {
  const auto dir = fs::temp_directory_path() / "gdlam_cfg_hf_json";
  fs::create_directories(dir);
  std::ofstream(dir / "config.json") << R"({"hidden_size": 384, "num_hidden_layers": 12, "num_attention_heads": 6,
    "patch_size": 14, "num_register_tokens": 4, "mlp_ratio": 4, "use_swiglu_ffn": false, "layer_norm_eps": 1e-6,
    "image_size": 518, "hidden_act": "gelu"})";
  const std::string weights = (dir / "model.safetensors").string();
  const std::string smoke = kSrc + "/configs/smoke.pbtxt";
  const auto c = config::Load(smoke, {"data.image_size=70"}, weights);
  EXPECT_EQ(c.model().tokenizer().patch_size(), 14);
  EXPECT_EQ(c.model().tokenizer().hidden_size(), 384);
  EXPECT_EQ(c.model().tokenizer().num_layers(), 12);
  EXPECT_EQ(c.model().tokenizer().pretrained_grid(), 37);
  // model.tokenizer.weights is looked at when no --weights is given.
  EXPECT_EQ(config::Load(smoke, {"data.image_size=70", "model.tokenizer.weights=" + weights}).model().tokenizer().patch_size(), 14);
  // Without the weights the config's own patch 8 is checked, and 70 px is refused.
  EXPECT_THROW(config::Load(smoke, {"data.image_size=70"}), UserError);
  try {
    config::Load(smoke, {"data.image_size=64"}, weights);
    FAIL() << "64 px accepted with patch 14";
  } catch (const UserError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("--set data.image_size=64: data.image_size = 64 is not a multiple of model.tokenizer.patch_size = 14"),
              std::string::npos) << m;
    EXPECT_NE(m.find("(from " + (dir / "config.json").string() + ": patch_size)"), std::string::npos) << m;
  }
  // A PATCH tokenizer has no Hugging Face config: config.json is not read.
  EXPECT_EQ(config::Load(smoke, {"model.tokenizer.kind=PATCH"}, weights).model().tokenizer().patch_size(), 8);
  std::ofstream(dir / "config.json") << R"({"patch_size": "fourteen"})";
  try {
    config::Load(smoke, {}, weights);
    FAIL() << "a string patch_size accepted";
  } catch (const UserError& e) {
    EXPECT_NE(std::string(e.what()).find("config.json: field 'patch_size' is not an integer"), std::string::npos) << e.what();
  }
}

TEST(Config, MissingFileAndBaseCycle) {
  EXPECT_THROW(config::Load("/nonexistent/x.pbtxt"), UserError);
  const auto dir = fs::temp_directory_path() / "gdlam_cfg_cycle";
  fs::create_directories(dir);
  std::ofstream(dir / "a.pbtxt") << "base: \"a.pbtxt\"\n";
  try {
    config::Load((dir / "a.pbtxt").string());
    FAIL() << "cycle not detected";
  } catch (const UserError& e) {
    EXPECT_NE(std::string(e.what()).find("cycle"), std::string::npos) << e.what();
  }
}

TEST(Config, ToTextRoundTrips) {
  const auto c = config::Load(kSrc + "/configs/smoke.pbtxt", {"train.seed=5"});
  const auto text = config::ToText(c);
  EXPECT_NE(text.find("layer_norm_eps"), std::string::npos);  // defaults written out
  const auto back = config::LoadFromString(text, "roundtrip");
  EXPECT_EQ(back.train().seed(), 5u);
  EXPECT_EQ(back.model().num_groups(), c.model().num_groups());
  EXPECT_EQ(back.data().stride(), c.data().stride());
}

}  // namespace
}  // namespace gdlam
