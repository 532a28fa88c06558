// Model subcommands: tokenize (patch tokens of one image, to check against the Python
// reference) and model-info (the paper's "Compute comparison" columns for a config).
#include <mpi.h>
#include <opencv2/imgcodecs.hpp>  // cv::imread

#include <spdlog/spdlog.h>

#include <chrono>
#include <cstdio>

#include "apps/commands.h"
#include "common/error.h"       // GDLAM_CHECK
#include "common/npy.h"         // WriteNpy
#include "data/ingest_sink.h"   // LetterboxToRgb
#include "model/flops.h"        // AnalyticForwardFlops
#include "model/family.h"       // BuildModel
#include "model/gdlam_model.h"  // GdlamModel
#include "model/device.h"       // ParseDeviceFlag
#include "model/profile.h"      // FlopCounter, MemoryCounter
#include "model/weight_decay.h"  // DecayedParameters
#include "eval/distributed.h"   // InitRanks, GatherInts
#include "worker/precompute.h"  // Precompute

namespace gdlam::apps {

namespace {

// [1, 3, S, S] float, ImageNet-normalised (what DINOv2 expects), from an image file.
torch::Tensor LoadImage(const std::string& path, int size) {
  cv::Mat bgr = cv::imread(path, cv::IMREAD_COLOR);
  GDLAM_CHECK(!bgr.empty(), "{}: cannot read as an image", path);
  cv::Mat rgb = data::LetterboxToRgb(bgr, size, false);
  auto t = torch::from_blob(rgb.data, {size, size, 3}, torch::kUInt8).permute({2, 0, 1}).to(torch::kFloat) / 255.0;
  const auto mean = torch::tensor({0.485f, 0.456f, 0.406f}).view({3, 1, 1});
  const auto sd = torch::tensor({0.229f, 0.224f, 0.225f}).view({3, 1, 1});
  return ((t - mean) / sd).unsqueeze(0).contiguous();
}

}  // namespace

void AddTokenize(CLI::App* app) {
  auto* cmd = app->add_subcommand("tokenize", "write the frozen tokenizer's patch tokens of one image as .npy");
  auto args = std::make_shared<ConfigArgs>();
  auto weights = std::make_shared<std::string>(), image = std::make_shared<std::string>(), out = std::make_shared<std::string>();
  args->Add(cmd, true);
  cmd->add_option("--weights", *weights, "DINOv2-with-registers model.safetensors (overrides model.tokenizer.weights)");
  cmd->add_option("--image", *image, "image file (letterboxed to data.image_size)")->required();
  cmd->add_option("--out", *out, "output .npy, float32 [P, D] (class and register tokens dropped)")->required();
  cmd->callback([=] {
    const pb::Config cfg = args->Load(*weights);
    const std::string w = weights->empty() ? cfg.model().tokenizer().weights() : *weights;
    const auto arch = model::ResolveTokenizerArch(cfg.model().tokenizer(), cfg.data().image_size(), w);
    model::Tokenizer tok(arch);
    if (!w.empty()) tok->LoadSafetensors(w);
    else spdlog::warn("no --weights: the tokens come from random weights");
    auto u = tok(LoadImage(*image, cfg.data().image_size()))[0].contiguous();  // [P, D]
    WriteNpy(*out, {u.size(0), u.size(1)}, u.data_ptr<float>());
    std::printf("tokenize: %lld patch tokens of width %lld (%lldx%lld grid) written to %s\n", (long long)u.size(0),
                (long long)u.size(1), (long long)arch.grid(), (long long)arch.grid(), out->c_str());
  });
}

void AddPrecompute(CLI::App* app) {
  auto* cmd = app->add_subcommand("precompute",
                                  "run the frozen tokenizer once over every frame into a feature cache (data.feature_cache)");
  auto args = std::make_shared<ConfigArgs>();
  auto weights = std::make_shared<std::string>(), data = std::make_shared<std::string>(), out = std::make_shared<std::string>();
  auto float32 = std::make_shared<bool>(false);
  auto batch = std::make_shared<int>(16);
  args->Add(cmd, true);
  cmd->add_option("--weights", *weights,
                  "tokenizer model.safetensors (overrides model.tokenizer.weights); without weights the tokenizer is "
                  "random, seeded by train.seed: train with the same seed (the cache records the weight hash)");
  cmd->add_option("--data", *data, "episode store (default: the config's data.path)");
  cmd->add_option("--out", *out,
                  "cache directory: one <episode file>.tokens.h5 per episode file; finished ones are kept and "
                  "skipped on a rerun (an interrupted run resumes); under mpirun rank r takes every W-th file")
      ->required();
  cmd->add_flag("--float32", *float32, "store float32 tokens (default float16, half the bytes)");
  cmd->add_option("--batch", *batch, "frames per tokenizer call")->check(CLI::PositiveNumber)->capture_default_str();
  auto device = std::make_shared<std::string>("auto"), precision = std::make_shared<std::string>("fp32");
  cmd->add_option("--device", *device, "auto (a GPU where there is one), cpu, cuda or cuda:N")->capture_default_str();
  cmd->add_option("--precision", *precision, "the tokenizer's arithmetic: fp32, or bf16 (autocast; tokens within bf16 "
                  "rounding of fp32's)")->check(CLI::IsMember({"fp32", "bf16"}))->capture_default_str();
  cmd->callback([=] {
    pb::Config cfg = args->Load(*weights);
    if (!data->empty()) cfg.mutable_data()->set_path(*data);
    const auto store = data::EpisodeStore::Open(cfg.data().path());
    const eval::Ranks ranks = eval::InitRanks();
    worker::PrecomputeSummary s;
    try {
      const torch::Device dev = model::ParseDeviceFlag(*device, ranks.local_rank);
      torch::manual_seed(int64_t(cfg.train().seed()));  // the tokenizer the trainer builds (worker/trainer.cpp)
      auto m = model::BuildModel(cfg, *weights);  // built on the CPU, then moved: the same weights on any device
      m->to(dev);
      s = worker::Precompute(*m, cfg, *store, {*out, *float32, *batch, ranks.rank, ranks.size,
                                               *precision == "bf16" ? pb::TrainConfig::BF16 : pb::TrainConfig::FP32});
    } catch (const UserError& e) {
      if (ranks.mpi && ranks.size > 1) {  // the others may wait in the gather below
        std::fprintf(stderr, "gdlam: error: %s\n", e.what());
        MPI_Abort(MPI_COMM_WORLD, 1);
      }
      eval::FinalizeRanks(ranks);
      throw;
    }
    const auto all = eval::GatherInts(ranks, {s.shards, s.written, s.skipped, s.frames});
    if (ranks.root()) {
      int64_t t[4] = {0, 0, 0, 0};
      for (size_t i = 0; i < all.size(); ++i) t[i % 4] += all[i];
      std::printf("precompute: %lld shard(s) in %s: %lld written (%lld frames in %.1f s, %.1f frames/s on rank 0), "
                  "%lld already done\n",
                  (long long)t[0], out->c_str(), (long long)t[1], (long long)t[3], s.seconds,
                  s.seconds > 0 ? double(s.frames) / s.seconds : 0.0, (long long)t[2]);
    }
    eval::FinalizeRanks(ranks);
  });
}

void AddModelInfo(CLI::App* app) {
  auto* cmd = app->add_subcommand("model-info", "parameters, FLOPs, peak memory and forward time of a config (Appendix J)");
  auto args = std::make_shared<ConfigArgs>();
  auto weights = std::make_shared<std::string>();
  auto runs = std::make_shared<int>(3);
  args->Add(cmd, true);
  cmd->add_option("--weights", *weights, "tokenizer model.safetensors (random weights without it)");
  cmd->add_option("--runs", *runs, "timed forward passes after one warm-up")->check(CLI::PositiveNumber)->capture_default_str();
  cmd->callback([=] {
    model::MemoryCounter::Install();
    const pb::Config cfg = args->Load(*weights);
    GDLAM_CHECK(cfg.model().family() == pb::ModelConfig::GDLAM, "model-info counts GDLAM's modules (Appendix J); model.family = {}",
                pb::ModelConfig::Family_Name(cfg.model().family()));
    torch::manual_seed(0);
    model::GdlamModel m(cfg, *weights);
    m->eval();
    const int64_t S = cfg.data().image_size();
    auto x_t = torch::randn({1, 3, S, S}), x_t1 = torch::randn({1, 3, S, S});
    model::LossWeights w;
    torch::NoGradGuard no_grad;

    const auto analytic = model::AnalyticForwardFlops(*m);
    double counted = 0;
    {
      model::FlopCounter counter;
      m->Forward(x_t, x_t1, w, 0.0);  // also the warm-up
      counted = counter.flops();
    }
    model::MemoryCounter::ResetPeak();
    const int64_t before = model::MemoryCounter::current();
    double total_ms = 0;
    for (int i = 0; i < *runs; ++i) {
      const auto t0 = std::chrono::steady_clock::now();
      m->Forward(x_t, x_t1, w, 0.0);
      total_ms += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    }
    const double peak_gb = double(model::MemoryCounter::peak() - before) / 1e9;

    const auto& a = m->arch();
    std::printf("model-info %s: one pair at %lldx%lld, tokenizer %s (width %lld, %lld layers, patch %lld), N = %d, d = %d\n",
                args->path.c_str(), (long long)S, (long long)S, a.kind == pb::TokenizerConfig::DINOV2 ? "DINOv2-reg" : "patch",
                (long long)a.hidden, (long long)(a.kind == pb::TokenizerConfig::DINOV2 ? a.layers : 0), (long long)a.patch,
                cfg.model().num_groups(), cfg.model().latent_dim());
    std::printf("%-16s %12s %14s %10s\n", "module", "params (M)", "trainable (M)", "GFLOPs");
    double total_flops = 0;
    int64_t total_p = 0, total_t = 0;
    for (const auto& child : m->named_children()) {
      const int64_t p = model::CountParameters(*child.value(), false), t = model::CountParameters(*child.value(), true);
      const double f = analytic.count(child.key()) ? analytic.at(child.key()) : 0;
      total_p += p, total_t += t, total_flops += f;
      std::printf("%-16s %12.2f %14.2f %10.2f\n", child.key().c_str(), p / 1e6, t / 1e6, f / 1e9);
    }
    std::printf("%-16s %12.2f %14.2f %10.2f\n", "total", total_p / 1e6, total_t / 1e6, total_flops / 1e9);
    {
      int64_t n_decay = 0, n_keep = 0, t_decay = 0, t_keep = 0;
      const auto params = m->named_parameters();
      for (const auto& [name, decayed] : model::DecayedParameters(*m, cfg.train().decay_all())) {
        (decayed ? n_decay : n_keep) += params[name].numel();
        ++(decayed ? t_decay : t_keep);
      }
      std::printf("AdamW weight decay %g (train.decay_all = %s): %.3f M parameters in %lld tensors decayed, %.3f M in "
                  "%lld tensors not (biases, norms, LayerScale, embeddings, queries)\n",
                  cfg.train().weight_decay(), cfg.train().decay_all() ? "true" : "false", double(n_decay) / 1e6,
                  (long long)t_decay, double(n_keep) / 1e6, (long long)t_keep);
    }
    std::printf("GFLOPs: analytic %.3f, counted by the operator observer %.3f (ratio %.4f)\n", total_flops / 1e9,
                counted / 1e9, counted / total_flops);
    std::printf("peak forward activation memory: %.3f GB = %.1f MB (eval, no grad, batch 1 pair)\n", peak_gb, peak_gb * 1e3);
    std::printf("forward time: %.1f ms (mean of %d after a warm-up, %d thread(s))\n", total_ms / *runs, *runs,
                torch::get_num_threads());
  });
}

}  // namespace gdlam::apps
