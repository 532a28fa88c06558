// Benchmark subcommands (issue 11): `bench step` (one config's training step in three modes) and
// `bench all` (every performance ratio in one run, for docs/performance.md). Not run in CI.

#include <cstdio>
#include <filesystem>
#include <thread>

#include "apps/commands.h"
#include "bench/step_bench.h"  // RunStepBench
#include "bench/suite.h"       // RunSuite
#include "common/atomic_file.h"  // WriteFileAtomic
#include "common/error.h"      // GDLAM_CHECK

namespace gdlam::apps {

namespace {
std::string SelfDir() {
  std::error_code ec;
  const auto exe = std::filesystem::read_symlink("/proc/self/exe", ec);
  return ec ? std::string(".") : exe.parent_path().string();
}
}  // namespace

void AddBench(CLI::App* app) {
  auto* bench = app->add_subcommand("bench", "measure the training step (bench step) or every performance ratio (bench all)");
  bench->require_subcommand(1);

  auto* step = bench->add_subcommand(
      "step", "forward + backward + AdamW of a config on random frames: time, FLOPs, MFU and peak memory, with the "
              "tokenizer (pixels), from cached tokens (cache) and with activation checkpointing (cache+ckpt)");
  auto args = std::make_shared<ConfigArgs>();
  auto batch = std::make_shared<int>(1), steps = std::make_shared<int>(3), threads = std::make_shared<int>(0);
  auto modes = std::make_shared<std::vector<std::string>>(std::vector<std::string>{"pixels", "cache", "cache+ckpt"});
  auto json = std::make_shared<std::string>();
  auto profile = std::make_shared<int>(0);
  auto shapes = std::make_shared<bool>(false);
  auto device = std::make_shared<std::string>("cpu"), precision = std::make_shared<std::string>("fp32");
  args->Add(step, true);
  step->add_option("--device", *device, "where the step runs: cpu, cuda or cuda:N")->capture_default_str();
  step->add_option("--precision", *precision, "the forward's precision (train.precision): fp32 or bf16")
      ->check(CLI::IsMember({"fp32", "bf16"}))->capture_default_str();
  step->add_option("--profile", *profile, "also profile one step of the first mode: the top K operators by self time");
  step->add_option("--batch", *batch, "pairs per step (one worker's batch)")->check(CLI::PositiveNumber)->capture_default_str();
  step->add_option("--steps", *steps, "timed steps per mode (after one untimed)")->check(CLI::PositiveNumber)->capture_default_str();
  step->add_option("--threads", *threads, "intra-op threads (0: every core)")->check(CLI::NonNegativeNumber)->capture_default_str();
  step->add_option("--modes", *modes, "modes, in order: pixels, cache, cache+ckpt")->delimiter(',')->capture_default_str();
  step->add_option("--json", *json, "also write the figures as JSON to this file");
  step->add_flag("--profile-shapes", *shapes, "profile rows per operator and input shapes");
  step->callback([=] {
    const pb::Config cfg = args->Load();
    const int t = *threads > 0 ? *threads : int(std::max(1u, std::thread::hardware_concurrency()));
    const auto r = bench::RunStepBench(cfg, args->path, *batch, *steps, t, *modes, *profile > 0, *shapes, *device,
                                       *precision == "bf16" ? pb::TrainConfig::BF16 : pb::TrainConfig::FP32);
    std::fputs(r.Table().c_str(), stdout);
    if (*profile > 0) std::fputs(r.ProfileTable(size_t(*profile)).c_str(), stdout);
    if (!json->empty()) {
      nlohmann::json j;
      j["config"] = r.config, j["batch"] = r.batch, j["threads"] = r.threads, j["matmul_gflops"] = r.matmul_gflops;
      j["device"] = r.device, j["precision"] = r.precision;
      for (const auto& m : r.modes) {
        j["modes"][m.name] = {{"step_s", m.step_s}, {"forward_s", m.forward_s}, {"pairs_s", m.pairs_s}, {"gflop", m.gflop}, {"gflops", m.gflops},
                              {"mfu", m.mfu}, {"peak_mb", m.peak_mb}, {"loss", m.loss}};
        if (m.idle_share() >= 0) j["modes"][m.name]["gpu_busy_s"] = m.gpu_busy_s, j["modes"][m.name]["gpu_idle_share"] = m.idle_share();
      }
      if (r.has_cache_pair()) j["cache_speedup"] = r.cache_speedup(), j["cache_predicted"] = r.cache_predicted();
      WriteFileAtomic(*json, j.dump(2) + "\n");
    }
  });

  auto* all = bench->add_subcommand(
      "all", "every performance ratio measured in one run (minutes; uses both cores, run it on a quiet machine)");
  auto opt = std::make_shared<bench::SuiteOptions>();
  auto all_json = std::make_shared<std::string>();
  opt->source_dir = ".";
  all->add_option("--json", *all_json, "also write the figures as JSON to this file");
  all->add_option("--source", opt->source_dir, "the project folder (its configs/ are used)")->capture_default_str();
  all->add_option("--steps", opt->train_steps, "steps per data-parallel run")->check(CLI::Range(10, 100000))->capture_default_str();
  all->add_flag("--quick", opt->quick, "skip the paper-config step (the longest part)");
  all->callback([=] {
    opt->bin_dir = SelfDir();
    std::string table;
    const auto j = bench::RunSuite(*opt, &table);
    std::fputs(table.c_str(), stdout);
    if (!all_json->empty()) WriteFileAtomic(*all_json, j.dump(2) + "\n");
  });
}

}  // namespace gdlam::apps
