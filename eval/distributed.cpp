#include "eval/distributed.h"

#include <mpi.h>

#include <algorithm>
#include <cstdlib>

namespace gdlam::eval {

std::pair<int64_t, int64_t> Ranks::BatchSlice(int64_t n, int64_t batch) const {
  const int64_t batches = (n + batch - 1) / batch;
  return {std::min(n, batches * rank / size * batch), std::min(n, batches * (rank + 1) / size * batch)};
}

Ranks InitRanks() {
  Ranks r;
  // Open MPI's and the PMI launchers' variables: only an mpirun launch initialises MPI, so a plain
  // `gdlam eval` never needs a working MPI runtime.
  if (!std::getenv("OMPI_COMM_WORLD_SIZE") && !std::getenv("PMI_SIZE")) return r;
  int provided = 0;
  MPI_Init_thread(nullptr, nullptr, MPI_THREAD_FUNNELED, &provided);
  MPI_Comm_rank(MPI_COMM_WORLD, &r.rank);
  MPI_Comm_size(MPI_COMM_WORLD, &r.size);
  MPI_Comm local;
  MPI_Comm_split_type(MPI_COMM_WORLD, MPI_COMM_TYPE_SHARED, r.rank, MPI_INFO_NULL, &local);
  MPI_Comm_rank(local, &r.local_rank);
  MPI_Comm_free(&local);
  r.mpi = true;
  return r;
}

void FinalizeRanks(const Ranks& r) {
  if (r.mpi) MPI_Finalize();
}

namespace {

template <typename T>
std::vector<T> Gather(const Ranks& r, const std::vector<T>& local, MPI_Datatype type) {
  if (!r.mpi) return local;
  int count = int(local.size());
  std::vector<int> counts(size_t(r.size)), offsets(size_t(r.size));
  MPI_Gather(&count, 1, MPI_INT, counts.data(), 1, MPI_INT, 0, MPI_COMM_WORLD);
  int total = 0;
  for (int i = 0; i < r.size; ++i) offsets[size_t(i)] = total, total += counts[size_t(i)];
  std::vector<T> all(r.root() ? size_t(total) : 0);
  MPI_Gatherv(local.data(), count, type, all.data(), counts.data(), offsets.data(), type, 0, MPI_COMM_WORLD);
  return all;
}

}  // namespace

std::vector<float> GatherFloats(const Ranks& r, const std::vector<float>& local) {
  return Gather(r, local, MPI_FLOAT);
}

std::vector<int64_t> GatherInts(const Ranks& r, const std::vector<int64_t>& local) {
  return Gather(r, local, MPI_INT64_T);
}

std::vector<double> GatherDoubles(const Ranks& r, const std::vector<double>& local) {
  return Gather(r, local, MPI_DOUBLE);
}

void BroadcastDoubles(const Ranks& r, std::vector<double>* values) {
  if (!r.mpi) return;
  int n = int(values->size());
  MPI_Bcast(&n, 1, MPI_INT, 0, MPI_COMM_WORLD);
  values->resize(size_t(n));
  MPI_Bcast(values->data(), n, MPI_DOUBLE, 0, MPI_COMM_WORLD);
}

bool BroadcastFlag(const Ranks& r, bool value) {
  if (!r.mpi) return value;
  int v = value ? 1 : 0;
  MPI_Bcast(&v, 1, MPI_INT, 0, MPI_COMM_WORLD);
  return v != 0;
}

}  // namespace gdlam::eval
