// AdamW and its weight-decay groups (issue 9): which tensors decay, a tensor with no gradient
// and no decay stays bit-identical, a decayed one shrinks by (1 - lr wd) per step, and a decayed
// step with a gradient is PyTorch's AdamW. The sharded optimizer's arithmetic is the replicated
// one's, bit for bit, and its moments survive a gather and a reload.
#include <gtest/gtest.h>

#include <cmath>
#include <set>

#include "config/config.h"       // config::Load
#include "model/gdlam_model.h"   // GdlamModel
#include "model/weight_decay.h"  // DecayedParameters
#include "worker/adamw.h"        // AdamW
#include "worker/communicator.h"  // MakeLocalCommunicator
#include "worker/grad_buckets.h"  // GradBuckets
#include "worker/sharded_adamw.h" // ShardedAdamW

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

TEST(ShardedAdamW, OneWorkerIsTheReplicatedOptimizerBitForBit) {
  // On one worker the shard is everything, cut by the 4 MB pieces: the update, the clipping
  // scale and the all-gather must reproduce AdamW exactly (the tensor of 2^20 + 3 floats spans
  // two pieces, so a segment boundary falls inside it).
  torch::manual_seed(3);
  auto comm = MakeLocalCommunicator();
  const std::vector<std::vector<int64_t>> shapes = {{5, 3}, {int64_t(GradBuckets::kPiece) + 3}, {7}};
  std::vector<torch::Tensor> a, b;
  std::vector<std::pair<std::string, torch::Tensor>> na, nb;
  for (size_t i = 0; i < shapes.size(); ++i) {
    a.push_back(torch::randn(shapes[i]).requires_grad_(true));
    b.push_back(a.back().detach().clone());
    na.emplace_back("t" + std::to_string(i), a.back());
    nb.emplace_back("t" + std::to_string(i), b.back());
  }
  const std::vector<bool> decay = {true, true, false};
  GradBuckets buckets(a, 0.5, comm.get(), /*shard=*/true);
  ShardedAdamW sharded(na, 0.9, 0.999, 1e-8, 1e-2, decay, &buckets, comm.get());
  AdamW ref(nb, 0.9, 0.999, 1e-8, 1e-2, decay);
  for (int step = 0; step < 4; ++step) {
    std::vector<torch::Tensor> coef;
    for (auto& p : a) {
      coef.push_back(torch::randn(p.sizes()));
      if (p.grad().defined()) p.mutable_grad().zero_();
    }
    buckets.BeginBackward(true);
    torch::Tensor loss = torch::zeros({});
    for (size_t i = 0; i < a.size(); ++i) loss = loss + (a[i] * a[i] * coef[i]).sum();
    loss.backward();
    buckets.FinishBackward();
    double sq = 0;
    for (size_t i = 0; i < b.size(); ++i) {
      b[i].mutable_grad() = (2 * b[i] * coef[i]).clone();
      sq += b[i].grad().pow(2).sum(torch::kDouble).item<double>();
    }
    // Float sums per segment (cascaded, <= 2^20 terms: ~20 roundings of 2^-24) against double.
    EXPECT_NEAR(sharded.GradSquaredNorm(), sq, 2e-6 * sq);
    sharded.ScaleGrad(0.5);
    for (auto& p : b) p.mutable_grad().mul_(0.5);
    sharded.Step(1e-2);
    ref.Step(1e-2);
    for (size_t i = 0; i < a.size(); ++i) ASSERT_TRUE(torch::equal(a[i].detach(), b[i])) << "tensor " << i << ", step " << step;
  }
  std::vector<torch::Tensor> m, v;
  sharded.GatherMoments(&m, &v);
  ASSERT_EQ(m.size(), 3u);
  for (size_t i = 0; i < m.size(); ++i) {
    EXPECT_TRUE(torch::equal(m[i], ref.exp_avg()[i])) << i;
    EXPECT_TRUE(torch::equal(v[i], ref.exp_avg_sq()[i])) << i;
  }
  // Reloaded into a fresh optimizer, the same moments come back out.
  ShardedAdamW again(na, 0.9, 0.999, 1e-8, 1e-2, decay, &buckets, comm.get());
  again.LoadMoments(m, v);
  std::vector<torch::Tensor> m2, v2;
  again.GatherMoments(&m2, &v2);
  for (size_t i = 0; i < m.size(); ++i) EXPECT_TRUE(torch::equal(m2[i], m[i]) && torch::equal(v2[i], v[i])) << i;
  EXPECT_EQ(again.state_bytes(), 2 * sizeof(float) * size_t(15 + GradBuckets::kPiece + 3 + 7));
}

