// The run's MPI protocol (DESIGN 2): world rank 0 is the coordinator, ranks 1..W the workers on
// their own communicator. Protobuf messages travel as bytes; the coordinator receives by polling
// with short sleeps so it never spins a core (Open MPI's blocking calls busy-wait).
#pragma once

#include <google/protobuf/message.h>  // google::protobuf::Message

#include <string>

#include "proto/config.pb.h"  // pb::Config

namespace gdlam::protocol {

enum Tag : int { kTagPlan = 11, kTagReport = 12 };

/// Everything `gdlam train` passes to the coordinator and the workers.
struct TrainArgs {
  pb::Config cfg;
  std::string config_path, run_dir, resume, weights;
  bool force = false;
  int64_t stop_at_step = 0;  // > 0: checkpoint after this many steps and exit 0 (preemptible slots)
  int world_size = 0, world_rank = 0;
};

void SendProto(const google::protobuf::Message& m, int dest, int tag);
/// Blocking receive that sleeps between probes (sleep_us) instead of spinning.
void RecvProto(google::protobuf::Message* m, int source, int tag, int sleep_us);
/// Non-blocking: true and fills `m` when a message is waiting.
bool TryRecvProto(google::protobuf::Message* m, int source, int tag);
/// Broadcast from world rank 0 to every rank.
void BroadcastProto(google::protobuf::Message* m);

}  // namespace gdlam::protocol
