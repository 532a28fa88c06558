// A worker process (world ranks 1..W): join the workers' communicator, build the trainer at the
// coordinator's start point, then take plans and answer with reports until told to stop.
#pragma once

#include "protocol/protocol.h"  // TrainArgs

namespace gdlam::worker {

/// Returns the process exit code.
int RunWorker(const protocol::TrainArgs& args, void* worker_comm);

}  // namespace gdlam::worker
