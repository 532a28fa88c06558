#include "worker/worker_main.h"

#include <mpi.h>
#include <signal.h>
#include <unistd.h>

#include <spdlog/spdlog.h>

#include <cstdlib>

#include "common/error.h"          // UserError
#include "common/threads.h"        // ChooseThreads
#include "data/mixture.h"          // Mixture
#include "model/device.h"          // OutOfMemoryMessage
#include "proto/messages.pb.h"     // pb::StepPlan, pb::StepReport, pb::StartInfo
#include "worker/communicator.h"   // MakeMpiCommunicator
#include "protocol/mpi_check.h"      // MPI_CHECK
#include "worker/trainer.h"        // Trainer

namespace gdlam::worker {

namespace {
// Test-only switch (issue 4, watchdog test): GDLAM_TEST_STALL=<worker>:<step> makes that worker
// go silent at that step.
bool StallHere(int rank, int64_t step) {
  const char* s = std::getenv("GDLAM_TEST_STALL");
  if (!s) return false;
  int r = -1;
  long long st = -1;
  return std::sscanf(s, "%d:%lld", &r, &st) == 2 && r == rank && st == step;
}
}  // namespace

int RunWorker(const protocol::TrainArgs& args, void* worker_comm) {
  // The coordinator decides about signals; a worker keeps computing until its plan says stop.
  ::signal(SIGINT, SIG_IGN);
  ::signal(SIGTERM, SIG_IGN);
  ::signal(SIGUSR1, SIG_IGN);
  auto comm = MakeMpiCommunicator(worker_comm);
  const int W = comm->size(), rank = comm->rank();
  const auto& cfg = args.cfg;
  // Hosts as MPI groups the workers (by shared memory: one group per node).
  const int hosts = int(comm->AllreduceSumDouble(comm->local_rank() == 0 ? 1.0 : 0.0));
  if (rank == 0) spdlog::info("workers: {} on {} host(s), {} on worker 0's", W, hosts, comm->local_size());
  // The free cores of a host shared among its workers (common/threads.h); deterministic when given.
  ThreadChoice threads = ChooseThreads(cfg.train().intra_op_threads(), comm->local_size());
  threads.threads = int(comm->AllreduceMin(double(threads.threads)));  // every worker the same
  torch::set_num_threads(threads.threads);
  if (rank == 0 && cfg.train().intra_op_threads() == 0)
    spdlog::info("worker threads: {} each (train.intra_op_threads = 0: the free cores over {} worker(s) on a host)",
                 threads.Describe(), comm->local_size());

  pb::StartInfo start;
  protocol::BroadcastProto(&start);
  if (start.has_error()) return 1;  // the coordinator reports it

  pb::StepReport failure;
  std::unique_ptr<data::Mixture> sources;
  std::unique_ptr<Trainer> trainer;
  try {
    sources = data::Mixture::Open(cfg.data());
    if (rank == 0 && sources->size() > 1)
      for (int s = 0; s < sources->size(); ++s)
        spdlog::info("data source {}: {} ({:.1f}% of pairs, stride {}, {} pairs)", s, sources->source(s).name,
                     100 * sources->source(s).share, sources->source(s).pairs.stride(), sources->source(s).pairs.size());
    trainer = std::make_unique<Trainer>(cfg, args.weights, comm.get(), *sources,
                                        data::LoaderState{cfg.train().seed(), uint64_t(start.start_step()), start.position()});
    if (!start.checkpoint_dir().empty()) trainer->Load(start.checkpoint_dir());
  } catch (const std::exception& e) {
    failure.set_error(e.what());
  }
  // Every worker reaches the parameter sync, or none does.
  const bool ok_everywhere = comm->AllreduceMax(failure.has_error() ? 1.0 : 0.0) == 0;
  if (ok_everywhere) {
    try {
      trainer->SyncParameters();
    } catch (const std::exception& e) {
      failure.set_error(e.what());
    }
  }
  if (rank == 0 && trainer && !failure.has_error())
    spdlog::info("optimizer state: {:.1f} MB of AdamW moments per worker ({})", double(trainer->optimizer_state_bytes()) / 1e6,
                 cfg.train().optimizer_sharding() ? fmt::format("sharded over {} workers", W) : std::string("replicated"));
  pb::StepReport hello;  // first message: setup status and the tokenizer fingerprint
  hello.set_rank(rank);
  hello.set_step(-1);
  if (failure.has_error()) hello.set_error(failure.error());
  else if (!ok_everywhere) hello.set_error("another worker failed to start");
  hello.set_tokenizer_crc32c(trainer ? trainer->tokenizer_crc() : 0);
  protocol::SendProto(hello, 0, protocol::kTagReport);
  if (hello.has_error()) return 1;

  while (true) {
    pb::StepPlan plan;
    protocol::RecvProto(&plan, 0, protocol::kTagPlan, 100);
    if (plan.stop()) break;
    pb::StepReport report;
    const auto failed = [&](const std::string& why) {
      report.set_rank(rank);
      report.set_step(plan.step());
      report.set_error(why);
    };
    const auto out_of_memory = [&](torch::Device where) {
      const auto& t = cfg.train();
      failed(model::OutOfMemoryMessage(where, plan.step(), t.batch_size() / W, t.grad_accum(), t.activation_checkpointing()));
    };
    try {
      report = trainer->Step(plan);
      if (!plan.checkpoint_dir().empty()) {
        trainer->Save(plan.checkpoint_dir(), rank == 0);  // parameters are identical on every worker
        if (rank == 0) report.set_checkpoint_written(true);
      }
    } catch (const c10::OutOfMemoryError&) {  // a GPU's allocator (or GDLAM_TEST_OOM): one line, no stack
      out_of_memory(trainer->device());
    } catch (const std::bad_alloc&) {  // the host's
      out_of_memory(torch::kCPU);
    } catch (const std::exception& e) {
      failed(e.what());
    }
    while (StallHere(rank, plan.step())) ::pause();
    protocol::SendProto(report, 0, protocol::kTagReport);
    if (report.has_error()) return 1;
  }
  return 0;
}

}  // namespace gdlam::worker
