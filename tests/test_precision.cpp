// train.precision, train.deterministic and train.tf32 on the CPU (model/precision.h): bf16
// autocast runs here too (LibTorch's CPU autocast), so the float32 islands, the recomputation
// under the forward's autocast and a bf16 training run are checked without a GPU. The GPU's
// own checks are in tests/test_cuda.cpp.
#include <gtest/gtest.h>

#include <torch/torch.h>

#include <ATen/autocast_mode.h>

#include <cmath>
#include <filesystem>

#include <unistd.h>  // getpid

#include "common/error.h"          // UserError
#include "config/config.h"         // config::Load
#include "coordinator/schedule.h"  // PlanStep
#include "data/mixture.h"          // Mixture
#include "data/synth_world.h"      // WriteSynthDataset
#include "model/checkpointing.h"   // Checkpointed
#include "model/gdlam_model.h"     // GdlamModel
#include "model/precision.h"       // AutocastScope, Fp32Scope, BilinearMatrix
#include "model/spatial_gate.h"    // SpatialGate
#include "worker/communicator.h"   // MakeLocalCommunicator
#include "worker/trainer.h"        // Trainer

namespace gdlam {
namespace {

namespace fs = std::filesystem;
namespace F = torch::nn::functional;
const std::string kSrc = GDLAM_SOURCE_DIR;

pb::Config Smoke(const std::vector<std::string>& overrides = {}) {
  return config::Load(kSrc + "/configs/smoke.pbtxt", overrides);
}

TEST(Precision, BilinearMatrixOnHandValues) {
  // 2 cells to 4 (align_corners = false): source positions -0.25 (clamped to 0), 0.25, 0.75, 1.25
  // (past the last cell: the last cell alone).
  const auto r = model::BilinearMatrix(2, 4);
  const auto want = torch::tensor({1.0f, 0.0f, 0.75f, 0.25f, 0.25f, 0.75f, 0.0f, 1.0f}).view({4, 2});
  EXPECT_TRUE(torch::equal(r, want)) << r;
  EXPECT_TRUE(torch::equal(model::BilinearMatrix(3, 3), torch::eye(3)));
}

TEST(Precision, BilinearMatrixIsTheInterpolationOfFInterpolate) {
  torch::manual_seed(1);
  for (auto [in, out] : {std::pair<int64_t, int64_t>{14, 8}, {14, 16}, {2, 5}, {7, 28}, {5, 3}}) {
    const auto m = torch::randn({3, 1, in, in});
    const auto r = model::BilinearMatrix(in, out);
    const auto want = F::interpolate(
        m, F::InterpolateFuncOptions().size(std::vector<int64_t>{out, out}).mode(torch::kBilinear).align_corners(false));
    const auto got = torch::matmul(torch::matmul(r, m), r.t());
    EXPECT_LE((got - want).abs().max().item<double>(), 1e-6) << in << " -> " << out;
  }
}

TEST(Precision, TheDeterministicGateIsTheBilinearGate) {
  // 4 x 4 masks onto an 8 x 8 token grid, random weights so the gates are not uniform.
  torch::manual_seed(2);
  auto o = model::SpatialGateOptions(3, 16, 8).gate_grid(4).hidden(32).nonzero_init(true);
  model::SpatialGate plain(o), fixed(model::SpatialGateOptions(o).matmul_upsample(true));
  {
    torch::NoGradGuard g;
    for (size_t i = 0; i < plain->parameters().size(); ++i) fixed->parameters()[i].copy_(plain->parameters()[i]);
  }
  const auto a = torch::randn({2, 3, 1, 16}), z = torch::randn({2, 64, 16});
  const auto want = plain(a, z), got = fixed(a, z);
  EXPECT_LE((got - want).abs().max().item<double>(), 1e-6);
  EXPECT_GT(want.std().item<double>(), 1e-3);  // the gates differ across cells
  got.sum().backward();
  want.sum().backward();
  EXPECT_TRUE(torch::allclose(fixed->w3.grad(), plain->w3.grad(), 1e-5, 1e-7));
}

TEST(Precision, AutocastScopeCastsMatmulsAndFp32ScopeTurnsItOff) {
  torch::nn::Linear lin(8, 4);
  const auto x = torch::randn({2, 8});
  {
    model::AutocastScope bf16(torch::kCPU, pb::TrainConfig::BF16);
    EXPECT_EQ(lin(x).scalar_type(), torch::kBFloat16);
    {
      model::Fp32Scope island;
      EXPECT_EQ(lin(x).scalar_type(), torch::kFloat);
      EXPECT_EQ(model::Fp32(lin(x).to(torch::kBFloat16)).scalar_type(), torch::kFloat);
    }
    EXPECT_EQ(lin(x).scalar_type(), torch::kBFloat16);  // restored on leaving the island
  }
  EXPECT_FALSE(at::autocast::is_autocast_enabled(at::kCPU));
  EXPECT_EQ(lin(x).scalar_type(), torch::kFloat);
  {
    model::AutocastScope fp32(torch::kCPU, pb::TrainConfig::FP32);  // FP32 changes nothing
    EXPECT_EQ(lin(x).scalar_type(), torch::kFloat);
  }
  const auto t = torch::randn({3});
  EXPECT_TRUE(model::Fp32(t).is_same(t));  // float32 already: the same tensor, no copy
}

TEST(Precision, CheckpointedRecomputesUnderTheForwardsAutocast) {
  // Backward runs after the forward's scope has closed. The recomputation must cast as the forward
  // did, or its activations (and so the gradients) are float32's, not bf16's.
  torch::manual_seed(3);
  torch::nn::Linear l1(16, 32), l2(32, 16);
  const model::BlockFn fn = [&](const std::vector<torch::Tensor>& in) { return l2(torch::gelu(l1(in[0]))); };
  const auto x = torch::randn({4, 16}).requires_grad_(true);
  const auto grads = [&](bool checkpointed, pb::TrainConfig::Precision precision) {
    l1->zero_grad(), l2->zero_grad();
    torch::Tensor y;
    {
      model::AutocastScope autocast(torch::kCPU, precision);
      y = checkpointed ? model::Checkpointed(fn, {x}) : fn({x});
    }
    model::Fp32(y).pow(2).sum().backward();
    return std::vector<torch::Tensor>{l1->weight.grad().clone(), l2->weight.grad().clone()};
  };
  const auto plain = grads(false, pb::TrainConfig::BF16), recomputed = grads(true, pb::TrainConfig::BF16);
  const auto fp32 = grads(false, pb::TrainConfig::FP32);
  for (size_t i = 0; i < plain.size(); ++i) {
    EXPECT_TRUE(torch::equal(plain[i], recomputed[i])) << "weight " << i;
    EXPECT_FALSE(torch::equal(plain[i], fp32[i])) << "weight " << i << ": bf16 and fp32 gradients would not tell them apart";
  }
}

TEST(Precision, Bf16ForwardKeepsTheFloat32Islands) {
  auto cfg = Smoke();
  torch::manual_seed(4);
  model::GdlamModel m(cfg);
  m->train();
  torch::manual_seed(5);
  const auto x_t = torch::rand({2, 3, 64, 64}), x_t1 = torch::rand({2, 3, 64, 64});
  const model::StepNoise noise{torch::randn({2, 4, 1, 32}), torch::rand({2}), {}};
  model::LossWeights w;
  w.beta_kl = 1e-3, w.lambda_mx = 0.1, w.lambda_gs = 0.05, w.lambda_ge = 0.05, w.lambda_orth = 0.1;
  const auto ref = m->Forward(x_t, x_t1, w, 0.5, noise);
  model::StepOutputs low;
  {
    model::AutocastScope bf16(torch::kCPU, pb::TrainConfig::BF16);
    low = m->Forward(x_t, x_t1, w, 0.5, noise);
  }
  EXPECT_EQ(low.prediction.z.scalar_type(), torch::kBFloat16);  // the network itself ran in bf16
  for (const auto& [name, t] : std::vector<std::pair<std::string, torch::Tensor>>{
           {"mu", low.latents.mu}, {"logvar", low.latents.logvar}, {"a", low.latents.a}, {"total", low.loss.total},
           {"kl", low.loss.kl}, {"latent_mse", low.loss.latent_mse}, {"pixel_mse", low.loss.pixel_mse},
           {"mx", low.loss.mx}, {"ge", low.loss.ge}}) {
    EXPECT_EQ(t.scalar_type(), torch::kFloat) << name;
  }
  // bf16 keeps 8 mantissa bits: each term within a few of its 2^-8 relative steps of float32's.
  for (const auto& [name, a, b] : std::vector<std::tuple<std::string, torch::Tensor, torch::Tensor>>{
           {"total", low.loss.total, ref.loss.total}, {"pixel_mse", low.loss.pixel_mse, ref.loss.pixel_mse},
           {"latent_mse", low.loss.latent_mse, ref.loss.latent_mse}, {"kl", low.loss.kl, ref.loss.kl}}) {
    const double x = a.item<double>(), y = b.item<double>();
    std::printf("%-11s fp32 %.6f bf16 %.6f\n", name.c_str(), y, x);
    EXPECT_NEAR(x, y, 0.03 * std::abs(y) + 1e-6) << name;
  }
}

class PrecisionTraining : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = fs::temp_directory_path() / ("gdlam_precision_" + std::to_string(::getpid()));
    fs::remove_all(root_);
    data_ = (root_ / "data").string();
    data::WriteSynthDataset(Config({}), data_, data::SynthSplit::kId);
  }
  void TearDown() override { fs::remove_all(root_); }
  pb::Config Config(std::vector<std::string> extra) const {
    std::vector<std::string> o = {"synth.num_episodes=6", "synth.episode_length=8", "data.path=" + data_,
                                  "train.batch_size=4", "train.steps=8", "train.device=CPU"};
    o.insert(o.end(), extra.begin(), extra.end());
    return Smoke(o);
  }
  std::vector<double> Losses(const std::vector<std::string>& extra, int steps) {
    const auto cfg = Config(extra);
    auto sources = data::Mixture::Open(cfg.data());
    worker::Trainer t(cfg, "", comm_.get(), *sources, data::LoaderState{cfg.train().seed(), 0, 0});
    t.SyncParameters();
    std::vector<double> loss;
    for (int64_t s = 0; s < steps; ++s) loss.push_back(t.Step(coordinator::PlanStep(cfg, s)).losses().at("total"));
    for (const auto& [name, p] : t.trainable()) EXPECT_EQ(p.scalar_type(), torch::kFloat) << name;  // fp32 master weights
    return loss;
  }
  fs::path root_;
  std::string data_;
  std::unique_ptr<worker::Communicator> comm_ = worker::MakeLocalCommunicator();
};

