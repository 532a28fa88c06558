// gdlam train: under mpirun, world rank 0 coordinates and ranks 1..W train (DESIGN 2).
#include <mpi.h>

#include <spdlog/spdlog.h>

#include <cstdio>
#include <filesystem>
#include <fstream>

#include <unistd.h>

#include "apps/commands.h"
#include "common/error.h"             // UserError, GDLAM_CHECK
#include "common/log.h"               // InitLogging
#include "coordinator/coordinator.h"  // RunCoordinator, InstallSignals
#include "protocol/protocol.h"          // TrainArgs
#include "worker/worker_main.h"       // RunWorker

namespace gdlam::apps {

namespace {

int Train(protocol::TrainArgs args, const ConfigArgs& cfg_args, const std::string& level) {
  // Serialized, not funneled: a GPU worker reducing over MPI (train.nccl = false) calls MPI from
  // its gradient hooks, which run on LibTorch's autograd thread while the main thread waits.
  int provided = 0;
  MPI_Init_thread(nullptr, nullptr, MPI_THREAD_SERIALIZED, &provided);
  MPI_Comm_size(MPI_COMM_WORLD, &args.world_size);
  MPI_Comm_rank(MPI_COMM_WORLD, &args.world_rank);
  spdlog::drop_all();
  InitLogging(level, args.world_rank);
  // Checks every rank can make alone, before any communication: all fail the same way, rank 0
  // says why once.
  std::string error;
  try {
    GDLAM_CHECK(provided >= MPI_THREAD_SERIALIZED,
                "this MPI library gives thread level {}; gdlam train needs MPI_THREAD_SERIALIZED ({})", provided,
                int(MPI_THREAD_SERIALIZED));
    args.cfg = cfg_args.Load(args.weights);
    const int W = args.world_size - 1;
    GDLAM_CHECK(W >= 1, "gdlam train needs 1 coordinator + at least 1 worker, got {} rank(s): launch with "
                "scripts/launch.sh (mpirun -np 1+W)", args.world_size);
    const auto& t = args.cfg.train();
    GDLAM_CHECK(t.batch_size() % W == 0, "{}: train.batch_size = {} does not divide by the {} workers", cfg_args.path,
                t.batch_size(), W);
    GDLAM_CHECK((t.batch_size() / W) % t.grad_accum() == 0,
                "{}: the per-worker batch {} does not divide into train.grad_accum = {} micro-batches", cfg_args.path,
                t.batch_size() / W, t.grad_accum());
    GDLAM_CHECK(args.resume.empty() || args.resume == "auto" || std::filesystem::is_directory(args.resume),
                "--resume {}: expected 'auto' or a checkpoint directory", args.resume);
  } catch (const UserError& e) {
    error = e.what();
  }
  if (!error.empty()) {
    if (args.world_rank == 0) std::fprintf(stderr, "gdlam: error: %s\n", error.c_str());
    MPI_Finalize();
    return 1;
  }
  // The coordinator catches a stop before anyone can know its pid (scripts/launch.sh reads it).
  if (args.world_rank == 0) coordinator::InstallSignals();
  {  // every rank's pid, so an operator (or a test) can signal a given rank
    std::error_code ec;
    std::filesystem::create_directories(args.run_dir, ec);
    std::ofstream(std::filesystem::path(args.run_dir) / fmt::format("rank-{}.pid", args.world_rank)) << ::getpid() << "\n";
  }
  MPI_Comm workers;
  MPI_Comm_split(MPI_COMM_WORLD, args.world_rank == 0 ? MPI_UNDEFINED : 1, args.world_rank, &workers);
  int code = 0;
  try {
    code = args.world_rank == 0 ? coordinator::RunCoordinator(args) : worker::RunWorker(args, &workers);
  } catch (const UserError& e) {
    if (args.world_rank == 0) std::fprintf(stderr, "gdlam: error: %s\n", e.what());
    code = 1;
  }
  if (workers != MPI_COMM_NULL) MPI_Comm_free(&workers);
  MPI_Finalize();
  return code;
}

}  // namespace

void AddTrain(CLI::App* app, const std::string* level, int* exit_code) {
  auto* cmd = app->add_subcommand("train", "train under mpirun: rank 0 coordinates, ranks 1..W train");
  auto cfg_args = std::make_shared<ConfigArgs>();
  auto args = std::make_shared<protocol::TrainArgs>();
  cfg_args->Add(cmd, true);
  cmd->add_option("--run-dir", args->run_dir, "where checkpoints, metrics.jsonl and TensorBoard events go")->required();
  cmd->add_option("--resume", args->resume, "'auto' (newest good checkpoint of --run-dir) or a checkpoint directory");
  cmd->add_option("--weights", args->weights, "tokenizer model.safetensors (overrides model.tokenizer.weights)");
  cmd->add_flag("--force", args->force, "continue a run directory written by another config");
  cmd->add_option("--stop-at-step", args->stop_at_step, "checkpoint after this many steps and exit 0 (resume later)")
      ->check(CLI::PositiveNumber);
  cmd->callback([=] {
    args->config_path = cfg_args->path;
    *exit_code = Train(*args, *cfg_args, *level);
  });
}

}  // namespace gdlam::apps
