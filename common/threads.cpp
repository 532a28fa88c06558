#include "common/threads.h"

#include <fmt/format.h>

#include <sched.h>   // sched_getaffinity
#include <unistd.h>  // sysconf

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <fstream>
#include <thread>

namespace gdlam {

namespace {

int AffinityCores() {
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof(set), &set) == 0) return std::max(1, CPU_COUNT(&set));
  return std::max(1, int(::sysconf(_SC_NPROCESSORS_ONLN)));
}

// The 4th field of /proc/loadavg is "running/total": runnable threads right now, this one included.
int Runnable() {
  std::ifstream in("/proc/loadavg");
  double a, b, c;
  int running = 0;
  char slash;
  if (in >> a >> b >> c >> running >> slash) return running;
  return -1;
}

// This job's processes on this machine (Open MPI's, or one).
int JobProcessesHere() {
  if (const char* s = std::getenv("OMPI_COMM_WORLD_LOCAL_SIZE")) return std::max(1, std::atoi(s));
  return 1;
}

}  // namespace

std::string ThreadChoice::Describe() const {
  return fmt::format("{} ({} core(s), {} busy with other processes)", threads, cores, busy_others);
}

ThreadChoice ChooseThreads(int requested, int ranks_here) {
  ThreadChoice c;
  c.cores = AffinityCores();
  if (requested > 0) {
    c.threads = requested;
    return c;
  }
  // A brief look, several samples: a momentary burst (a shell, a compiler's job ending) should
  // not take a core away from a long run.
  int lowest = -1;
  for (int i = 0; i < 5; ++i) {
    const int r = Runnable();
    if (r >= 0) lowest = lowest < 0 ? r : std::min(lowest, r);
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  c.busy_others = lowest < 0 ? 0 : std::max(0, lowest - JobProcessesHere());
  const int free = std::max(1, c.cores - c.busy_others);
  c.threads = std::max(1, free / std::max(1, ranks_here));
  return c;
}

}  // namespace gdlam
