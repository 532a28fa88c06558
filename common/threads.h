// How many threads a process should compute with when the user leaves it to us (issue 9). On a
// small shared machine the cores may already be busy: another training run or an evaluation
// beside it. Starting as many OpenMP threads as there are cores then makes both jobs 4-5x
// slower instead of 2x (bench/bench_threads.sh). So the default counts the cores that are free
// for this process: the cores it may run on (its affinity mask), less the threads other
// processes keep running (the kernel's runnable count, the lowest of a few samples, less this
// job's own ranks), shared among this job's ranks on the node.
#pragma once

#include <string>

namespace gdlam {

struct ThreadChoice {
  int threads = 1;
  int cores = 1;        // in the affinity mask
  int busy_others = 0;  // runnable threads of other processes when we looked
  std::string Describe() const;  // "1 (2 cores, 2 busy with other processes)"
};

/// `requested` > 0 is taken as is; 0 chooses from the free cores, divided by `ranks_here` (the
/// ranks of this job computing on this machine).
ThreadChoice ChooseThreads(int requested, int ranks_here);

}  // namespace gdlam
