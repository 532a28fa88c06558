// Evaluation on one process or under mpirun (DESIGN 8): every rank takes a contiguous run of
// whole batches of the held-out pairs through the model, and the results are gathered on rank 0
// in pair order. A batch holds the same pairs on any number of ranks, so every tensor computed
// from it is bitwise the one a single process computes (a matrix product's rounding depends on
// its shapes: OpenBLAS picks kernels and blockings by size), and sums are added per batch, then
// over batches in order. Rank 0 alone runs the estimators and writes.
#pragma once

#include <cstdint>
#include <vector>

namespace gdlam::eval {

struct Ranks {
  int rank = 0, size = 1;
  int local_rank = 0;  // index among the ranks on this host (the GPU a rank takes, model/device.h)
  bool mpi = false;    // launched by mpirun (MPI initialised here)
  bool root() const { return rank == 0; }
  /// [begin, end) of rank `rank`'s share of n items, cut at multiples of `batch`: the
  /// ceil(n / batch) batches are shared out contiguously, so batch k always holds items
  /// [k batch, min(n, (k + 1) batch)).
  std::pair<int64_t, int64_t> BatchSlice(int64_t n, int64_t batch) const;
};

/// Initialises MPI when the process was started by mpirun, else a single rank.
Ranks InitRanks();
void FinalizeRanks(const Ranks& r);

/// Concatenates every rank's `local` in rank order; the result is meaningful on rank 0.
std::vector<float> GatherFloats(const Ranks& r, const std::vector<float>& local);
std::vector<int64_t> GatherInts(const Ranks& r, const std::vector<int64_t>& local);
std::vector<double> GatherDoubles(const Ranks& r, const std::vector<double>& local);
/// Rank 0's values to every rank.
void BroadcastDoubles(const Ranks& r, std::vector<double>* values);
/// Rank 0's flag to every rank (a rank-0 failure is announced so the others stop, not hang).
bool BroadcastFlag(const Ranks& r, bool value);

}  // namespace gdlam::eval
