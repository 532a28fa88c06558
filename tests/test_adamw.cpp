// AdamW and its weight-decay groups (issue 9): which tensors decay, a tensor with no gradient
// and no decay stays bit-identical, a decayed one shrinks by (1 - lr wd) per step, and a decayed
// step with a gradient is PyTorch's AdamW.
#include <gtest/gtest.h>

#include <cmath>
#include <set>

#include "config/config.h"       // config::Load
#include "model/gdlam_model.h"   // GdlamModel
#include "model/weight_decay.h"  // DecayedParameters
#include "worker/adamw.h"        // AdamW

namespace gdlam::worker {
namespace {

const std::string kSrc = GDLAM_SOURCE_DIR;

TEST(AdamW, ATensorWithNoGradientAndNoDecayStaysBitIdentical) {
  torch::manual_seed(0);
  auto kept = torch::randn({5, 3}), decayed = kept.clone();
  kept.mutable_grad() = torch::zeros_like(kept);
  decayed.mutable_grad() = torch::zeros_like(decayed);
  const auto start = kept.clone();
  AdamW opt({{"kept", kept}, {"decayed", decayed}}, 0.9, 0.999, 1e-8, 1e-2, {false, true});
  const int steps = 5000;
  for (int i = 0; i < steps; ++i) opt.Step(1e-3);
  EXPECT_TRUE(torch::equal(kept, start));
  // Decoupled decay alone: p (1 - lr wd)^steps, with the factor as the float32 multiply sees it;
  // each of the `steps` float products rounds by at most 2^-24 relative.
  const double factor = std::pow(double(float(1 - 1e-3 * 1e-2)), steps);
  const auto expect = start.to(torch::kDouble) * factor;
  const auto bound = expect.abs() * (steps * std::ldexp(1.0, -24));
  EXPECT_TRUE(((decayed.to(torch::kDouble) - expect).abs() <= bound).all().item<bool>())
      << "largest error " << (decayed.to(torch::kDouble) - expect).abs().max().item<double>();
  EXPECT_LT(factor, 0.96);  // the decay is visible at this step count
}

TEST(AdamW, ADecayedStepIsPyTorchsAdamW) {
  torch::manual_seed(1);
  auto a = torch::randn({4, 6}), b = a.clone().requires_grad_(true);
  AdamW ours({{"w", a}}, 0.9, 0.999, 1e-8, 1e-2);
  torch::optim::AdamW ref({b}, torch::optim::AdamWOptions(1e-2).weight_decay(1e-2));
  for (int i = 0; i < 20; ++i) {
    const auto g = torch::randn({4, 6});
    a.mutable_grad() = g.clone();
    b.mutable_grad() = g.clone();
    ours.Step(1e-2);
    ref.step();
  }
  EXPECT_LT((a - b.detach()).abs().max().item<double>(), 1e-6);
}

TEST(AdamW, OnlyWeightMatricesDecayByDefault) {
  const auto cfg = config::Load(kSrc + "/configs/smoke.pbtxt");
  model::GdlamModel m(cfg);
  std::set<std::string> decayed, kept;
  for (const auto& [name, d] : model::DecayedParameters(*m, false)) (d ? decayed : kept).insert(name);
  for (const char* name : {"predictor.gate.w1", "predictor.gate.w3", "predictor.blocks.0.ada_ln.weight",
                           "predictor.blocks.0.cross.wv", "predictor.blocks.0.group_mod_w", "grouped_encoder.head_weight",
                           "delta_encoder.compress_conv.weight", "pixel_decoder.to_pixels.weight"})
    EXPECT_TRUE(decayed.count(name)) << name;
  // The gate's final bias starts at -4 (every gate closed): it must not drift toward 0 by decay.
  for (const char* name : {"predictor.gate.b3", "predictor.gate.b1", "predictor.blocks.0.cross.bv",
                           "predictor.blocks.0.group_mod_b", "grouped_encoder.head_bias", "grouped_encoder.queries",
                           "grouped_encoder.prefix", "grouped_encoder.temporal", "predictor.out_norm.weight",
                           "predictor.out_norm.bias", "delta_encoder.layers.0.ls1.lambda1",
                           "pixel_decoder.to_pixels.bias", "delta_encoder.compress_conv.bias"})
    EXPECT_TRUE(kept.count(name)) << name;
  for (const auto& name : decayed) EXPECT_EQ(name.find("tokenizer."), std::string::npos) << "frozen but listed: " << name;
  for (const auto& [name, d] : model::DecayedParameters(*m, true)) EXPECT_TRUE(d) << name;  // train.decay_all
}

}  // namespace
}  // namespace gdlam::worker
