#include "worker/communicator.h"

#include <mpi.h>

#include <algorithm>
#include <deque>
#include <vector>

#include "common/error.h"       // GDLAM_ASSERT
#include "protocol/mpi_check.h"  // MPI_CHECK

namespace gdlam::worker {

namespace {

class LocalCommunicator final : public Communicator {
 public:
  int rank() const override { return 0; }
  int size() const override { return 1; }
  int local_rank() const override { return 0; }
  int local_size() const override { return 1; }
  void Broadcast(float*, size_t, int) override {}
  void BroadcastBytes(void*, size_t, int) override {}
  void AllreduceSum(float*, size_t) override {}
  double AllreduceMax(double v) override { return v; }
  double AllreduceMin(double v) override { return v; }
  int StartAllreduceSum(float*, size_t) override { return 0; }
  bool Test(int) override { return true; }
  void Wait(int) override {}
  double AllreduceSumDouble(double v) override { return v; }
  int StartAllgather(float*, const std::vector<int>&) override { return 0; }
  void Gather(const float* send, float* recv, const std::vector<int>& counts, int) override {
    std::copy(send, send + counts.at(0), recv);
  }
};

class MpiCommunicator final : public Communicator {
 public:
  explicit MpiCommunicator(MPI_Comm comm) : comm_(comm) {
    MPI_CHECK(MPI_Comm_rank(comm_, &rank_));
    MPI_CHECK(MPI_Comm_size(comm_, &size_));
    // The workers that share this host's memory (so its GPUs), ranked as in comm.
    MPI_Comm local;
    MPI_CHECK(MPI_Comm_split_type(comm_, MPI_COMM_TYPE_SHARED, rank_, MPI_INFO_NULL, &local));
    MPI_CHECK(MPI_Comm_rank(local, &local_rank_));
    MPI_CHECK(MPI_Comm_size(local, &local_size_));
    MPI_CHECK(MPI_Comm_free(&local));
  }
  int rank() const override { return rank_; }
  int size() const override { return size_; }
  int local_rank() const override { return local_rank_; }
  int local_size() const override { return local_size_; }
  void Broadcast(float* data, size_t n, int root) override {
    for (size_t off = 0; off < n; off += kChunk)
      MPI_CHECK(MPI_Bcast(data + off, int(std::min(kChunk, n - off)), MPI_FLOAT, root, comm_));
  }
  void BroadcastBytes(void* data, size_t n, int root) override {
    GDLAM_ASSERT(n <= size_t(1) << 30, "BroadcastBytes of {} bytes", n);
    MPI_CHECK(MPI_Bcast(data, int(n), MPI_BYTE, root, comm_));
  }
  void AllreduceSum(float* data, size_t n) override {
    for (size_t off = 0; off < n; off += kChunk)
      MPI_CHECK(MPI_Allreduce(MPI_IN_PLACE, data + off, int(std::min(kChunk, n - off)), MPI_FLOAT, MPI_SUM, comm_));
  }
  double AllreduceMax(double v) override {
    MPI_CHECK(MPI_Allreduce(MPI_IN_PLACE, &v, 1, MPI_DOUBLE, MPI_MAX, comm_));
    return v;
  }
  double AllreduceMin(double v) override {
    MPI_CHECK(MPI_Allreduce(MPI_IN_PLACE, &v, 1, MPI_DOUBLE, MPI_MIN, comm_));
    return v;
  }
  // A bucket travels as pieces of at most kPiece floats: Open MPI's non-blocking allreduce
  // (libnbc) loses bandwidth on large messages (bench_allreduce: 4 MB pieces keep it near the
  // blocking rate), while the bucket stays the unit of ordering and of overlap.
  int StartAllreduceSum(float* data, size_t n) override {
    handles_.emplace_back();
    for (size_t off = 0; off < n; off += kPiece) {
      handles_.back().push_back(MPI_REQUEST_NULL);
      MPI_CHECK(MPI_Iallreduce(MPI_IN_PLACE, data + off, int(std::min(kPiece, n - off)), MPI_FLOAT, MPI_SUM, comm_,
                               &handles_.back().back()));
    }
    return int(handles_.size()) - 1;
  }
  bool Test(int handle) override {
    auto& reqs = handles_.at(size_t(handle));
    int done = 0;
    MPI_CHECK(MPI_Testall(int(reqs.size()), reqs.data(), &done, MPI_STATUSES_IGNORE));
    return done != 0;
  }
  double AllreduceSumDouble(double v) override {
    MPI_CHECK(MPI_Allreduce(MPI_IN_PLACE, &v, 1, MPI_DOUBLE, MPI_SUM, comm_));
    return v;
  }
  int StartAllgather(float* data, const std::vector<int>& counts) override {
    GDLAM_ASSERT(int(counts.size()) == size_, "all-gather with {} counts over {} workers", counts.size(), size_);
    // MPI keeps the count and displacement arrays until completion: they live with the handle.
    auto& displs = displs_.emplace_back(Displacements(counts));
    auto& kept = counts_.emplace_back(counts);
    handles_.emplace_back(1, MPI_REQUEST_NULL);
    MPI_CHECK(MPI_Iallgatherv(MPI_IN_PLACE, 0, MPI_FLOAT, data, kept.data(), displs.data(), MPI_FLOAT, comm_,
                              &handles_.back().back()));
    return int(handles_.size()) - 1;
  }
  void Gather(const float* send, float* recv, const std::vector<int>& counts, int root) override {
    const auto displs = Displacements(counts);
    MPI_CHECK(MPI_Gatherv(send, counts[size_t(rank_)], MPI_FLOAT, recv, counts.data(), displs.data(), MPI_FLOAT, root, comm_));
  }
  void Wait(int handle) override {
    auto& reqs = handles_.at(size_t(handle));
    MPI_CHECK(MPI_Waitall(int(reqs.size()), reqs.data(), MPI_STATUSES_IGNORE));
    // Every handle of a step has been waited on once the last one is: recycle the slots.
    bool all_done = true;
    for (const auto& h : handles_)
      for (auto r : h) all_done = all_done && r == MPI_REQUEST_NULL;
    if (all_done) handles_.clear(), displs_.clear(), counts_.clear();
  }

 private:
  static std::vector<int> Displacements(const std::vector<int>& counts) {
    std::vector<int> d(counts.size(), 0);
    for (size_t r = 1; r < counts.size(); ++r) d[r] = d[r - 1] + counts[r - 1];
    return d;
  }
  static constexpr size_t kChunk = size_t(1) << 28;  // MPI counts are int
  static constexpr size_t kPiece = size_t(1) << 20;  // 4 MB of floats
  MPI_Comm comm_;
  int rank_ = 0, size_ = 1, local_rank_ = 0, local_size_ = 1;
  std::vector<std::vector<MPI_Request>> handles_;  // [handle][piece]
  std::deque<std::vector<int>> displs_, counts_;   // all-gather arguments until completion (stable addresses)
};

}  // namespace

std::unique_ptr<Communicator> MakeLocalCommunicator() { return std::make_unique<LocalCommunicator>(); }

std::unique_ptr<Communicator> MakeMpiCommunicator(void* mpi_comm) {
  return std::make_unique<MpiCommunicator>(*static_cast<MPI_Comm*>(mpi_comm));
}

}  // namespace gdlam::worker