// The device-memory path of the gradient buckets (NCCL on a GPU) with a stand-in reducer on the
// CPU: it records each collective it is asked for. The buckets are enqueued once each, in bucket
// order (the reverse of the parameters'), however backward orders the gradients, with one join
// after the last; with one worker (the sum of one is the identity) the .grads are those of the
// host path, bit for bit, over two micro-batches.
class RecordingReducer final : public DeviceReducer {
 public:
  void AllreduceSum(float* data, size_t n) override { calls.emplace_back(data, n); }
  void JoinCurrentStream() override { joins.push_back(calls.size()); }
  double LastSeconds() override { return 0; }
  std::vector<std::pair<float*, size_t>> calls;
  std::vector<size_t> joins;
};

TEST(GradBuckets, TheDeviceReducerGetsEveryBucketOnceInOrderAndTheHostPathsGradients) {
  torch::manual_seed(4);
  auto comm = MakeLocalCommunicator();
  const std::vector<std::vector<int64_t>> shapes = {{300}, {200}, {100}, {250}, {50}};  // floats
  std::vector<torch::Tensor> host, dev;
  for (const auto& s : shapes) {
    host.push_back(torch::randn(s).requires_grad_(true));
    dev.push_back(host.back().detach().clone().requires_grad_(true));
  }
  const double mb = 400.0 * 4 / (1024 * 1024);  // buckets of up to 400 floats
  GradBuckets on_host(host, mb, comm.get());
  RecordingReducer reducer;
  GradBuckets on_device(dev, mb, comm.get(), false, &reducer);
  ASSERT_EQ(on_device.num_buckets(), on_host.num_buckets());
  ASSERT_GE(on_device.num_buckets(), 3);
  const auto coef = [&](size_t i, int k) { return torch::full(shapes[i], double(k + 1) * 0.5 + double(i)); };
  for (auto* ps : {&host, &dev}) {
    auto& b = ps == &host ? on_host : on_device;
    for (int k = 0; k < 2; ++k) {  // two micro-batches: communicate on the last
      b.BeginBackward(k == 1);
      // Parameter 2 reaches backward first and parameter 4 not at all (its gradient is zero).
      torch::Tensor loss = ((*ps)[2] * (*ps)[2] * coef(2, k)).sum() * 3;
      for (size_t i : {0, 1, 3}) loss = loss + ((*ps)[i] * coef(i, k)).sum();
      loss.backward();
    }
    b.FinishBackward();
  }
  // One call per bucket, in the flat buffer's order (its offsets grow), and one join after all.
  ASSERT_EQ(int(reducer.calls.size()), on_device.num_buckets());
  size_t covered = 0;
  for (size_t k = 0; k < reducer.calls.size(); ++k) {
    if (k > 0) {
      EXPECT_EQ(reducer.calls[k].first, reducer.calls[k - 1].first + reducer.calls[k - 1].second) << k;
    }
    covered += reducer.calls[k].second;
  }
  EXPECT_EQ(covered, size_t(300 + 200 + 100 + 250 + 50));
  EXPECT_EQ(reducer.joins, (std::vector<size_t>{reducer.calls.size()}));
  for (size_t i = 0; i < shapes.size(); ++i) {
    EXPECT_TRUE(torch::equal(dev[i].grad(), host[i].grad())) << "parameter " << i;
  }
  EXPECT_TRUE(torch::equal(dev[4].grad(), torch::zeros({50})));
}

}  // namespace
}  // namespace gdlam::worker