TEST_F(PrecisionTraining, Bf16TrainingFollowsFloat32) {
  // The GPU check's criterion (200 steps within 2%), over the first 8 steps on the CPU, with
  // activation checkpointing on (its recomputation under the same autocast).
  const auto fp32 = Losses({}, 8), bf16 = Losses({"train.precision=BF16", "train.activation_checkpointing=true"}, 8);
  for (size_t s = 0; s < fp32.size(); ++s) {
    std::printf("step %zu: loss fp32 %.6f bf16 %.6f\n", s, fp32[s], bf16[s]);
    EXPECT_NEAR(bf16[s], fp32[s], 0.02 * std::abs(fp32[s])) << "step " << s;
  }
  EXPECT_NE(fp32, bf16);  // bf16 did run
}

TEST_F(PrecisionTraining, DeterministicIsTheSameRunOnTheCpu) {
  // On the CPU every run is deterministic already: the switch changes only the gate's
  // upsampling, to the same values within float rounding.
  const auto plain = Losses({}, 4), det = Losses({"train.deterministic=true"}, 4);
  for (size_t s = 0; s < plain.size(); ++s) EXPECT_NEAR(det[s], plain[s], 1e-5 * std::abs(plain[s])) << "step " << s;
  at::globalContext().setDeterministicAlgorithms(false, false);  // the process-wide switch, for the next test
}

