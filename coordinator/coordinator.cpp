#include "coordinator/coordinator.h"

#include <mpi.h>
#include <signal.h>
#include <sys/resource.h>
#include <unistd.h>

#include <spdlog/spdlog.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "checkpoints/checkpoint.h"   // BeginCheckpoint, CommitCheckpoint, FindLatestGood, ...
#include "common/atomic_file.h"       // WriteFileAtomic
#include "common/error.h"             // GDLAM_CHECK, UserError
#include "common/progress.h"          // Hms
#include "config/config.h"            // config::ToText
#include "coordinator/metrics_log.h"  // MetricsLog
#include "coordinator/schedule.h"     // PlanStep
#include "proto/messages.pb.h"        // pb::StepPlan, pb::StepReport, pb::StartInfo
#include "sharding/sample_order.h"    // StepPosition
#include "protocol/mpi_check.h"         // MPI_CHECK

namespace gdlam::coordinator {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

std::atomic<int> g_stop_signal{0};     // SIGTERM / SIGINT: checkpoint within one step, exit 0
std::atomic<bool> g_checkpoint{false};  // SIGUSR1: checkpoint and continue

void OnSignal(int sig) {
  if (sig == SIGUSR1) g_checkpoint = true;
  else g_stop_signal = sig;
}

// Waits for one report from every worker, sleeping between polls (no spinning). A worker silent
// past the watchdog timeout is named and the job is aborted instead of hanging.
std::vector<pb::StepReport> Collect(int workers, int64_t step, double timeout_s) {
  std::vector<pb::StepReport> reports(static_cast<size_t>(workers));
  std::vector<bool> got(static_cast<size_t>(workers), false);
  int remaining = workers;
  const auto t0 = Clock::now();
  while (remaining > 0) {
    bool any = false;
    for (int w = 0; w < workers; ++w)
      if (!got[size_t(w)] && protocol::TryRecvProto(&reports[size_t(w)], w + 1, protocol::kTagReport)) {
        got[size_t(w)] = true;
        --remaining;
        any = true;
        // A failed worker has left; the others may be waiting for it in a collective. Say who
        // failed and why, and end the job now rather than let the watchdog blame the waiters.
        if (reports[size_t(w)].has_error() && step >= 0) {
          spdlog::error("worker {} failed at step {}: {}", w, step, reports[size_t(w)].error());
          MPI_Abort(MPI_COMM_WORLD, 2);
        }
      }
    if (any) continue;
    const double waited = std::chrono::duration<double>(Clock::now() - t0).count();
    if (waited > timeout_s) {
      std::string silent;
      for (int w = 0; w < workers; ++w)
        if (!got[size_t(w)]) silent += fmt::format("{}worker {} (rank {})", silent.empty() ? "" : ", ", w, w + 1);
      spdlog::error("watchdog: {} silent for {:.0f} s at step {} (train.watchdog_timeout_s = {}); aborting the job",
                    silent, waited, step, timeout_s);
      MPI_Abort(MPI_COMM_WORLD, 4);  // 3 is the non-finite stop (README "Signals", exit statuses)
    }
    ::usleep(1000);
  }
  return reports;
}

std::map<std::string, double> Aggregate(const std::vector<pb::StepReport>& reports, const pb::StepPlan& plan,
                                        double step_s) {
  std::map<std::string, double> m;
  const double W = double(reports.size());
  int64_t pairs = 0;
  for (const auto& r : reports) {
    for (const auto& [name, v] : r.losses()) m["loss/" + name] += v / W;  // the family's terms
    for (int g = 0; g < r.kl_per_group_size(); ++g) m[fmt::format("loss/kl_group{}", g)] += r.kl_per_group(g) / W;
    for (const auto& [name, v] : r.diagnostics()) m["diag/" + name] += v / W;
    m["time/data_s"] = std::max(m["time/data_s"], r.data_s());
    m["time/forward_s"] = std::max(m["time/forward_s"], r.forward_s());
    m["time/backward_s"] = std::max(m["time/backward_s"], r.backward_s());
    m["time/comm_exposed_s"] = std::max(m["time/comm_exposed_s"], r.comm_exposed_s());
    m["time/comm_total_s"] = std::max(m["time/comm_total_s"], r.comm_total_s());
    m["time/optimizer_s"] = std::max(m["time/optimizer_s"], r.optimizer_s());
    pairs += r.pairs();
  }
  m["grad_norm"] = reports.front().grad_norm();  // identical on every worker after the allreduce
  m["skipped"] = reports.front().skipped() ? 1 : 0;
  m["lr"] = plan.lr();
  m["weight/beta_kl"] = plan.beta_kl();
  m["weight/lambda_mx"] = plan.lambda_mx();
  m["weight/lambda_gs"] = plan.lambda_gs();
  m["weight/lambda_ge"] = plan.lambda_ge();
  m["weight/lambda_orth"] = plan.lambda_orth();
  m["pairs_per_s"] = double(pairs) / std::max(step_s, 1e-9);
  m["time/step_s"] = step_s;
  return m;
}

// The family's terms for the log line: GDLAM's rec and kl, or every term of a family without them.
std::string LossSummary(const std::map<std::string, double>& m) {
  std::string out;
  const bool gdlam_terms = m.count("loss/rec") && m.count("loss/kl");
  if (gdlam_terms) return fmt::format("  rec {:.4f}  kl {:.3f}", m.at("loss/rec"), m.at("loss/kl"));
  for (const auto& [k, v] : m)
    if (k.rfind("loss/", 0) == 0 && k != "loss/total" && k.find("kl_group") == std::string::npos)
      out += fmt::format("  {} {:.4g}", k.substr(5), v);
  return out;
}

double ProcessCpuSeconds() {
  struct rusage ru {};
  getrusage(RUSAGE_SELF, &ru);
  return double(ru.ru_utime.tv_sec + ru.ru_stime.tv_sec) + 1e-6 * double(ru.ru_utime.tv_usec + ru.ru_stime.tv_usec);
}

void SendToAll(const pb::StepPlan& plan, int workers) {
  for (int w = 0; w < workers; ++w) protocol::SendProto(plan, w + 1, protocol::kTagPlan);
}

}  // namespace

