// Gradient allreduce benchmark (issue 4), run under mpirun with 2+ ranks:
//   the project's bucketed non-blocking path (worker/communicator + fixed-order buckets) against a
//   raw blocking MPI_Allreduce of the same bucket sizes, and against one flat MPI_Allreduce of the
//   whole gradient, in one run. Prints GB/s (algorithm bandwidth: bytes / time) and ratios.
// Usage: mpirun -np 2 bench_allreduce [total_MB=100]
#include <mpi.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <vector>

#include "sharding/shard_layout.h"  // ShardLayout
#include "worker/communicator.h"    // MakeMpiCommunicator
#include "worker/grad_buckets.h"    // GradBuckets::kPiece

using Clock = std::chrono::steady_clock;

int main(int argc, char** argv) {
  MPI_Init(&argc, &argv);
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm comm = MPI_COMM_WORLD;
  auto c = gdlam::worker::MakeMpiCommunicator(&comm);
  const double total_mb = argc > 1 ? std::atof(argv[1]) : 100;
  const size_t n = size_t(total_mb * 1024 * 1024 / 4);
  std::vector<float> buf(n, 1.0f);
  auto time_it = [&](auto&& fn) {
    fn();  // warm-up
    double best = 1e30;
    for (int rep = 0; rep < 5; ++rep) {
      MPI_Barrier(MPI_COMM_WORLD);
      const auto t0 = Clock::now();
      fn();
      best = std::min(best, std::chrono::duration<double>(Clock::now() - t0).count());
    }
    double worst = best;
    MPI_Allreduce(MPI_IN_PLACE, &worst, 1, MPI_DOUBLE, MPI_MAX, MPI_COMM_WORLD);
    return double(n) * 4 / worst / 1e9;
  };
  const double flat = time_it([&] { MPI_Allreduce(MPI_IN_PLACE, buf.data(), int(n), MPI_FLOAT, MPI_SUM, MPI_COMM_WORLD); });
  if (rank == 0) std::printf("one flat MPI_Allreduce of %.0f MB: %.2f GB/s\n", total_mb, flat);
  double best_ours = 0, best_raw = 0, best_mb = 0, best_raw_mb = 0;
  for (double mb : {1.0, 4.0, 16.0, 25.0, 64.0}) {
    const size_t b = std::min(n, size_t(mb * 1024 * 1024 / 4));
    const double raw = time_it([&] {
      for (size_t off = 0; off < n; off += b)
        MPI_Allreduce(MPI_IN_PLACE, buf.data() + off, int(std::min(b, n - off)), MPI_FLOAT, MPI_SUM, MPI_COMM_WORLD);
    });
    const double ours = time_it([&] {
      std::vector<int> h;
      for (size_t off = 0; off < n; off += b) h.push_back(c->StartAllreduceSum(buf.data() + off, std::min(b, n - off)));
      for (int x : h) c->Wait(x);
    });
    if (rank == 0)
      std::printf("buckets of %4.0f MB: ours (non-blocking, in order) %.2f GB/s, raw blocking MPI_Allreduce %.2f GB/s, "
                  "ratio %.3f\n", mb, ours, raw, ours / raw);
    if (ours > best_ours) best_ours = ours, best_mb = mb;
    if (raw > best_raw) best_raw = raw, best_raw_mb = mb;
  }
  if (rank == 0)
    std::printf("best: ours %.2f GB/s (%.0f MB buckets) / raw %.2f GB/s (%.0f MB) = %.3f; ours / one flat allreduce %.3f\n",
                best_ours, best_mb, best_raw, best_raw_mb, best_ours / best_raw, best_ours / flat);
  // Optimizer sharding's collectives (issue 11): the same bucketed allreduce, then the parameters
  // all-gathered in 4 MB pieces, each cut over the ranks as sharding/shard_layout.h does.
  int world = 1;
  MPI_Comm_size(MPI_COMM_WORLD, &world);
  gdlam::sharding::ShardLayout layout({n}, world, gdlam::worker::GradBuckets::kPiece);
  const double ag = time_it([&] {
    std::vector<int> h;
    for (const auto& p : layout.pieces()[0]) h.push_back(c->StartAllgather(buf.data() + p.flat, p.counts));
    for (int x : h) c->Wait(x);
  });
  if (rank == 0)
    std::printf("sharded: all-gather %.2f GB/s; allreduce + all-gather take %.2fx the allreduce alone\n", ag,
                1 + best_ours / ag);
  MPI_Finalize();
  return 0;
}
