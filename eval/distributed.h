// Evaluation on one process or under mpirun (DESIGN 8): every rank takes a contiguous slice of
// the held-out pairs through the model, and the results are gathered on rank 0 in pair order, so
// the numbers do not depend on the number of ranks. Rank 0 alone runs the estimators and writes.
#pragma once

#include <cstdint>
#include <vector>

namespace gdlam::eval {

struct Ranks {
  int rank = 0, size = 1;
  bool mpi = false;  // launched by mpirun (MPI initialised here)
  bool root() const { return rank == 0; }
  /// [begin, end) of rank `rank`'s share of n items.
  std::pair<int64_t, int64_t> Slice(int64_t n) const;
};

/// Initialises MPI when the process was started by mpirun, else a single rank.
Ranks InitRanks();
void FinalizeRanks(const Ranks& r);

/// Concatenates every rank's `local` in rank order; the result is meaningful on rank 0.
std::vector<float> GatherFloats(const Ranks& r, const std::vector<float>& local);
std::vector<int64_t> GatherInts(const Ranks& r, const std::vector<int64_t>& local);
/// Element-wise sum over ranks, result on every rank.
void SumInPlace(const Ranks& r, std::vector<double>* values);
/// Rank 0's values to every rank.
void BroadcastDoubles(const Ranks& r, std::vector<double>* values);
/// Rank 0's flag to every rank (a rank-0 failure is announced so the others stop, not hang).
bool BroadcastFlag(const Ranks& r, bool value);

}  // namespace gdlam::eval