void PrepareRunDir(const protocol::TrainArgs& args) {
  std::error_code ec;
  fs::create_directories(args.run_dir, ec);
  GDLAM_CHECK(fs::is_directory(args.run_dir), "{}: cannot create the run directory", args.run_dir);
  const auto path = (fs::path(args.run_dir) / "config.pbtxt").string();
  const std::string text = config::ToText(args.cfg);
  if (fs::exists(path)) {
    std::ifstream in(path);
    std::stringstream ss;
    ss << in.rdbuf();
    if (ss.str() != text) {
      GDLAM_CHECK(args.force, "{}: this run directory belongs to another config ({} differs from {}); choose another "
                  "--run-dir, or pass --force to continue it with this config", args.run_dir, path, args.config_path);
      spdlog::warn("{}: config differs from the run directory's; continuing because of --force", args.run_dir);
    }
  }
  WriteFileAtomic(path, text);
}

void InstallSignals() {
  struct sigaction sa {};
  sa.sa_handler = &OnSignal;
  sigemptyset(&sa.sa_mask);
  for (int s : {SIGTERM, SIGINT, SIGUSR1}) sigaction(s, &sa, nullptr);
}

int RunCoordinator(const protocol::TrainArgs& args) {
  const auto& cfg = args.cfg;
  const int W = args.world_size - 1;
  const int per_worker = cfg.train().batch_size() / W;
  pb::StartInfo start;
  pb::Manifest resumed;
  try {
    PrepareRunDir(args);
    checkpoints::RemoveStaleTemps(args.run_dir);
    if (!args.resume.empty()) {
      std::vector<std::string> problems;
      std::optional<std::pair<std::string, pb::Manifest>> found;
      if (args.resume == "auto") {
        found = checkpoints::FindLatestGood(args.run_dir, &problems);
      } else {
        pb::Manifest m;
        std::string why;
        GDLAM_CHECK(checkpoints::VerifyCheckpoint(args.resume, &m, &why), "--resume {}: {}", args.resume, why);
        found = std::make_pair(args.resume, m);
      }
      for (const auto& p : problems) spdlog::error("damaged checkpoint skipped: {}", p);
      if (found) {
        resumed = found->second;
        GDLAM_CHECK(resumed.seed() == cfg.train().seed(), "{}: written with train.seed = {}, the config has {}",
                    found->first, resumed.seed(), cfg.train().seed());
        start.set_start_step(resumed.step());
        start.set_position(resumed.loader_position());
        start.set_checkpoint_dir(fs::absolute(found->first).string());
        if (resumed.world_size() != W)
          spdlog::info("resuming with {} workers (checkpoint written by {}): the sampler re-shards from position {}", W,
                       resumed.world_size(), resumed.loader_position());
        spdlog::info("resuming from {} (step {})", found->first, resumed.step());
      } else {
        spdlog::info("--resume {}: no checkpoint in {}, starting fresh", args.resume, args.run_dir);
      }
    }
    GDLAM_CHECK(start.start_step() < cfg.train().steps() || cfg.train().steps() == start.start_step(),
                "the checkpoint is at step {}, beyond train.steps = {}", start.start_step(), cfg.train().steps());
  } catch (const UserError& e) {
    start.set_error(e.what());
  }
  protocol::BroadcastProto(&start);
  if (start.has_error()) throw UserError(start.error());

  // Workers' setup reports (errors, tokenizer fingerprint).
  auto hello = Collect(W, -1, std::max(600.0, cfg.train().watchdog_timeout_s()));
  for (const auto& h : hello)
    if (h.has_error()) throw UserError(fmt::format("worker {}: {}", h.rank(), h.error()));
  const uint32_t tokenizer_crc = hello.front().tokenizer_crc32c();
  if (resumed.has_tokenizer_crc32c() && resumed.tokenizer_crc32c() != tokenizer_crc) {
    pb::StepPlan stop;
    stop.set_stop(true);
    SendToAll(stop, W);
    throw UserError(fmt::format("{}: the frozen tokenizer differs from the one this checkpoint was trained with "
                                "(another --weights file or model.tokenizer config)", start.checkpoint_dir()));
  }

  MetricsLog log(args.run_dir);
  // Under scripts/launch.sh --max-restarts: which start of the job this is, counted in every
  // metrics line, and why the one before ended.
  const char* restarts_env = std::getenv("GDLAM_RESTARTS");
  const int restarts = restarts_env ? std::atoi(restarts_env) : -1;
  if (restarts > 0) {
    const char* cause = std::getenv("GDLAM_RESTART_CAUSE");
    spdlog::warn("restart {} of this job (scripts/launch.sh), from step {}; the attempt before ended: {}", restarts,
                 start.start_step(), cause && *cause ? cause : "(no cause given)");
  }
  spdlog::info("training {} steps from step {} on {} worker(s) x {} pairs; logs: {}, {}", cfg.train().steps(),
               start.start_step(), W, per_worker, log.jsonl_path(), log.events_path());

  const int64_t steps = cfg.train().steps();
  const double cpu_t0 = ProcessCpuSeconds();
  int64_t nonfinite_in_row = resumed.nonfinite_in_row(), nonfinite_total = resumed.nonfinite_total();
  const auto run_t0 = Clock::now();
  int exit_code = 0;
  // Past this point the workers are in the step loop: a failure here (disk full, a checkpoint
  // that cannot be committed) must end the whole job, or they would wait for a plan forever.
  try {
  for (int64_t step = start.start_step(); step < steps; ++step) {
    // 1. Plan.
    pb::StepPlan plan = PlanStep(cfg, step);
    const bool last = step == steps - 1;
    const bool stop_at = args.stop_at_step > 0 && step + 1 == args.stop_at_step;
    const bool stop_now = g_stop_signal.load() != 0 || stop_at;
    // While a run of non-finite steps is one short of the limit, every step writes its state, so
    // that stopping on the next one leaves a checkpoint of the last good parameters.
    const bool at_limit = nonfinite_in_row >= cfg.train().max_nonfinite_in_row();
    bool ckpt = last || (step + 1) % cfg.train().checkpoint_every() == 0 || stop_now || at_limit ||
                g_checkpoint.exchange(false);
    std::string tmp;
    if (ckpt) {
      tmp = checkpoints::BeginCheckpoint(args.run_dir, step + 1);
      plan.set_checkpoint_dir(fs::absolute(tmp).string());
    }
    // 2. Send, 3. collect.
    const auto t0 = Clock::now();
    SendToAll(plan, W);
    const auto reports = Collect(W, step, cfg.train().watchdog_timeout_s());
    const double step_s = std::chrono::duration<double>(Clock::now() - t0).count();
    // 4. Log.
    auto m = Aggregate(reports, plan, step_s);
    if (restarts >= 0) m["restarts"] = restarts;
    if (reports.front().skipped()) {
      ++nonfinite_in_row, ++nonfinite_total;
      spdlog::warn("step {}: non-finite loss or gradient, skipped on every worker ({} in a row, {} in all)", step,
                   nonfinite_in_row, nonfinite_total);
    } else {
      nonfinite_in_row = 0;
    }
    const bool too_many = nonfinite_in_row > cfg.train().max_nonfinite_in_row();
    if (step % cfg.train().log_every() == 0 || last || ckpt || too_many) {
      const double elapsed = std::chrono::duration<double>(Clock::now() - run_t0).count();
      const double eta = elapsed / double(step - start.start_step() + 1) * double(steps - step - 1);
      spdlog::info("step {}/{}  loss {:.4f}{}  grad {:.3f}  lr {:.2e}  {:.1f} pairs/s  ETA {}", step + 1, steps,
                   m.at("loss/total"), LossSummary(m), m.at("grad_norm"), plan.lr(), m.at("pairs_per_s"), Hms(eta));
    }
    log.Log(step + 1, m);
    // 5. Maybe checkpoint. A skipped step left the parameters unchanged: the state is the last good one.
    if (too_many)
      spdlog::error("more than train.max_nonfinite_in_row = {} non-finite steps in a row: stopping with a checkpoint of "
                    "the last good state", cfg.train().max_nonfinite_in_row());
    if (ckpt) {
      pb::Manifest man;
      man.set_step(step + 1);
      man.set_world_size(W);
      man.set_seed(cfg.train().seed());
      man.set_loader_position(start.position() + sharding::StepPosition(uint64_t(step + 1 - start.start_step()), W, per_worker));
      man.set_nonfinite_in_row(nonfinite_in_row);
      man.set_nonfinite_total(nonfinite_total);
      man.set_tokenizer_crc32c(tokenizer_crc);
      man.set_config_text(config::ToText(cfg));
      bool written = false;
      for (const auto& r : reports) written = written || r.checkpoint_written();
      GDLAM_ASSERT(written, "checkpoint of step {} not written by worker 0", step + 1);
      WriteFileAtomic((fs::path(tmp) / "config.pbtxt").string(), man.config_text());
      const auto dir = checkpoints::CommitCheckpoint(args.run_dir, tmp, man);
      checkpoints::PruneCheckpoints(args.run_dir, cfg.train().keep_last(), cfg.train().keep_every());
      spdlog::info("checkpoint {} committed", dir);
    }
    if (too_many) {
      exit_code = 3;
      break;
    }
    if (g_stop_signal.load() != 0 && ckpt) {
      spdlog::warn("signal {}: stopped after step {} with a checkpoint", g_stop_signal.load(), step + 1);
      break;
    }
    if (stop_at) {
      spdlog::warn("--stop-at-step {}: stopped with a checkpoint; continue with --resume auto", step + 1);
      break;
    }
  }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "gdlam: error: %s\n", e.what());
    std::fflush(stderr);
    MPI_Abort(MPI_COMM_WORLD, 1);
  }
  pb::StepPlan stop;
  stop.set_stop(true);
  SendToAll(stop, W);
  // The coordinator must not steal a core from the workers (DESIGN 2): say how much it used.
  const double cpu = ProcessCpuSeconds() - cpu_t0;
  const double wall = std::chrono::duration<double>(Clock::now() - run_t0).count();
  spdlog::info("coordinator CPU {:.2f} s over {:.1f} s of training: {:.1f}% of a core", cpu, wall, 100 * cpu / std::max(wall, 1e-9));
  return exit_code;
}

}  // namespace gdlam::coordinator