TEST(Precision, Tf32WithDeterministicIsRefusedByName) {
  try {
    Smoke({"train.tf32=true", "train.deterministic=true"});
    FAIL() << "train.tf32 with train.deterministic accepted";
  } catch (const UserError& e) {
    EXPECT_NE(std::string(e.what()).find("train.tf32 = true with train.deterministic = true"), std::string::npos) << e.what();
  }
}

TEST(Precision, Bfloat16GradientReductionOutsideNcclIsRefusedByName) {
  // train.grad_reduce = BF16 is NCCL's all-reduce with the replicated optimizer: the config
  // refuses it with the MPI path, on the CPU and with the sharded optimizer; the trainer refuses
  // it where AUTO chose the CPU.
  for (const auto& extra : std::vector<std::vector<std::string>>{{"train.nccl=false"}, {"train.device=CPU"},
                                                                 {"train.optimizer_sharding=true"}}) {
    auto o = extra;
    o.push_back("train.grad_reduce=BF16");
    try {
      Smoke(o);
      ADD_FAILURE() << "accepted with " << extra[0];
    } catch (const UserError& e) {
      EXPECT_NE(std::string(e.what()).find("train.grad_reduce = BF16 is the NCCL all-reduce"), std::string::npos) << e.what();
    }
  }
  EXPECT_NO_THROW(Smoke({"train.grad_reduce=BF16", "train.device=CUDA"}));
}

}  // namespace
}  // namespace gdlam
