// The CUDA code path against the CPU, TF32 off so both compute in float32: every module's
// forward and backward, 20 training steps, checkpoints across devices. Built wherever the CUDA
// code is (GDLAM_CUDA); without a GPU each test skips with one line saying so.
//
// GDLAM_CUDA_TESTS_ON_CPU=1 is their dry run on a machine without a GPU (what
// `GDLAM_GPU_CHECK_NO_GPU_OK=1 scripts/gpu_check.sh` sets): the "GPU" side runs on the CPU as
// well, so each test's own logic (loader positions, syncs, the 200 bf16 steps' tolerance) is
// tried before a GPU machine's scarce minutes are. Tests that need CUDA itself (NCCL, device
// memory, device copies) skip in it.
#include <gtest/gtest.h>

#include <torch/torch.h>

#include <ATen/cuda/Sleep.h>  // at::cuda::sleep
#include <c10/cuda/CUDAStream.h>  // getCurrentCUDAStream

#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>

#include <unistd.h>  // getpid

#include <nlohmann/json.hpp>

#include "checkpoints/checkpoint.h" // BeginCheckpoint, CommitCheckpoint
#include "config/config.h"          // config::Load, ToText
#include "coordinator/schedule.h"   // PlanStep
#include "data/episode_store.h"     // EpisodeStore
#include "data/feature_cache.h"     // FeatureCache
#include "data/mixture.h"           // Mixture
#include "data/synth_world.h"       // WriteSynthDataset
#include "eval/device_reads.h"      // DeviceReads
#include "eval/diagnose.h"          // RunDiagnose
#include "eval/runner.h"            // RunEval
#include "model/device.h"           // CudaDeviceCount
#include "model/gdlam_model.h"      // GdlamModel
#include "worker/communicator.h"    // MakeLocalCommunicator
#include "worker/device_inputs.h"   // NormalizeFrames
#include "worker/nccl_reducer.h"    // BuiltWithNccl
#include "worker/precompute.h"      // Precompute, FeatureIdentityOf
#include "worker/trainer.h"         // Trainer

