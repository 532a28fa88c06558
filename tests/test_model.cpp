// The GDLAM model (issue 3): identity at initialisation, each loss on hand-computed values,
// group isolation, the batched group attention against a loop, shapes for N in {1, 2, 4, 8}
// and both tokenizer kinds, and gradient flow on the smoke config.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <map>

#include "common/error.h"        // UserError
#include "config/config.h"       // config::Load, config::LoadFromString
#include "model/device.h"        // ParseDeviceFlag, ChooseWorkerDevice
#include "model/gdlam_model.h"   // GdlamModel
#include "model/losses.h"        // Loss*
#include "model/profile.h"       // MemoryCounter, FlopCounter, OpProfiler
#include "common/safetensors.h"  // WriteSafetensors

#include <filesystem>
#include <thread>

#include <ATen/ThreadLocalState.h>  // ThreadLocalState: what LibTorch hands its autograd threads

namespace gdlam::model {
namespace {

const std::string kSrc = GDLAM_SOURCE_DIR;

pb::Config Smoke(const std::vector<std::string>& overrides = {}) {
  return config::Load(kSrc + "/configs/smoke.pbtxt", overrides);
}

torch::Tensor Images(int64_t B, int64_t size, int seed) {
  torch::manual_seed(seed);
  return torch::randn({B, 3, size, size});
}

double Scalar(const torch::Tensor& t) { return t.item<double>(); }

// Every term on, at the end values of Table "Main hyperparameters".
LossWeights AllTermsOn() {
  LossWeights w;
  w.beta_kl = 1e-3, w.lambda_mx = 0.1, w.lambda_gs = 0.05, w.lambda_ge = 0.05, w.lambda_orth = 0.1;
  return w;
}

TEST(Model, DeltaEncoderStartsAsLayerNormOfTheFrozenTokens) {
  torch::manual_seed(0);
  DeltaEncoder enc(DeltaEncoderOptions(64, 32, 8).depth(2).heads(2));
  auto u = torch::randn({2, 64, 64});
  auto z = enc->Fuse(u);
  auto ln = torch::layer_norm(u, {64});
  EXPECT_TRUE(torch::equal(z, ln)) << "max diff " << (z - ln).abs().max().item<float>();
  auto c = enc->Compress(z);
  EXPECT_EQ(c.sizes(), (std::vector<int64_t>{2, 64, 32}));
  EXPECT_LT((c.norm(2, -1) - 1).abs().max().item<float>(), 1e-5);  // on the unit sphere
}

// Appendix D: "its patch tokens are l2-normalized onto the hypersphere": at initialisation the
// FiLM fuse is LN of the delta encoder's input, so z_t = LN(u_t / ||u_t||) with the switch on
// (the default) and LN(u_t) with it off; Tokenize itself stays the raw tokenizer output.
TEST(Model, FrozenTokensAreL2NormalisedBeforeTheDeltaEncoder) {
  torch::NoGradGuard no_grad;
  std::vector<torch::Tensor> z;
  for (const char* on : {"true", "false"}) {
    torch::manual_seed(0);
    GdlamModel m(Smoke({std::string("model.tokenizer.l2_normalize=") + on}));
    m->eval();
    const auto x = Images(2, 64, 3), x1 = Images(2, 64, 4);
    const auto u = m->Tokenize(x);  // [2, 64, 64]
    const auto unit = u / u.norm(2, -1, true);
    const auto expect = torch::layer_norm(std::string(on) == "true" ? unit : u, {64});
    z.push_back(m->EncodeFrames(x, x1).first.z);
    EXPECT_LT((z.back() - expect).abs().max().item<float>(), 1e-5) << "l2_normalize=" << on;
  }
  // LN is scale-invariant but for its eps (1e-5 against a per-unit variance of 1/64): the two
  // differ by about 3e-4 of z, well above the tolerance above.
  EXPECT_GT((z[0] - z[1]).abs().max().item<float>(), 5e-5);
}

TEST(Model, PredictorStartsAsTheIdentityWithClosedGates) {
  torch::manual_seed(1);
  GroupedPredictor pred(GroupedPredictorOptions(32, 4, 8).width(64).depth(2).heads(2).gate(SpatialGateOptions(4, 32, 8).hidden(16)));
  auto z = torch::nn::functional::normalize(torch::randn({3, 64, 32}), torch::nn::functional::NormalizeFuncOptions().dim(-1));
  auto a = torch::nn::functional::normalize(torch::randn({3, 4, 1, 32}), torch::nn::functional::NormalizeFuncOptions().dim(-1));
  auto out = pred(z, a);
  auto renorm = torch::nn::functional::normalize(z, torch::nn::functional::NormalizeFuncOptions().dim(-1).eps(1e-6));
  EXPECT_TRUE(torch::equal(out.z, renorm));
  EXPECT_LT(out.gates.max().item<float>(), 0.05);  // sigmoid(-4) = 0.018
  EXPECT_EQ(out.gates.sizes(), (std::vector<int64_t>{3, 4, 64}));
}

TEST(Model, CodeFreeGlobalConditionRoutesEveryGroupThroughItsGate) {
  // model.predictor.global_condition: with every gate shut exactly (final bias -1e4, sigmoid 0),
  // a CODE_FREE predictor's output cannot depend on the code; with CONCAT (the default) and MEAN
  // the AdaLN path reaches every token ungated and it does. With open gates CODE_FREE does too.
  using GC = GroupedPredictorOptions::GlobalCondition;
  auto unit = [](torch::Tensor t) {
    return torch::nn::functional::normalize(t, torch::nn::functional::NormalizeFuncOptions().dim(-1));
  };
  auto z = unit(torch::randn({3, 64, 32}));
  auto a1 = unit(torch::randn({3, 4, 1, 32})), a2 = unit(torch::randn({3, 4, 1, 32}));
  auto responds = [&](GC gc, double gate_bias) {
    torch::manual_seed(3);
    GroupedPredictor pred(GroupedPredictorOptions(32, 4, 8).width(64).depth(2).heads(2).global_condition(gc).gate(
        SpatialGateOptions(4, 32, 8).hidden(16).init_bias(gate_bias)));
    EXPECT_EQ(pred->agc_proj.is_empty(), gc == GC::kCodeFree);
    torch::NoGradGuard g;
    pred->out_proj->weight.normal_(0, 0.1);  // leave the identity, so the stream is seen
    return !torch::allclose(pred(z, a1).z, pred(z, a2).z, 1e-5, 1e-6);
  };
  EXPECT_TRUE(responds(GC::kConcat, -1e4)) << "CONCAT: the AdaLN path should reach the tokens";
  EXPECT_TRUE(responds(GC::kMean, -1e4)) << "MEAN: the AdaLN path should reach the tokens";
  EXPECT_FALSE(responds(GC::kCodeFree, -1e4)) << "CODE_FREE: shut gates must block the code";
  EXPECT_TRUE(responds(GC::kCodeFree, 0)) << "CODE_FREE: open gates must pass the code";
  // The config switch reaches the model.
  GdlamModel m(Smoke({"model.predictor.global_condition=CODE_FREE"}));
  EXPECT_TRUE(m->predictor->agc_proj.is_empty());
  EXPECT_EQ(m->predictor->agc_const.size(0), m->predictor->options.width());
}

TEST(Losses, KlOfKnownGaussians) {
  // mu = (1, 0), logvar = (0, ln 2): 0.5 [(1 + 1 - 1 - 0) + (0 + 2 - 1 - ln 2)] = 1 - 0.5 ln 2
  auto mu = torch::tensor({1.0f, 0.0f}).view({1, 1, 1, 2});
  auto lv = torch::tensor({0.0f, float(std::log(2.0))}).view({1, 1, 1, 2});
  EXPECT_NEAR(Scalar(LossKlPerGroup(mu, lv)[0]), 1 - 0.5 * std::log(2.0), 1e-6);
  EXPECT_NEAR(Scalar(LossKlPerGroup(torch::zeros({4, 3, 1, 5}), torch::zeros({4, 3, 1, 5})).sum()), 0.0, 1e-7);
}

TEST(Losses, MutualExclusivityIsMeanSquaredCosine) {
  // (1,0), (0,1), (1,1): cos^2 = 0, 1/2, 1/2 -> 2/(3*2) * 1 = 1/3
  auto a = torch::tensor({1.0f, 0.0f, 0.0f, 1.0f, 1.0f, 1.0f}).view({1, 3, 1, 2});
  EXPECT_NEAR(Scalar(LossMx(a)), 1.0 / 3.0, 1e-6);
  EXPECT_EQ(Scalar(LossMx(torch::ones({2, 1, 1, 4}))), 0.0);  // N = 1
}

TEST(Losses, GroupAndGateSparsityAreL1Means) {
  auto a = torch::tensor({1.0f, -2.0f, 0.5f, 0.5f}).view({1, 2, 1, 2});  // ||.||_1 = 3 and 1
  EXPECT_NEAR(Scalar(LossGs(a)), 2.0, 1e-6);
  auto g = torch::tensor({0.2f, 0.4f, 0.6f, 1.0f}).view({1, 2, 2});  // 2.2 / (N P = 4)
  EXPECT_NEAR(Scalar(LossGe(g)), 0.55, 1e-6);
}

TEST(Losses, OrthogonalityIsSquaredInnerProductWithTheStaticGroup) {
  auto a = torch::tensor({1.0f, 0.0f, 0.5f, 0.5f, -2.0f, 1.0f}).view({1, 3, 1, 2});
  EXPECT_NEAR(Scalar(LossOrth(a, 0)), 0.25 + 4.0, 1e-6);   // <a0,a1>^2 + <a0,a2>^2
  EXPECT_NEAR(Scalar(LossOrth(a, 1)), 0.25 + 0.25, 1e-6);  // <a1,a0>^2 + <a1,a2>^2 = 0.25 + (-0.5)^2
  EXPECT_EQ(Scalar(LossOrth(a, -1)), 0.0);                 // no static group
}

TEST(Losses, LatentMseAndCosine) {
  auto pred = torch::tensor({1.0f, 0.0f, 1.0f, 0.0f}).view({1, 2, 2});
  auto target = torch::tensor({0.0f, 1.0f, 1.0f, 0.0f}).view({1, 2, 2});
  EXPECT_NEAR(Scalar(LossLatentMse(pred, target)), 0.5, 1e-6);  // (1 + 1 + 0 + 0) / 4
  EXPECT_NEAR(Scalar(LossLatentCos(pred, target)), 0.5, 1e-6);  // (1 - 0 + 1 - 1) / 2
  auto p = pred.clone().requires_grad_(true), t = target.clone().requires_grad_(true);
  LossLatentMse(p, t).backward();
  EXPECT_FALSE(t.grad().defined() && t.grad().abs().sum().item<float>() > 0);  // target is stop-gradient
}

TEST(Model, BatchedGroupCrossAttentionMatchesALoopOverGroups) {
  torch::manual_seed(3);
  const int64_t B = 2, P = 16, W = 32, N = 4, T = 2, d = 8, H = 4, dh = W / H;
  GroupCrossAttention ca(W, H, N, d, T);
  auto x = torch::randn({B, P, W}), a = torch::randn({B, N, T, d});
  auto fast = ca(x, a);
  double worst = 0;
  for (int64_t g = 0; g < N; ++g) {
    auto q = ca->query(x).view({B, P, H, dh});
    auto k = torch::matmul(a.select(1, g), ca->wk[g]).view({B, T, H, dh});
    auto v = (torch::matmul(a.select(1, g), ca->wv[g]) + ca->bv[g]).view({B, T, H, dh});
    auto ref = ca->out(MultiHeadAttention(q, k, v, AttentionKind::kMath));
    worst = std::max(worst, (fast.select(1, g) - ref).abs().max().item<double>());
  }
  std::printf("batched vs per-group loop: largest difference %.3g\n", worst);
  EXPECT_LT(worst, 1e-5);
  // tau = 1: attention over one key is the identity on its value, at every token.
  GroupCrossAttention one(W, H, N, d, 1);
  auto a1 = torch::randn({B, N, 1, d});
  auto got = one(x, a1);
  for (int64_t g = 0; g < N; ++g) {
    auto ref = one->out(torch::matmul(a1.select(1, g).select(1, 0), one->wv[g]) + one->bv[g]);  // [B, W]
    EXPECT_LT((got.select(1, g) - ref.unsqueeze(1)).abs().max().item<float>(), 1e-5);
  }
}

TEST(Model, GroupIsolationReachesOnlyTheGroupsOwnHead) {
  for (bool shared : {false, true}) {
    SCOPED_TRACE(shared ? "shared bottleneck" : "isolated heads");
    torch::manual_seed(4);
    GdlamModel m(Smoke({shared ? "model.ablation.shared_bottleneck=true" : "model.ablation.shared_bottleneck=false"}));
    m->train();
    auto lat = m->Encode(Images(2, 64, 1), Images(2, 64, 2));
    lat.a.select(1, 2).sum().backward();  // depends only on group 2's latent
    if (shared) {
      EXPECT_GT(m->grouped_encoder->shared_head->weight.grad().abs().sum().item<float>(), 0);
    } else {
      const auto g = m->grouped_encoder->head_weight.grad();
      for (int64_t k = 0; k < 4; ++k) {
        const float s = g[k].abs().sum().item<float>();
        if (k == 2) {
          EXPECT_GT(s, 0) << "group 2's own head got no gradient";
        } else {
          EXPECT_EQ(s, 0) << "group " << k << "'s head got gradient from group 2's latent";
        }
      }
    }
  }
}

TEST(Model, UniformGateAblationGivesOnes) {
  GdlamModel m(Smoke({"model.ablation.uniform_gate=true"}));
  auto a = torch::randn({2, 4, 1, 32});
  EXPECT_TRUE(torch::equal(m->Gates(torch::randn({2, 64, 32}), a), torch::ones({2, 4, 64})));
  GdlamModel nz(Smoke({"model.ablation.nonzero_gate_init=true"}));
  EXPECT_GT(nz->predictor->gate->w3.abs().sum().item<float>(), 0);
}

TEST(Model, CompetingGatesAreASoftmaxOverGroupsAndNoGroup) {
  // model.predictor.gate_competition: per cell softmax over [logit_1 .. logit_N, 0].
  SpatialGate competing(SpatialGateOptions(4, 32, 8).gate_grid(8).hidden(16).compete(true));
  auto a = torch::randn({2, 4, 1, 32});
  const torch::Tensor z;  // this gate reads no tokens
  auto gate = [&](const torch::Tensor& x) { return competing(x, z); };
  // At the init (zero final weights, bias -4): e^-4 / (1 + 4 e^-4) = 0.017065 everywhere.
  EXPECT_NEAR(gate(a).min().item<double>(), 0.017065, 1e-5);
  EXPECT_NEAR(gate(a).max().item<double>(), 0.017065, 1e-5);
  {
    torch::NoGradGuard g;
    competing->b3.zero_();
    competing->b3[0].fill_(2.0);  // group 0 logit 2, the others 0: e^2 / (e^2 + 4) and 1 / (e^2 + 4)
  }
  auto m = gate(a);
  EXPECT_NEAR(m.select(1, 0).mean().item<double>(), 0.648786, 1e-5);
  EXPECT_NEAR(m.select(1, 2).mean().item<double>(), 0.087803, 1e-5);
  {
    torch::NoGradGuard g;
    competing->w3.normal_(0, 3.0);  // any logits: the N gates of a cell never sum above 1
  }
  EXPECT_LT(gate(a).sum(1).max().item<double>(), 1.0);
  GdlamModel model(Smoke({"model.predictor.gate_competition=true"}));
  EXPECT_TRUE(model->predictor->gate->options.compete());
}

TEST(Model, TokenReadingGateAddsAPerGroupLinearReadOfEachToken) {
  // model.predictor.gate_reads_tokens: Gate^(k)_p = sigmoid(up(MLP_k(a_k))_p + w_k . z_p).
  SpatialGate paper(SpatialGateOptions(4, 32, 8).hidden(16));
  SpatialGate reading(SpatialGateOptions(4, 32, 8).hidden(16).reads_tokens(true));
  auto a = torch::randn({2, 4, 1, 32});
  auto z = torch::zeros({2, 64, 32});
  z.select(2, 0).fill_(0.5);
  z[1].select(1, 0).narrow(0, 10, 4).fill_(-1.0);  // pair 1, tokens 10..13: first component -1
  // At the init w_k = 0: the paper's gate, sigmoid(-4) = 0.017986 everywhere.
  EXPECT_NEAR(reading(a, z).min().item<double>(), 0.017986, 1e-6);
  EXPECT_NEAR(reading(a, z).max().item<double>(), 0.017986, 1e-6);
  EXPECT_TRUE(torch::allclose(reading(a, z), paper(a, torch::Tensor())));
  {
    torch::NoGradGuard g;
    for (int k = 0; k < 4; ++k) reading->wz[k][0].fill_(2.0 * k);  // group k reads 2k x the first component
  }
  auto m = reading(a, z);
  // group 3 on a token with z_0 = 0.5: sigmoid(-4 + 3) = 0.268941; with z_0 = -1: sigmoid(-10) = 4.5398e-5
  EXPECT_NEAR(m[0][3][0].item<double>(), 0.268941, 1e-6);
  EXPECT_NEAR(m[1][3][11].item<double>(), 4.5398e-5, 1e-9);
  // group 1: sigmoid(-4 + 1) = 0.047426; group 0 never reads: 0.017986
  EXPECT_NEAR(m[1][1][40].item<double>(), 0.047426, 1e-6);
  EXPECT_NEAR(m[1][0][11].item<double>(), 0.017986, 1e-6);
  // The token read gets a gradient: L_ge alone pushes w_k along -z.
  reading(a, z).mean().backward();
  EXPECT_GT(reading->wz.grad().abs().sum().item<double>(), 0);
  GdlamModel model(Smoke({"model.predictor.gate_reads_tokens=true"}));
  EXPECT_TRUE(model->predictor->gate->options.reads_tokens());
  EXPECT_EQ(model->predictor->gate->wz.sizes(), (std::vector<int64_t>{4, 32}));
}

TEST(Model, ActivationCheckpointingGivesThePlainGradientsWithLessMemory) {
  // train.activation_checkpointing: the same loss bit for bit, the same gradients within the
  // rounding of the shared inputs' sums (a, a_gc and the gates feed every block), and a lower
  // peak of live memory over forward + backward.
  MemoryCounter::Install();
  const auto x_t = Images(4, 64, 1), x_t1 = Images(4, 64, 2);
  torch::manual_seed(3);
  const StepNoise noise{torch::randn({4, 4, 1, 32}), torch::rand({4}), {}};
  std::vector<std::map<std::string, torch::Tensor>> grads;
  std::vector<double> loss;
  std::vector<int64_t> peak;
  for (bool on : {false, true}) {
    torch::manual_seed(7);
    GdlamModel m(Smoke({std::string("train.activation_checkpointing=") + (on ? "true" : "false")}));
    EXPECT_EQ(m->predictor->options.checkpoint(), on);
    EXPECT_EQ(m->delta_encoder->options.checkpoint(), on);
    m->train();
    MemoryCounter::ResetPeak();
    const int64_t base = MemoryCounter::current();
    auto out = m->Forward(x_t, x_t1, AllTermsOn(), 0.5, noise);
    out.loss.total.backward();
    peak.push_back(MemoryCounter::peak() - base);
    loss.push_back(Scalar(out.loss.total));
    std::map<std::string, torch::Tensor> g;
    for (const auto& p : m->named_parameters())
      if (p.value().requires_grad()) {
        ASSERT_TRUE(p.value().grad().defined()) << p.key() << " got no gradient (checkpointing " << on << ")";
        g[p.key()] = p.value().grad().clone();
      }
    grads.push_back(std::move(g));
  }
  EXPECT_EQ(loss[0], loss[1]);
  ASSERT_EQ(grads[0].size(), grads[1].size());
  for (const auto& [name, g0] : grads[0]) {
    const auto& g1 = grads[1].at(name);
    const double scale = g0.abs().max().item<double>();
    EXPECT_LE((g1 - g0).abs().max().item<double>(), 1e-5 * scale + 1e-12) << name;
  }
  EXPECT_LT(peak[1], peak[0]) << "checkpointing did not lower the peak (" << peak[1] << " vs " << peak[0] << " bytes)";
  std::printf("peak live memory over forward + backward: %.2f MB plain, %.2f MB checkpointed\n", peak[0] / 1e6, peak[1] / 1e6);
}

TEST(Model, ShapesForEveryGroupCountAndBothTokenizers) {
  for (const char* kind : {"DINOV2", "PATCH"})
    for (int N : {1, 2, 4, 8}) {
      SCOPED_TRACE(std::string(kind) + " N=" + std::to_string(N));
      GdlamModel m(Smoke({std::string("model.tokenizer.kind=") + kind, "model.num_groups=" + std::to_string(N)}));
      m->train();
      const LossWeights w = AllTermsOn();
      auto out = m->Forward(Images(2, 64, N), Images(2, 64, N + 1), w, 0.5);
      EXPECT_EQ(out.latents.a.sizes(), (std::vector<int64_t>{2, N, 1, 32}));
      EXPECT_EQ(out.latents.mu.dtype(), torch::kFloat);
      EXPECT_EQ(out.prediction.z.sizes(), (std::vector<int64_t>{2, 64, 32}));
      EXPECT_EQ(out.prediction.gates.sizes(), (std::vector<int64_t>{2, N, 64}));
      EXPECT_EQ(out.loss.kl_per_group.sizes(), (std::vector<int64_t>{N}));
      EXPECT_EQ(m->Decode(out.c_t).sizes(), (std::vector<int64_t>{2, 3, 64, 64}));
      EXPECT_EQ(m->Tokenize(Images(1, 64, 0)).sizes(), (std::vector<int64_t>{1, 64, 64}));
      EXPECT_TRUE(std::isfinite(out.loss.total.item<float>()));
      if (N == 1) {
        EXPECT_EQ(out.loss.mx.item<float>(), 0.0f);
      }
    }
}

TEST(Model, TrainingStepLowersTheLossAndReachesEveryParameter) {
  torch::manual_seed(5);
  GdlamModel m(Smoke());
  m->train();
  const LossWeights w = AllTermsOn();
  auto x_t = Images(4, 64, 10), x_t1 = Images(4, 64, 11);
  std::vector<torch::Tensor> params;
  for (auto& p : m->parameters())
    if (p.requires_grad()) params.push_back(p);
  torch::optim::AdamW opt(params, torch::optim::AdamWOptions(1e-3).weight_decay(1e-2));
  float first = 0, last = 0;
  std::map<std::string, bool> reached;
  for (int step = 0; step < 6; ++step) {
    torch::manual_seed(100);  // same noise each step: a fixed batch, a fixed objective
    opt.zero_grad();
    auto out = m->Forward(x_t, x_t1, w, 0.0);
    out.loss.total.backward();
    for (auto& item : m->named_parameters())
      if (item.value().requires_grad() && item.value().grad().defined() && item.value().grad().abs().sum().item<float>() > 0)
        reached[item.key()] = true;
    if (step == 0) first = out.loss.total.item<float>();
    last = out.loss.total.item<float>();
    opt.step();
  }
  EXPECT_LT(last, first);
  std::vector<std::string> never;
  for (auto& item : m->named_parameters())
    if (item.value().requires_grad() && !reached.count(item.key())) never.push_back(item.key());
  for (const auto& n : never) std::printf("never reached: %s\n", n.c_str());
  EXPECT_TRUE(never.empty()) << never.size() << " parameters never got a gradient, e.g. " << (never.empty() ? "" : never[0]);
  for (auto& item : m->tokenizer->named_parameters()) EXPECT_FALSE(item.value().requires_grad()) << item.key();
}

TEST(Model, DifferenceMemoryAndLogvarInitReachEveryParameter) {
  // Issue 10's encoder switches: the difference tokens join the memory (a third temporal
  // embedding), the logvar half of each head starts constant, and gradient still reaches every
  // parameter, the shared-bottleneck head included.
  for (bool shared : {false, true}) {
    SCOPED_TRACE(shared ? "shared bottleneck" : "isolated heads");
    torch::manual_seed(6);
    GdlamModel m(Smoke({"model.grouped_encoder.memory=PAIR_AND_DIFFERENCE", "model.grouped_encoder.logvar_init=-4",
                        std::string("model.ablation.shared_bottleneck=") + (shared ? "true" : "false")}));
    EXPECT_EQ(m->grouped_encoder->temporal.size(0), 3);
    m->train();
    auto x_t = Images(3, 64, 20), x_t1 = Images(3, 64, 21);
    auto lat = m->Encode(x_t, x_t1);
    EXPECT_TRUE(torch::allclose(lat.logvar, torch::full_like(lat.logvar, -4.0))) << "logvar does not start at logvar_init";
    auto out = m->Forward(x_t, x_t1, AllTermsOn(), 0.0);
    out.loss.total.backward();
    for (auto& item : m->grouped_encoder->named_parameters()) {
      const auto& g = item.value().grad();
      EXPECT_TRUE(g.defined() && g.abs().sum().item<float>() > 0) << item.key() << " got no gradient";
    }
  }
  // Without the switch the memory is the pair only and the head starts at its random init.
  GdlamModel plain(Smoke());
  EXPECT_EQ(plain->grouped_encoder->temporal.size(0), 2);
  EXPECT_GT(plain->grouped_encoder->head_weight.narrow(2, 32, 32).abs().sum().item<float>(), 0);
}

TEST(Model, DifferenceMemoryCodeRespondsToOneChangedToken) {
  // One token of pair 0 changes between the frames: pair 0's trunk output moves, pair 1's
  // (both frames identical, in the same batch) is untouched.
  torch::manual_seed(7);
  GdlamModel m(Smoke({"model.grouped_encoder.memory=PAIR_AND_DIFFERENCE"}));
  m->eval();
  auto c = torch::nn::functional::normalize(torch::randn({2, 64, 32}), torch::nn::functional::NormalizeFuncOptions().dim(-1));
  auto q_same = m->grouped_encoder->Trunk(c, c);
  auto c2 = c.clone();
  c2[0][5] = -c2[0][5];  // one token of pair 0 changes
  auto q_moved = m->grouped_encoder->Trunk(c, c2);
  EXPECT_TRUE(torch::allclose(q_same[1], q_moved[1])) << "pair 1 did not change but its code did";
  EXPECT_FALSE(torch::allclose(q_same[0], q_moved[0], 1e-4, 1e-5)) << "pair 0 changed but its code did not";
}

TEST(Model, OracleCodeIsAFixedProjectionOfTheStandardisedValues) {
  torch::manual_seed(8);
  auto v = torch::randn({6, 15});
  auto a = OracleCode(v, 4, 1, 32);
  EXPECT_EQ(a.sizes(), (std::vector<int64_t>{6, 4, 1, 32}));
  EXPECT_TRUE(torch::allclose(a.norm(2, -1), torch::ones({6, 4, 1}), 1e-5, 1e-5));
  // Standardised over the batch: an affine change of every column gives the same code.
  EXPECT_TRUE(torch::allclose(OracleCode(v * 3 + 7, 4, 1, 32), a, 1e-4, 1e-5));
  // The projection is fixed: the same values give the same code; other values another.
  EXPECT_TRUE(torch::equal(OracleCode(v, 4, 1, 32), a));
  EXPECT_FALSE(torch::allclose(OracleCode(torch::randn({6, 15}), 4, 1, 32), a));
  // In Forward the oracle replaces the encoder's sample; mu and logvar stay the encoder's.
  GdlamModel m(Smoke());
  m->train();
  StepNoise noise;
  noise.oracle = v.narrow(0, 0, 2);
  auto out = m->Forward(Images(2, 64, 1), Images(2, 64, 2), AllTermsOn(), 0.0, noise);
  EXPECT_TRUE(torch::allclose(out.latents.a, OracleCode(noise.oracle, 4, 1, 32)));
}

TEST(Model, CodeDiagnosticsSpreadIsZeroForOneCodeAndNearOneForRandomCodes) {
  GroupLatents same{torch::nn::functional::normalize(torch::ones({8, 4, 1, 32}), torch::nn::functional::NormalizeFuncOptions().dim(-1)),
                    torch::full({8, 4, 1, 32}, 2.0), torch::full({8, 4, 1, 32}, std::log(0.25))};
  auto d = CodeDiagnostics(same);
  std::map<std::string, double> m(d.begin(), d.end());
  EXPECT_NEAR(m["code_spread"], 0.0, 1e-6);
  EXPECT_NEAR(m["mu_norm"], 2.0 * std::sqrt(32.0), 1e-4);  // |mu| of a group latent, tau x d values
  EXPECT_NEAR(m["sigma"], 0.5, 1e-6);
  torch::manual_seed(9);
  GroupLatents random{torch::nn::functional::normalize(torch::randn({4096, 4, 1, 32}), torch::nn::functional::NormalizeFuncOptions().dim(-1)),
                      torch::zeros({4096, 4, 1, 32}), torch::zeros({4096, 4, 1, 32})};
  d = CodeDiagnostics(random);
  m = std::map<std::string, double>(d.begin(), d.end());
  EXPECT_NEAR(m["code_spread"], 1.0, 0.01);  // E|mean of n unit vectors|^2 = 1/n
}

// The attention tests run on the GPU where there is one (scripts/gpu_check.sh runs them there:
// LibTorch's CUDA kernels are other kernels than its CPU ones), in float32 without TF32.
torch::Device AttentionDevice() {
  if (CudaDeviceCount() == 0) return torch::kCPU;
  at::globalContext().setAllowTF32CuBLAS(false);
  at::globalContext().setAllowTF32CuDNN(false);
  return {torch::kCUDA, 0};
}

TEST(Attention, FusedMatchesMathForwardAndBackward) {
  // model.attention: the fused kernel and matmul-softmax-matmul agree within float32 rounding,
  // output and the three input gradients, at the model's attention shapes [B, H, Lq, Lk, dh]:
  // the 16x16 grid's self-attention, 8 queries into a two-frame memory, a 2-token group's keys.
  // Bound: each output is a softmax-weighted sum over Lk keys and each key's gradient a sum over
  // Lq queries, so rounding grows at most like max(Lq, Lk) float roundings (2^-24) of the
  // largest term; the measured differences are far below it.
  const std::vector<std::array<int64_t, 5>> shapes = {{2, 4, 256, 256, 16}, {2, 4, 8, 512, 32}, {3, 2, 256, 2, 32}};
  const auto dev = AttentionDevice();
  std::printf("attention on %s\n", dev.str().c_str());
  for (const auto& [B, H, Lq, Lk, dh] : shapes) {
    torch::manual_seed(int(Lq + Lk));
    const auto q0 = torch::randn({B, H, Lq, dh}).to(dev), k0 = torch::randn({B, H, Lk, dh}).to(dev);
    const auto v0 = torch::randn({B, H, Lk, dh}).to(dev), go = torch::randn({B, H, Lq, dh}).to(dev);
    std::vector<std::vector<torch::Tensor>> got;
    for (auto kind : {AttentionKind::kFused, AttentionKind::kMath}) {
      auto q = q0.clone().requires_grad_(true), k = k0.clone().requires_grad_(true), v = v0.clone().requires_grad_(true);
      auto o = ScaledDotProductAttention(q, k, v, kind);
      auto g = torch::autograd::grad({o}, {q, k, v}, {go});
      got.push_back({o.detach(), g[0], g[1], g[2]});
    }
    const char* what[] = {"output", "dq", "dk", "dv"};
    for (int i = 0; i < 4; ++i) {
      const double scale = got[1][i].abs().max().item<double>();
      const double diff = (got[0][i] - got[1][i]).abs().max().item<double>();
      const double bound = double(std::max(Lq, Lk)) * std::ldexp(1.0, -24) * 8 * scale;
      std::printf("attention [%ld, %ld, %ld, %ld, %ld] %s: fused - math %.3g (largest %.3g, bound %.3g)\n", long(B),
                  long(H), long(Lq), long(Lk), long(dh), what[i], diff, scale, bound);
      EXPECT_LE(diff, bound) << what[i] << " at Lq " << Lq << ", Lk " << Lk;
    }
  }
}

TEST(Attention, WholeModelLossIsTheSameWithEitherKind) {
  // Every attention of the model follows model.attention (SetAttentionKind), and the loss and
  // every gradient agree within float32 rounding of the model's sums.
  const auto dev = AttentionDevice();
  const auto x_t = Images(2, 64, 11).to(dev), x_t1 = Images(2, 64, 12).to(dev);
  torch::manual_seed(4);
  const StepNoise noise{torch::randn({2, 4, 1, 32}).to(dev), torch::rand({2}).to(dev), {}};
  std::vector<double> loss;
  std::vector<std::map<std::string, torch::Tensor>> grads;
  for (const char* kind : {"FUSED", "MATH"}) {
    torch::manual_seed(7);
    GdlamModel m(Smoke({std::string("model.attention=") + kind}));
    m->to(dev);  // built on the CPU: the same initial bits for both kinds
    int users = 0;
    for (const auto& sub : m->modules()) {
      if (auto* u = dynamic_cast<AttentionUser*>(sub.get())) {
        ++users;
        EXPECT_EQ(u->attention_kind, kind[0] == 'F' ? AttentionKind::kFused : AttentionKind::kMath);
      }
    }
    EXPECT_GT(users, 10);
    m->train();
    auto out = m->Forward(x_t, x_t1, AllTermsOn(), 0.5, noise);
    out.loss.total.backward();
    loss.push_back(Scalar(out.loss.total));
    std::map<std::string, torch::Tensor> g;
    for (const auto& p : m->named_parameters())
      if (p.value().requires_grad() && p.value().grad().defined()) g[p.key()] = p.value().grad().cpu().clone();
    grads.push_back(std::move(g));
  }
  EXPECT_NEAR(loss[0], loss[1], 1e-5 * std::abs(loss[1]));
  double scale = 0;
  for (const auto& [name, g] : grads[1]) scale = std::max(scale, g.abs().max().item<double>());
  for (const auto& [name, g] : grads[1]) EXPECT_LE((grads[0].at(name) - g).abs().max().item<double>(), 1e-5 * scale) << name;
}

TEST(Device, FlagsAndTrainDeviceAreCheckedWithTheirName) {
  EXPECT_TRUE(ParseDeviceFlag("cpu").is_cpu());
  for (const char* bad : {"gpu", "cuda:", "cuda:x", "cuda:-1", ""}) {
    try {
      ParseDeviceFlag(bad);
      ADD_FAILURE() << "accepted --device '" << bad << "'";
    } catch (const UserError& e) {
      EXPECT_NE(std::string(e.what()).find("--device"), std::string::npos) << e.what();
    }
  }
  EXPECT_TRUE(ChooseWorkerDevice(pb::TrainConfig::CPU, 0, 1).is_cpu());
  if (CudaDeviceCount() > 0) {
    EXPECT_TRUE(ParseDeviceFlag("auto").is_cuda());
    EXPECT_TRUE(ChooseWorkerDevice(pb::TrainConfig::AUTO, 0, 1).is_cuda());
    EXPECT_THROW(ChooseWorkerDevice(pb::TrainConfig::CUDA, 0, CudaDeviceCount() + 1), UserError);  // more workers than GPUs
    return;
  }
  // No GPU here: AUTO falls back to the CPU, an explicit CUDA is refused with the reason.
  EXPECT_TRUE(ParseDeviceFlag("auto").is_cpu());
  EXPECT_TRUE(ChooseWorkerDevice(pb::TrainConfig::AUTO, 0, 1).is_cpu());
  for (const char* flag : {"cuda", "cuda:0"}) EXPECT_THROW(ParseDeviceFlag(flag), UserError) << flag;
  try {
    ChooseWorkerDevice(pb::TrainConfig::CUDA, 0, 1);
    ADD_FAILURE() << "train.device = CUDA accepted without a GPU";
  } catch (const UserError& e) {
    EXPECT_NE(std::string(e.what()).find("train.device = CUDA"), std::string::npos) << e.what();
  }
}

TEST(Model, TwoHalfBatchesGiveTheGradientOfTheWholeBatch) {
  // What gradient accumulation and data parallelism rely on: the model is per-sample, so the
  // mean of two half-batch gradients equals the full-batch gradient.
  torch::manual_seed(8);
  GdlamModel m(Smoke());
  m->train();
  const LossWeights w = AllTermsOn();
  auto x_t = Images(4, 64, 30), x_t1 = Images(4, 64, 31);
  StepNoise noise{torch::randn({4, 4, 1, 32}), torch::rand({4}), {}};
  // Own zeroed .grad buffers, as the trainer keeps them (worker/trainer.cpp: an undefined .grad
  // lets LibTorch adopt one incoming buffer for two parameters).
  for (auto& p : m->parameters())
    if (p.requires_grad()) p.mutable_grad() = torch::zeros_like(p);
  m->Forward(x_t, x_t1, w, 0.5, noise).loss.total.backward();
  std::map<std::string, torch::Tensor> full;
  for (auto& item : m->named_parameters())
    if (item.value().grad().defined()) full[item.key()] = item.value().grad().clone(), item.value().mutable_grad().zero_();
  for (int h = 0; h < 2; ++h) {
    auto sl = [&](const torch::Tensor& t) { return t.narrow(0, 2 * h, 2); };
    (m->Forward(sl(x_t), sl(x_t1), w, 0.5, {sl(noise.eps), sl(noise.anti_leak), {}}).loss.total / 2).backward();
  }
  // Relative to the largest gradient entry of the model: single tensors can be near-cancellations
  // of several loss terms, where float rounding is all that is left.
  double scale = 0, worst = 0;
  std::string where;
  for (auto& [name, g] : full) scale = std::max(scale, g.abs().max().item<double>());
  for (auto& [name, g] : full) {
    const double d = (m->named_parameters()[name].grad() - g).abs().max().item<double>();
    if (d > worst) worst = d, where = name;
  }
  std::printf("half batches vs whole batch: largest gradient difference %.3g (%s), largest gradient %.3g\n", worst,
              where.c_str(), scale);
  EXPECT_LT(worst, 1e-5 * scale) << where;
}

TEST(Model, AntiLeakFeedsTheFutureTokensWithProbabilityP) {
  GdlamModel m(Smoke());
  m->train();
  LossWeights w;
  auto x_t = Images(6, 64, 20), x_t1 = Images(6, 64, 21);
  auto all = m->Forward(x_t, x_t1, w, 1.0);
  EXPECT_TRUE(all.anti_leak.all().item<bool>());
  // At initialisation the predictor is the identity, so fed sg[c_t1] it predicts c_t1 exactly.
  EXPECT_LT(all.loss.latent_mse.item<float>(), 1e-10);
  auto none = m->Forward(x_t, x_t1, w, 0.0);
  EXPECT_FALSE(none.anti_leak.any().item<bool>());
  EXPECT_GT(none.loss.latent_mse.item<float>(), 1e-6);
}

TEST(Model, LpipsLoadsUserWeightsAndJoinsThePixelLoss) {
  const auto dir = std::filesystem::temp_directory_path() / "gdlam_lpips";
  std::filesystem::create_directories(dir);
  torch::manual_seed(7);
  Lpips reference;
  std::map<std::string, TensorToWrite> w;
  for (const auto& item : reference->named_parameters()) {
    auto c = item.value().abs().contiguous();  // LPIPS's learned weights are non-negative
    w[item.key()] = {c.sizes().vec(), std::vector<float>(c.data_ptr<float>(), c.data_ptr<float>() + c.numel())};
  }
  const std::string path = (dir / "lpips_vgg.safetensors").string();
  WriteSafetensors(path, w);
  Lpips lp;
  lp->LoadSafetensors(path);
  auto x = torch::rand({2, 3, 32, 32}) * 2 - 1, y = torch::rand({2, 3, 32, 32}) * 2 - 1;
  EXPECT_NEAR(lp(x, x).abs().max().item<float>(), 0.0f, 1e-6);
  EXPECT_GT(lp(x, y).min().item<float>(), 0.0f);
  GdlamModel m(Smoke({"model.pixel_decoder.lpips_weights=" + path}));
  ASSERT_TRUE(m->has_lpips());
  auto out = m->Forward(Images(2, 64, 1), Images(2, 64, 2), LossWeights(), 0.0);
  EXPECT_GT(out.loss.pixel_lpips.item<float>(), 0.0f);
  w.erase("lin0.model.1.weight");
  WriteSafetensors(path, w);
  EXPECT_THROW(lp->LoadSafetensors(path), UserError);
}

// The profiler count of Appendix J's compute table on hand values: C = A B with A [2, 3] and
// B [3, 4] is 2 * 2 * 3 * 4 = 48 FLOPs; its backward, dA = G B^T and dB = A^T G, 48 each. An op
// on a thread given this thread's LibTorch state, as a GPU backward's autograd thread is, counts
// into the same totals (and is profiled without a stack of its own made first).
TEST(Profile, CountsHandComputedProductsOnEveryThreadThatRunsTheWork) {
  const auto a = torch::rand({2, 3}, torch::requires_grad()), b = torch::rand({3, 4}, torch::requires_grad());
  const auto on_another_thread = [&] {
    const at::ThreadLocalState state;
    std::thread([&] {
      at::ThreadLocalStateGuard guard(state);
      torch::NoGradGuard g;
      torch::mm(a, b);
    }).join();
  };
  {
    FlopCounter counter;
    auto c = torch::mm(a, b);
    EXPECT_DOUBLE_EQ(counter.flops(), 48);
    c.sum().backward();
    EXPECT_DOUBLE_EQ(counter.flops(), 3 * 48);
    on_another_thread();
    EXPECT_DOUBLE_EQ(counter.flops(), 4 * 48);
    EXPECT_DOUBLE_EQ(counter.by_op().at("aten::mm"), 4 * 48);
  }
  {
    FlopCounter counter;  // a new count starts at zero
    EXPECT_DOUBLE_EQ(counter.flops(), 0);
  }
  OpProfiler prof;
  torch::mm(a, b);
  on_another_thread();
  int64_t calls = 0;
  double flops = 0;
  for (const auto& r : prof.rows())
    if (r.name == "aten::mm") calls = r.calls, flops = r.flops;
  EXPECT_EQ(calls, 2);
  EXPECT_DOUBLE_EQ(flops, 2 * 48);
}

}  // namespace
}  // namespace gdlam::model
