// The coordinator (world rank 0, DESIGN 2): plans every step (schedules, checkpoint, stop), sends
// the plan, collects the workers' reports without spinning, logs, commits checkpoints, keeps the
// last K, watches for silent workers and handles SIGTERM / SIGINT / SIGUSR1. The loop reads like
// marian's: plan, send, collect, log, maybe checkpoint.
#pragma once

#include "protocol/protocol.h"  // TrainArgs

namespace gdlam::coordinator {

/// Returns the process exit code (0: finished or stopped by TERM/INT with a checkpoint). Call
/// InstallSignals first.
int RunCoordinator(const protocol::TrainArgs& args);

/// Catches TERM / INT (stop after the next step with a checkpoint) and USR1 (checkpoint and go
/// on). `gdlam train` calls it before rank 0 writes its pid file, so that a stop sent during the
/// setup is kept for the first step instead of killing the rank.
void InstallSignals();

/// Checks a run directory against the config: a run dir written by another config is refused
/// unless `force`. Creates the directory and records the config when it is new.
void PrepareRunDir(const protocol::TrainArgs& args);

}  // namespace gdlam::coordinator
