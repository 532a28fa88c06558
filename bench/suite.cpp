#include "bench/suite.h"

#include <fmt/format.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <regex>
#include <sstream>
#include <thread>

#include "bench/step_bench.h"  // RunStepBench
#include "common/error.h"      // GDLAM_CHECK
#include "config/config.h"     // config::Load

namespace gdlam::bench {

namespace fs = std::filesystem;

namespace {

std::string ReadAll(const std::string& path) {
  std::ifstream f(path);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

// Runs `cmd` through the shell with its output in `log`; a failure names the command and its tail.
std::string Sh(const std::string& cmd, const std::string& log) {
  const int rc = std::system((cmd + " > " + log + " 2>&1").c_str());
  const std::string out = ReadAll(log);
  GDLAM_CHECK(rc == 0, "bench all: `{}` failed (exit {}): {}", cmd, rc, out.substr(out.size() > 2000 ? out.size() - 2000 : 0));
  return out;
}

double Find(const std::string& text, const std::string& pattern, const std::string& what) {
  std::smatch m;
  GDLAM_CHECK(std::regex_search(text, m, std::regex(pattern)), "bench all: no {} in the output:\n{}", what, text);
  return std::stod(m[1].str());
}

std::string Mpirun() {
  // The environment scripts/launch.sh gives a training job (DESIGN 7: the ring Iallreduce schedule).
  std::string s = "OMP_WAIT_POLICY=PASSIVE OMPI_MCA_coll_libnbc_iallreduce_algorithm=1 mpirun --oversubscribe --bind-to none";
  if (geteuid() == 0) s += " --allow-run-as-root";
  return s;
}

struct TrainRate {
  double pairs_per_s = 0, hidden = 0, step_ms = 0, optimizer_ms = 0, exposed_ms = 0;
};

// Steady state of a run's metrics.jsonl: without the first 5 steps (allocation, warm-up).
TrainRate ReadRate(const std::string& run) {
  std::ifstream f(run + "/metrics.jsonl");
  GDLAM_CHECK(f.good(), "bench all: {}/metrics.jsonl missing", run);
  TrainRate r;
  double exposed = 0, total = 0;
  int n = 0, line = 0;
  for (std::string s; std::getline(f, s);) {
    const auto j = nlohmann::json::parse(s, nullptr, false);
    if (j.is_discarded() || !j.contains("pairs_per_s") || ++line <= 5) continue;
    r.pairs_per_s += j["pairs_per_s"].get<double>();
    r.step_ms += 1e3 * j.value("time/step_s", 0.0);
    r.optimizer_ms += 1e3 * j.value("time/optimizer_s", 0.0);
    exposed += j.value("time/comm_exposed_s", 0.0), total += j.value("time/comm_total_s", 0.0);
    ++n;
  }
  GDLAM_CHECK(n > 0, "bench all: {} has no steady-state steps", run);
  r.pairs_per_s /= n, r.step_ms /= n, r.optimizer_ms /= n, r.exposed_ms = 1e3 * exposed / n;
  r.hidden = total > 0 ? 1 - exposed / total : 0;
  return r;
}

std::string Machine() {
  std::string model = "unknown CPU";
  std::ifstream f("/proc/cpuinfo");
  for (std::string s; std::getline(f, s);)
    if (s.rfind("model name", 0) == 0) {
      model = s.substr(s.find(':') + 2);
      break;
    }
  const char* core = std::getenv("OPENBLAS_CORETYPE");
  return fmt::format("{}, {} cores{}", model, std::thread::hardware_concurrency(),
                     core ? fmt::format(", OPENBLAS_CORETYPE={}", core) : "");
}

}  // namespace

nlohmann::json RunSuite(const SuiteOptions& opt, std::string* table) {
  const std::string cfgdir = opt.source_dir + "/configs/";
  const std::string gdlam = opt.bin_dir + "/gdlam";
  for (const auto& tool : {gdlam, opt.bin_dir + "/bench_allreduce", opt.bin_dir + "/bench_data", opt.bin_dir + "/bench_checkpoint"})
    GDLAM_CHECK(fs::exists(tool), "bench all: {} not found (build the project first: ./scripts/build.sh)", tool);
  GDLAM_CHECK(fs::exists(cfgdir + "smoke.pbtxt"), "bench all: {}smoke.pbtxt not found (--source)", cfgdir);
  const fs::path work = fs::temp_directory_path() / fmt::format("gdlam_bench_all_{}", getpid());
  fs::remove_all(work);
  fs::create_directories(work);
  const std::string w = work.string();
  nlohmann::json j;
  j["machine"] = Machine();
  std::string t = fmt::format("gdlam bench all on {}\n\n", j["machine"].get<std::string>());
  const auto row = [&](const std::string& what, const std::string& key, double v, const std::string& detail) {
    j[key] = v;
    t += fmt::format("  {:<52} [{}] {:.3f}   {}\n", what, key, v, detail);
  };
  std::string details;
  const int cores = int(std::max(1u, std::thread::hardware_concurrency()));

  // 1. The step with the feature cache and without, beside the counted FLOPs' prediction.
  const auto smoke = RunStepBench(config::Load(cfgdir + "smoke.pbtxt"), "configs/smoke.pbtxt", 4, 5, cores,
                                  {"pixels", "cache"});
  details += smoke.Table() + "\n";
  row("step with cache / without, smoke (batch 4)", "cache_speedup_smoke", smoke.cache_speedup(),
      fmt::format("FLOPs predict {:.2f}x", smoke.cache_predicted()));
  double vs_predicted = smoke.cache_speedup() / smoke.cache_predicted();
  if (!opt.quick) {
    const auto paper = RunStepBench(config::Load(cfgdir + "paper.pbtxt"), "configs/paper.pbtxt", 1, 3, cores,
                                    {"pixels", "cache", "cache+ckpt"});
    details += paper.Table() + "\n";
    row("step with cache / without, paper (batch 1)", "cache_speedup_paper", paper.cache_speedup(),
        fmt::format("FLOPs predict {:.2f}x; activation checkpointing: step x{:.2f}, peak memory x{:.2f}",
                    paper.cache_predicted(), paper.modes[2].step_s / paper.modes[1].step_s,
                    paper.modes[2].peak_mb / paper.modes[1].peak_mb));
    j["ckpt_step_cost"] = paper.modes[2].step_s / paper.modes[1].step_s;
    j["ckpt_peak_memory"] = paper.modes[2].peak_mb / paper.modes[1].peak_mb;
    vs_predicted = std::min(vs_predicted, paper.cache_speedup() / paper.cache_predicted());
  }
  row("measured / predicted cache speedup (the lower)", "cache_vs_predicted", vs_predicted, "target >= 0.9");

  // 2. MFU of the bench step (configs/bench.pbtxt, batch 8, one thread: the issue's figure).
  const auto b = RunStepBench(config::Load(cfgdir + "bench.pbtxt"), "configs/bench.pbtxt", 8, 2, 1, {"pixels"});
  details += b.Table() + "\n";
  row("MFU of the bench step (1 thread)", "mfu_bench", b.modes[0].mfu,
      fmt::format("{:.1f} GFLOP/s of matmul {:.1f}", b.modes[0].gflops, b.matmul_gflops));

  // 3. Data parallelism on the smoke config, one thread per worker, 1+1 and 1+2 ranks.
  Sh(fmt::format("{} synth --config {}smoke.pbtxt --out {}/data --log-level warn", gdlam, cfgdir, w), w + "/synth.log");
  const auto train = [&](int workers, int batch, const std::string& dir, bool shard) {
    return fmt::format("{} -np {} {} train --config {}smoke.pbtxt --run-dir {}/{} --set data.path={}/data --set train.steps={} "
                       "--set train.checkpoint_every=100000 --set train.intra_op_threads=1 --set train.batch_size={} "
                       "--set train.optimizer_sharding={} --log-level warn",
                       Mpirun(), workers + 1, gdlam, cfgdir, w, dir, w, opt.train_steps, batch, shard ? "true" : "false");
  };
  // Each configuration twice, interleaved, keeping the faster: this machine's speed drifts by
  // tens of percent within a minute, and a ratio of two runs minutes apart would measure that.
  TrainRate r1, r2, s2;
  double ceiling = 0;
  const auto best = [](TrainRate* kept, const TrainRate& r) {
    if (r.pairs_per_s > kept->pairs_per_s) *kept = r;
  };
  for (int rep = 0; rep < 2; ++rep) {
    const std::string k = std::to_string(rep);
    Sh(train(1, 8, "r1_" + k, false), w + "/r1.log");
    Sh(train(2, 8, "r2_" + k, false), w + "/r2.log");
    Sh(train(2, 8, "s2_" + k, true), w + "/s2.log");
    // The ceiling: two independent single-worker runs at once, each with one worker's share.
    Sh("( " + train(1, 4, "ca_" + k, false) + " & " + train(1, 4, "cb_" + k, false) + " & wait )", w + "/ceiling.log");
    best(&r1, ReadRate(w + "/r1_" + k)), best(&r2, ReadRate(w + "/r2_" + k)), best(&s2, ReadRate(w + "/s2_" + k));
    ceiling = std::max(ceiling, ReadRate(w + "/ca_" + k).pairs_per_s + ReadRate(w + "/cb_" + k).pairs_per_s);
  }
  details += fmt::format("data parallel (smoke, global batch 8, 1 thread per worker, {} steps, the faster of 2 runs), per step ms "
                         "(step / optimizer / exposed comm):\n"
                         "  1+1 replicated {:.1f} pairs/s ({:.1f} / {:.1f} / {:.1f})\n"
                         "  1+2 replicated {:.1f} pairs/s ({:.1f} / {:.1f} / {:.1f})\n"
                         "  1+2 sharded    {:.1f} pairs/s ({:.1f} / {:.1f} / {:.1f})\n"
                         "  2 x 1+1 at once (batch 4 each) {:.1f} pairs/s together\n\n",
                         opt.train_steps, r1.pairs_per_s, r1.step_ms, r1.optimizer_ms, r1.exposed_ms, r2.pairs_per_s, r2.step_ms,
                         r2.optimizer_ms, r2.exposed_ms, s2.pairs_per_s, s2.step_ms, s2.optimizer_ms, s2.exposed_ms, ceiling);
  row("data-parallel efficiency, 1+2 over 2 x (1+1)", "dp_efficiency", r2.pairs_per_s / (2 * r1.pairs_per_s),
      "replicated optimizer");
  row("1+2 over the two-independent-runs ceiling, replicated", "dp_vs_ceiling", r2.pairs_per_s / ceiling, "target >= 0.97");
  row("1+2 over the ceiling, sharded optimizer", "dp_vs_ceiling_sharded", s2.pairs_per_s / ceiling, "");
  row("share of gradient communication hidden (1+2, replicated)", "comm_hidden_share", r2.hidden,
      fmt::format("sharded {:.3f} (its all-gather counts as exposed)", s2.hidden));
  j["comm_hidden_share_sharded"] = s2.hidden;
  j["sharded_vs_replicated"] = s2.pairs_per_s / r2.pairs_per_s;

  // 4. The bucketed non-blocking allreduce against raw blocking MPI_Allreduce.
  const auto ar = Sh(fmt::format("{} -np 2 {}/bench_allreduce 100", Mpirun(), opt.bin_dir), w + "/allreduce.log");
  details += ar + "\n";
  // At the default bucket size (train.bucket_mb = 25), the one training uses.
  row("bucket allreduce / raw MPI_Allreduce bandwidth, 25 MB", "allreduce_vs_raw",
      Find(ar, R"(buckets of\s+25 MB:.*ratio ([0-9.]+))", "25 MB ratio"), "target >= 0.9");

  // 5. The loader (one worker's) against what a worker of the 1+2 run consumes.
  const auto data = Sh(fmt::format("{}/bench_data --config {}smoke.pbtxt --seconds 2", opt.bin_dir, cfgdir), w + "/data.log");
  details += data + "\n";
  const double loader = Find(data, R"(loader\s+([0-9.]+) pairs/s)", "loader rate");
  row("loader throughput / step consumption (per worker)", "loader_vs_step", loader / (r2.pairs_per_s / 2),
      fmt::format("{:.0f} pairs/s against {:.1f}", loader, r2.pairs_per_s / 2));

  // 6. Checkpoint bytes/s against a plain sequential write of the same bytes.
  const auto ck = Sh(fmt::format("{}/bench_checkpoint --config {}bench.pbtxt", opt.bin_dir, cfgdir), w + "/checkpoint.log");
  details += ck + "\n";
  row("checkpoint bytes/s / plain sequential write", "checkpoint_vs_write",
      Find(ck, R"(checkpoint / plain write = ([0-9.]+))", "checkpoint ratio"), "");
  fs::remove_all(work);
  *table = t + "\n" + details;
  return j;
}

}  // namespace gdlam::bench