namespace gdlam {
namespace {

namespace fs = std::filesystem;
const std::string kSrc = GDLAM_SOURCE_DIR;

bool DryRunOnCpu() {
  const char* e = std::getenv("GDLAM_CUDA_TESTS_ON_CPU");
  return e != nullptr && std::string(e) == "1";
}
// The device under test and its train.device name: the GPU, or the CPU in the dry run.
torch::Device Gpu() { return DryRunOnCpu() ? torch::Device(torch::kCPU) : torch::Device(torch::kCUDA, 0); }
std::string GpuName() { return DryRunOnCpu() ? "CPU" : "CUDA"; }
#define GDLAM_SKIP_IN_DRY_RUN(what) \
  if (DryRunOnCpu()) GTEST_SKIP() << "needs a GPU (" what "): skipped in the dry run on the CPU"

pb::Config Smoke(const std::vector<std::string>& overrides = {}) {
  return config::Load(kSrc + "/configs/smoke.pbtxt", overrides);
}

// Largest |a - b| relative to the largest |b|.
double RelDiff(const torch::Tensor& a, const torch::Tensor& b) {
  const double scale = b.abs().max().item<double>();
  return (a.cpu() - b.cpu()).abs().max().item<double>() / (scale > 0 ? scale : 1.0);
}

class Cuda : public ::testing::Test {
 protected:
  void SetUp() override {
    if (DryRunOnCpu()) return;
    if (model::CudaDeviceCount() == 0)
      GTEST_SKIP() << (model::BuiltWithCuda() ? "no GPU visible (CUDA reports 0 devices): the CUDA tests need one "
                                                "(scripts/gpu_check.sh on a GPU machine)"
                                              : "built without the CUDA code path (GDLAM_CUDA=OFF)");
    at::globalContext().setAllowTF32CuBLAS(false);
    at::globalContext().setAllowTF32CuDNN(false);
  }
};

// eval/device_reads.h on the GPU: the values wait behind the GPU's queue until Wait(), and land
// in the order given, a CPU value between GPU values too, so a host sum adds what the CPU path
// adds. The sleeping kernel keeps the copies queued: a Wait that did not wait would land
// pinned memory not yet written.
TEST_F(Cuda, DeviceReadsLandAtTheWaitInTheOrderGiven) {
  GDLAM_SKIP_IN_DRY_RUN("values deferred behind a GPU's queue");
  const torch::Device gpu = Gpu();
  torch::manual_seed(9);
  // Copied up before the sleep: a copy from pageable memory waits for the stream.
  const double big54 = std::ldexp(1.0, 54);
  const auto b = torch::randn({3});
  const auto big = torch::randn({512, 512}).to(gpu), b_gpu = b.to(gpu), b2_gpu = (b * 2).to(gpu);
  const auto unit = torch::ones({1}, torch::kDouble).to(gpu), up = torch::full({1}, big54, torch::kDouble).to(gpu);
  const auto down = torch::full({1}, -big54, torch::kDouble).to(gpu), eight = torch::full({1}, 8.0, torch::kDouble).to(gpu);
  at::cuda::sleep(int64_t(2e8));  // about 0.1 s of GPU time ahead of everything below
  const auto m = torch::matmul(big, big).sum({1}).narrow(0, 0, 3);
  eval::DeviceReads reads;
  std::vector<double> sums(6, 0.5);
  std::vector<float> rows;
  reads.AddTo(sums.data(), m, 2);
  // In double, 1 + 2^54 + 2 - 2^54 + 8 = 8 in this order (the ulp at 2^54 is 4); with the CPU's
  // 2 landed first it is 12, landed last 10, and 0 if nothing landed.
  double order = 0;
  auto two = torch::full({1}, 2.0, torch::kDouble);
  reads.AddTo(&order, unit * 1);  // "* 1": computed behind the sleep
  reads.AddTo(&order, up * 1);
  reads.AddTo(&order, two);  // CPU, behind GPU values: queued, as a copy
  two.fill_(100.0);          // so the caller may reuse its tensor
  reads.AddTo(&order, down * 1);
  reads.AddTo(&order, eight * 1);
  reads.AppendTo(&rows, (b_gpu * 1).view({3, 1}));
  reads.AppendTo(&rows, torch::full({2}, 7.0f));  // CPU rows between GPU rows
  reads.AppendTo(&rows, b2_gpu * 1);
  reads.Flush();
  EXPECT_EQ(reads.pending(), 9u);
  EXPECT_EQ(sums, std::vector<double>(6, 0.5));  // nothing lands before the wait
  EXPECT_EQ(order, 0.0);
  EXPECT_TRUE(rows.empty());
  EXPECT_FALSE(at::cuda::getCurrentCUDAStream().query()) << "the sleep is over: the test proves nothing";
  reads.Wait();
  EXPECT_EQ(reads.pending(), 0u);
  const auto m_host = m.to(torch::kCPU, torch::kDouble);
  std::vector<double> want(6, 0.5);
  for (int k = 0; k < 3; ++k) want[size_t(2 * k)] += m_host[k].item<double>();
  EXPECT_EQ(sums, want);
  EXPECT_EQ(order, 8.0) << "the five adds landed out of order";
  std::vector<float> want_rows;
  for (int k = 0; k < 3; ++k) want_rows.push_back(b[k].item<float>());
  want_rows.insert(want_rows.end(), {7.0f, 7.0f});
  for (int k = 0; k < 3; ++k) want_rows.push_back((b * 2)[k].item<float>());
  EXPECT_EQ(rows, want_rows);
}

TEST_F(Cuda, EveryModuleForwardAndBackwardMatchesTheCpu) {
  const torch::Device gpu = Gpu();
  torch::manual_seed(5);
  const auto x_t = torch::rand({2, 3, 64, 64}), x_t1 = torch::rand({2, 3, 64, 64});
  const model::StepNoise noise{torch::randn({2, 4, 1, 32}), torch::rand({2}), {}};
  model::LossWeights w;
  w.beta_kl = 1e-3, w.lambda_mx = 0.1, w.lambda_gs = 0.05, w.lambda_ge = 0.05, w.lambda_orth = 0.1;
  std::map<std::string, torch::Tensor> out[2], grads[2];
  for (int on_gpu = 0; on_gpu < 2; ++on_gpu) {
    torch::manual_seed(7);
    model::GdlamModel m(Smoke());  // built on the CPU, then moved: the same initial bits
    const torch::Device dev = on_gpu ? gpu : torch::Device(torch::kCPU);
    m->to(dev);
    m->train();
    const auto to = [&](const torch::Tensor& t) { return t.to(dev); };
    out[on_gpu]["tokenizer"] = m->tokenizer->forward(to(x_t) * 2 - 1).detach();
    auto o = m->Forward(to(x_t), to(x_t1), w, 0.5, {to(noise.eps), to(noise.anti_leak), {}});
    const auto& L = o.loss;
    out[on_gpu]["loss.total"] = L.total.detach(), out[on_gpu]["loss.rec"] = L.rec.detach();
    out[on_gpu]["loss.kl"] = L.kl.detach(), out[on_gpu]["loss.mx"] = L.mx.detach();
    out[on_gpu]["latents.mu"] = o.latents.mu.detach();
    L.total.backward();
    for (const auto& p : m->named_parameters())
      if (p.value().requires_grad() && p.value().grad().defined()) grads[on_gpu][p.key()] = p.value().grad().cpu();
  }
  for (const auto& [name, ref] : out[0]) {
    const double d = RelDiff(out[1][name], ref);
    std::printf("%-24s GPU vs CPU relative difference %.3g\n", name.c_str(), d);
    EXPECT_LE(d, 1e-4) << name;
  }
  // Per module: the gradients relative to the module's largest (a single tensor can be a
  // near-cancellation of several loss terms, where float rounding is all that is left).
  std::map<std::string, double> scale, worst;
  for (const auto& [name, g] : grads[0]) {
    const std::string module = name.substr(0, name.find('.'));
    scale[module] = std::max(scale[module], g.abs().max().item<double>());
  }
  ASSERT_EQ(grads[0].size(), grads[1].size());
  for (const auto& [name, g] : grads[0]) {
    const std::string module = name.substr(0, name.find('.'));
    worst[module] = std::max(worst[module], (grads[1].at(name) - g).abs().max().item<double>() / scale[module]);
  }
  for (const auto& [module, d] : worst) {
    std::printf("%-24s gradients GPU vs CPU relative difference %.3g\n", module.c_str(), d);
    EXPECT_LE(d, 1e-4) << module;
  }
}

class CudaTraining : public Cuda {
 protected:
  void SetUp() override {
    Cuda::SetUp();
    if (IsSkipped()) return;
    root_ = fs::temp_directory_path() / ("gdlam_cuda_" + std::to_string(::getpid()));
    fs::remove_all(root_);
    data_ = (root_ / "data").string();
    auto cfg = Config("CPU");
    data::WriteSynthDataset(cfg, data_, data::SynthSplit::kId);
  }
  void TearDown() override {
    if (!root_.empty()) fs::remove_all(root_);
  }
  pb::Config Config(const std::string& device, const std::vector<std::string>& extra = {}) const {
    std::vector<std::string> o = {"synth.num_episodes=6", "synth.episode_length=8", "data.path=" + data_,
                                  "train.batch_size=4", "train.steps=20", "train.device=" + device};
    o.insert(o.end(), extra.begin(), extra.end());
    return Smoke(o);
  }
  // A trainer whose loader starts at `start_step` (as `--resume` starts it), parameters synced.
  std::unique_ptr<worker::Trainer> MakeTrainer(const std::string& device, const std::vector<std::string>& extra = {},
                                               int64_t start_step = 0, const std::string& load = "") {
    cfg_ = Config(device, extra);
    sources_ = data::Mixture::Open(cfg_.data());
    const uint64_t at = uint64_t(start_step);
    auto t = std::make_unique<worker::Trainer>(cfg_, "", comm_.get(), *sources_,
                                               data::LoaderState{cfg_.train().seed(), at, at * uint64_t(cfg_.train().batch_size())});
    if (!load.empty()) t->Load(load);
    t->SyncParameters();  // as worker_main does: after the load; a GPU worker starts NCCL here
    return t;
  }
  fs::path root_;
  std::string data_;
  pb::Config cfg_;
  std::unique_ptr<worker::Communicator> comm_ = worker::MakeLocalCommunicator();
  std::unique_ptr<data::Mixture> sources_;
};

TEST_F(CudaTraining, TwentyStepsFollowTheCpu) {
  std::vector<double> loss[2];
  for (int on_gpu = 0; on_gpu < 2; ++on_gpu) {
    auto t = MakeTrainer(on_gpu ? GpuName() : "CPU");
    EXPECT_EQ(t->device().is_cuda(), on_gpu && !DryRunOnCpu());
    for (int64_t s = 0; s < 20; ++s) loss[on_gpu].push_back(t->Step(coordinator::PlanStep(cfg_, s)).losses().at("total"));
  }
  for (size_t s = 0; s < loss[0].size(); ++s) {
    std::printf("step %2zu: loss CPU %.7f GPU %.7f\n", s, loss[0][s], loss[1][s]);
    EXPECT_NEAR(loss[1][s], loss[0][s], 1e-4 * std::abs(loss[0][s])) << "step " << s;
  }
}

TEST_F(CudaTraining, CheckpointsMoveBetweenDevicesBitForBit) {
  const auto same = [](worker::Trainer& a, worker::Trainer& b) {
    ASSERT_EQ(a.trainable().size(), b.trainable().size());
    for (size_t i = 0; i < a.trainable().size(); ++i)
      ASSERT_TRUE(torch::equal(a.trainable()[i].second.cpu(), b.trainable()[i].second.cpu())) << a.trainable()[i].first;
  };
  auto gpu = MakeTrainer(GpuName());
  for (int64_t s = 0; s < 3; ++s) gpu->Step(coordinator::PlanStep(cfg_, s));
  const std::string a = (root_ / "from_gpu").string(), b = (root_ / "from_cpu").string();
  fs::create_directories(a), fs::create_directories(b);
  gpu->Save(a, true);
  auto cpu = MakeTrainer("CPU", {}, 3, a);  // its loader at step 3, where the GPU's stopped
  same(*gpu, *cpu);
  cpu->Step(coordinator::PlanStep(cfg_, 3));  // moves on from there on the CPU, then back onto the GPU
  cpu->Save(b, true);
  auto again = MakeTrainer(GpuName(), {}, 4, b);
  same(*cpu, *again);
  EXPECT_EQ(again->trainable()[0].second.is_cuda(), !DryRunOnCpu());
}

TEST_F(CudaTraining, PrecomputeOnTheGpuIsTheCpusWithinFloat16Rounding) {
  // gdlam precompute --device cuda: the same shards as on the CPU, every token within the
  // float16 storage rounding (2^-11 of the value) plus float32 rounding of the tokenizer.
  cfg_ = Config("CPU");
  const auto store = data::EpisodeStore::Open(data_);
  std::vector<float> tokens[2];
  for (int on_gpu = 0; on_gpu < 2; ++on_gpu) {
    torch::manual_seed(int64_t(cfg_.train().seed()));
    model::GdlamModel m(cfg_);
    const torch::Device dev = on_gpu ? Gpu() : torch::Device(torch::kCPU);
    m->to(dev);
    const std::string out = (root_ / (on_gpu ? "cache_gpu" : "cache_cpu")).string();
    worker::PrecomputeOptions o;
    o.out = out, o.batch = 3;  // on the device the model is on
    worker::Precompute(*m, cfg_, *store, o);
    auto cache = data::FeatureCache::Open(out, *store, worker::FeatureIdentityOf(*m, cfg_));
    std::vector<float> one(size_t(cache->tokens() * cache->dim()));
    for (size_t e = 0; e < store->episodes().size(); ++e)
      for (int64_t t = 0; t < store->episodes()[e].num_frames; ++t) {
        cache->ReadTokens(int(e), t, one.data());
        tokens[on_gpu].insert(tokens[on_gpu].end(), one.begin(), one.end());
      }
  }
  ASSERT_EQ(tokens[0].size(), tokens[1].size());
  double largest = 0, worst = 0;
  for (float v : tokens[0]) largest = std::max(largest, double(std::abs(v)));
  for (size_t i = 0; i < tokens[0].size(); ++i)
    worst = std::max(worst, std::abs(double(tokens[1][i]) - tokens[0][i]) - std::ldexp(1.0, -10) * std::abs(tokens[0][i]));
  std::printf("precompute GPU vs CPU: largest excess over float16 rounding %.3g (largest token %.3g)\n", worst, largest);
  EXPECT_LE(worst, 1e-4 * largest);
}

// Every number under `j`, keyed by its path.
void Numbers(const nlohmann::json& j, const std::string& at, std::map<std::string, double>* out) {
  if (j.is_number()) (*out)[at] = j.get<double>();
  else if (j.is_object())
    for (auto it = j.begin(); it != j.end(); ++it) Numbers(it.value(), at + "/" + it.key(), out);
  else if (j.is_array())
    for (size_t i = 0; i < j.size(); ++i) Numbers(j[i], at + "/" + std::to_string(i), out);
}

std::map<std::string, double> ReadNumbers(const std::string& path) {
  std::ifstream in(path);
  std::map<std::string, double> out;
  Numbers(nlohmann::json::parse(in), "", &out);
  return out;
}

// The model's side of `eval` and `diagnose` on the GPU against the CPU: the same checkpoint, data
// and pairs, every number that comes from the model (not from the CPU estimators fitted on its
// codes, whose discrete choices may flip on a last-bit change) within float32 accumulation: a
// relative 1e-3 of the CPU's value, or 1e-5 absolute for values near 0.
TEST_F(CudaTraining, EvalAndDiagnoseOnTheGpuFollowTheCpu) {
  auto t = MakeTrainer("CPU");
  for (int64_t s = 0; s < 3; ++s) t->Step(coordinator::PlanStep(cfg_, s));
  {  // The predictor's code path starts at zero (adaLN-zero): perturbed so that the code moves the
     // prediction and the responses compared below are not all ~0.
    torch::NoGradGuard no_grad;
    torch::manual_seed(7);
    for (auto& [name, p] : t->trainable()) p.add_(torch::randn_like(p) * 0.02);
  }
  const std::string run = (root_ / "run").string();
  fs::create_directories(run);
  const std::string tmp = checkpoints::BeginCheckpoint(run, 3);
  t->Save(tmp, true);
  pb::Manifest man;
  man.set_step(3);
  man.set_world_size(1);
  man.set_seed(cfg_.train().seed());
  man.set_config_text(config::ToText(cfg_));
  const std::string ckpt = checkpoints::CommitCheckpoint(run, tmp, man);

  const auto close = [](const std::map<std::string, double>& cpu, const std::map<std::string, double>& gpu,
                        const std::vector<std::string>& prefixes) {
    int compared = 0;
    for (const auto& [k, v] : cpu) {
      bool model_side = false;
      for (const auto& p : prefixes) model_side = model_side || k.rfind(p, 0) == 0;
      // A ratio of two compared means, each near 0 in the round trip: a last-bit change moves it most.
      if (!model_side || (k.size() >= 6 && k.compare(k.size() - 6, 6, "/ratio") == 0)) continue;
      ASSERT_TRUE(gpu.count(k)) << k;
      EXPECT_NEAR(gpu.at(k), v, 1e-3 * std::abs(v) + 1e-5) << k;
      ++compared;
    }
    std::printf("compared %d numbers\n", compared);
    EXPECT_GT(compared, 10);
  };
  std::map<std::string, double> report[2], diagnosis[2];
  for (int on_gpu = 0; on_gpu < 2; ++on_gpu) {
    const std::string dev = on_gpu ? (DryRunOnCpu() ? "cpu" : "cuda") : "cpu", tag = on_gpu ? "gpu" : "cpu";
    eval::EvalArgs a;
    a.checkpoint = ckpt, a.data = data_, a.device = dev, a.out = (root_ / ("eval_" + tag)).string();
    a.overrides = {"eval.num_seeds=1", "eval.probe_pairs=10", "eval.mi_pairs=10", "eval.causal_pairs=16",
                   "eval.dci.trees=5", "eval.mine.steps=5", "eval.ba.steps=5", "eval.cross_r2.steps=5",
                   "eval.swap_partners=1"};
    ASSERT_EQ(eval::RunEval(a), 0) << dev;
    report[on_gpu] = ReadNumbers(a.out + "/report.json");
    eval::DiagnoseArgs d;
    d.checkpoint = ckpt, d.data = data_, d.device = dev, d.pairs = 16, d.out = (root_ / ("diagnose_" + tag + ".json")).string();
    ASSERT_EQ(eval::RunDiagnose(d), 0) << dev;
    diagnosis[on_gpu] = ReadNumbers(d.out);
  }
  close(report[0], report[1], {"/causal/noise", "/causal/resample", "/causal/swap", "/fidelity", "/gate_maps", "/gate_leakage"});
  close(diagnosis[0], diagnosis[1], {"/latent", "/pixel", "/code", "/grad", "/gate_mean"});
}

// The learning rate of the two precision tests: the study's (1e-3; the paper's is 2e-4).
// The smoke config's 3e-3 (a 40-step demo's large step) is at the edge of stability for this
// model: its loss spikes, and bf16's rounding moves the spikes to other steps. Measured on the CPU
// (gdlam train, 200 steps of the smoke config, bf16 autocast against fp32): at 3e-3 the losses
// differ by up to 34% at a step (91 of 200 steps over 2%); at 1e-3 by at most 0.2% (none over).
const char* kPrecisionTestLr = "train.lr=1e-3";

// train.precision = BF16 on the GPU (issue's check): 200 steps of the smoke config against float32,
// the loss within 2% at every logged step (train.log_every), activation checkpointing on in bf16
// so its recomputation under the forward's autocast is part of it.
TEST_F(CudaTraining, Bf16TwoHundredStepsFollowFloat32WithinTwoPercent) {
  std::vector<double> loss[2];
  for (int bf16 = 0; bf16 < 2; ++bf16) {
    auto t = MakeTrainer(GpuName(), bf16 ? std::vector<std::string>{"train.steps=200", kPrecisionTestLr, "train.precision=BF16",
                                                                    "train.activation_checkpointing=true"}
                                         : std::vector<std::string>{"train.steps=200", kPrecisionTestLr});
    for (int64_t s = 0; s < 200; ++s) loss[bf16].push_back(t->Step(coordinator::PlanStep(cfg_, s)).losses().at("total"));
    for (const auto& [name, p] : t->trainable()) ASSERT_EQ(p.scalar_type(), torch::kFloat) << name;
  }
  double worst = 0;
  for (size_t s = 0; s < loss[0].size(); s += size_t(cfg_.train().log_every())) {
    const double rel = std::abs(loss[1][s] - loss[0][s]) / std::abs(loss[0][s]);
    worst = std::max(worst, rel);
    std::printf("step %3zu: loss fp32 %.6f bf16 %.6f (%.2f%%)\n", s, loss[0][s], loss[1][s], 100 * rel);
    EXPECT_LE(rel, 0.02) << "step " << s;
  }
  std::printf("bf16 vs fp32 over 200 steps: largest relative difference at a logged step %.4f\n", worst);
}

// train.deterministic on the GPU: two runs give the same bits, and a run saved at step 3 and
// resumed by a new trainer ends where the uninterrupted one does, bit for bit. cuBLAS reads
// CUBLAS_WORKSPACE_CONFIG (set by the trainer) at the process's first GEMM: this test needs a
// process of its own, as gpu_check.sh's one ctest per case gives it.
TEST_F(CudaTraining, DeterministicRunsAndResumesBitForBit) {
  const std::vector<std::string> det = {"train.deterministic=true", "train.steps=8"};
  const auto run = [&](worker::Trainer& t, int64_t from, int64_t to) {
    for (int64_t s = from; s < to; ++s) t.Step(coordinator::PlanStep(cfg_, s));
  };
  auto a = MakeTrainer(GpuName(), det);
  run(*a, 0, 8);
  auto b = MakeTrainer(GpuName(), det);
  run(*b, 0, 3);
  const std::string dir = (root_ / "det_step3").string();
  fs::create_directories(dir);
  b->Save(dir, true);
  b.reset();
  // The resumed trainer reads the sample order from step 3, as `--resume` does.
  auto c = MakeTrainer(GpuName(), det, 3, dir);
  run(*c, 3, 8);
  int differ = 0;
  for (size_t i = 0; i < a->trainable().size(); ++i)
    if (!torch::equal(a->trainable()[i].second.cpu(), c->trainable()[i].second.cpu())) {
      ++differ;
      ADD_FAILURE() << a->trainable()[i].first << " differs after the resume";
    }
  std::printf("deterministic resume on the GPU: %d of %zu tensors differ\n", differ, a->trainable().size());
}

// The NCCL gradient path against the host path over MPI's stand-in, one worker on the same GPU:
// the same prescaled sums in the same order, so the same parameters bit for bit after 5 steps.
// (NCCL refuses two workers on one GPU: the multi-worker tests keep MPI on the CPU.)
TEST_F(CudaTraining, NcclGradientsGiveTheHostPathsParametersOnOneGpu) {
  GDLAM_SKIP_IN_DRY_RUN("NCCL");
  if (!worker::BuiltWithNccl()) GTEST_SKIP() << "built without NCCL";
  std::vector<torch::Tensor> params[2];
  for (int nccl = 0; nccl < 2; ++nccl) {
    // Deterministic: otherwise the backward's atomics alone make two runs differ in the last bits.
    auto t = MakeTrainer("CUDA", {nccl ? "train.nccl=true" : "train.nccl=false", "train.deterministic=true"});
    double comm_s = 0;
    for (int64_t s = 0; s < 5; ++s) comm_s += t->Step(coordinator::PlanStep(cfg_, s)).comm_total_s();
    std::printf("%s: communication %.4f s over 5 steps\n", nccl ? "NCCL" : "host/MPI", comm_s);
    for (const auto& [name, p] : t->trainable()) params[nccl].push_back(p.cpu());
  }
  ASSERT_EQ(params[0].size(), params[1].size());
  for (size_t i = 0; i < params[0].size(); ++i) EXPECT_TRUE(torch::equal(params[0][i], params[1][i])) << "parameter " << i;
}

// The sharded optimizer on one GPU over NCCL (reduce-scatter, update, all-gather in the padded
// layout) against the replicated one over NCCL: the same update per element; the gradient norm
// is summed in another order (per segment against per tensor), so within float rounding.
TEST_F(CudaTraining, ShardedOptimizerOverNcclFollowsTheReplicatedOne) {
  if (!worker::BuiltWithNccl()) GTEST_SKIP() << "built without NCCL";  // the dry run: the host path's sharding
  std::vector<torch::Tensor> params[2];
  size_t state[2] = {0, 0};
  for (int shard = 0; shard < 2; ++shard) {
    auto t = MakeTrainer(GpuName(), {shard ? "train.optimizer_sharding=true" : "train.optimizer_sharding=false",
                                     "train.deterministic=true", "train.bucket_mb=0.05"});
    for (int64_t s = 0; s < 5; ++s) t->Step(coordinator::PlanStep(cfg_, s));
    state[shard] = t->optimizer_state_bytes();
    for (const auto& [name, p] : t->trainable()) params[shard].push_back(p.cpu());
  }
  ASSERT_EQ(params[0].size(), params[1].size());
  double worst = 0;
  for (size_t i = 0; i < params[0].size(); ++i) worst = std::max(worst, RelDiff(params[1][i], params[0][i]));
  std::printf("sharded vs replicated over NCCL after 5 steps: largest relative difference %.3g; optimizer state "
              "%zu vs %zu bytes (one worker holds every part)\n", worst, state[1], state[0]);
  EXPECT_LE(worst, 1e-5);
}

// train.grad_reduce = BF16 on one GPU: each gradient rounded to bfloat16 once; 20 steps of the
// smoke config stay within 2% of the float32 reduction's loss at every step (at kPrecisionTestLr).
TEST_F(CudaTraining, Bfloat16GradientReductionFollowsFloat32WithinTwoPercent) {
  GDLAM_SKIP_IN_DRY_RUN("NCCL's bfloat16 all-reduce");
  if (!worker::BuiltWithNccl()) GTEST_SKIP() << "built without NCCL";
  std::vector<double> loss[2];
  for (int bf16 = 0; bf16 < 2; ++bf16) {
    auto t = MakeTrainer("CUDA", {bf16 ? "train.grad_reduce=BF16" : "train.grad_reduce=FP32", kPrecisionTestLr});
    for (int64_t s = 0; s < 20; ++s) loss[bf16].push_back(t->Step(coordinator::PlanStep(cfg_, s)).losses().at("total"));
  }
  double worst = 0;
  for (size_t s = 0; s < loss[0].size(); ++s) {
    const double rel = std::abs(loss[1][s] - loss[0][s]) / std::abs(loss[0][s]);
    worst = std::max(worst, rel);
    EXPECT_LE(rel, 0.02) << "step " << s;
  }
  std::printf("bf16 vs fp32 gradient reduction over 20 steps: largest relative loss difference %.4f\n", worst);
}

// A GPU worker's inputs: uint8 frames normalised on the device are the CPU loader's floats.
TEST_F(CudaTraining, FramesNormalisedOnTheGpuAreTheLoadersFloats) {
  GDLAM_SKIP_IN_DRY_RUN("a copy to the device");
  const auto rgb = torch::randint(0, 256, {4, 16, 16, 3}, torch::kInt32).to(torch::kByte);
  for (auto normalize : {pb::DataConfig::IMAGENET, pb::DataConfig::UNIT}) {
    const auto cpu = worker::NormalizeFrames(rgb, normalize);
    const auto gpu = worker::NormalizeFrames(rgb.cuda(), normalize);
    EXPECT_TRUE(torch::equal(gpu.cpu(), cpu)) << pb::DataConfig::Normalize_Name(normalize);
  }
}

// Out of GPU memory: LibTorch's error, and the one line the worker makes of it names the batch,
// the peak and the device's limit.
TEST_F(CudaTraining, OutOfMemoryBecomesOneLineWithThePeakAndTheLimit) {
  GDLAM_SKIP_IN_DRY_RUN("the device's memory");
  auto t = MakeTrainer("CUDA");
  t->Step(coordinator::PlanStep(cfg_, 0));
  const auto total = model::MemoryOf(t->device()).total_bytes;
  ASSERT_GT(total, 0u);
  bool raised = false;
  try {
    auto huge = torch::empty({int64_t(total / 2)}, torch::TensorOptions().device(t->device()).dtype(torch::kFloat));
    huge.fill_(0);
  } catch (const c10::OutOfMemoryError&) {
    raised = true;
  }
  ASSERT_TRUE(raised) << "2x the device's memory was allocated";
  const auto line = model::OutOfMemoryMessage(t->device(), 1, 4, 1, false);
  std::printf("%s\n", line.c_str());
  EXPECT_NE(line.find("out of memory on cuda:0 at step 1 with 4 pairs per worker"), std::string::npos) << line;
  EXPECT_NE(line.find("GiB allocated of the device's"), std::string::npos) << line;
  EXPECT_EQ(line.find('\n'), std::string::npos);
}

}  // namespace
}  // namespace gdlam
