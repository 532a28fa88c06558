// `gdlam bench all` (issue 11): every performance ratio of the project measured in one run, so
// the noise of this shared machine cancels in each ratio. In-process: the step benches (cache
// speedups, MFU). In child processes of the same build (mpirun gdlam train, bench_allreduce,
// bench_data, bench_checkpoint): data-parallel efficiency and its ceiling, replicated and sharded
// optimizer, communication hidden, allreduce vs raw MPI, loader vs step, checkpoint vs plain write.
#pragma once

#include <nlohmann/json.hpp>

#include <string>

namespace gdlam::bench {

struct SuiteOptions {
  std::string source_dir;  // where configs/ lie
  std::string bin_dir;     // where gdlam and the bench_* programs lie
  bool quick = false;      // skip the paper-config step (minutes)
  int train_steps = 120;   // per data-parallel run (each configuration runs twice)
};

/// Runs everything; returns the JSON (keys as the issue names them, plus "machine") and writes
/// the table to *table.
nlohmann::json RunSuite(const SuiteOptions& opt, std::string* table);

}  // namespace gdlam::bench
