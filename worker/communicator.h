// Communication between the data-parallel workers, behind a small interface (STYLE "worker/",
// marian's split) so the training step can run in-process in tests (LocalCommunicator, W = 1)
// and over Open MPI in runs. MPI itself stays out of this header.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

namespace gdlam::worker {

class Communicator {
 public:
  virtual ~Communicator() = default;
  virtual int rank() const = 0;  // worker index 0..W-1
  virtual int size() const = 0;  // W
  /// This worker's index among the workers on its host, and how many share that host (the
  /// GPU a worker takes, model/device.h).
  virtual int local_rank() const = 0;
  virtual int local_size() const = 0;
  virtual void Broadcast(float* data, size_t n, int root) = 0;
  /// Raw bytes from `root` (the NCCL communicator's unique id).
  virtual void BroadcastBytes(void* data, size_t n, int root) = 0;
  virtual void AllreduceSum(float* data, size_t n) = 0;
  virtual double AllreduceMax(double v) = 0;
  virtual double AllreduceMin(double v) = 0;
  /// Starts a non-blocking in-place sum; returns a handle for Test / Wait.
  virtual int StartAllreduceSum(float* data, size_t n) = 0;
  /// Drives progress; true once the operation has completed.
  virtual bool Test(int handle) = 0;
  virtual void Wait(int handle) = 0;
  /// A double summed over the workers (blocking).
  virtual double AllreduceSumDouble(double v) = 0;
  /// Optimizer sharding (sharding/shard_layout.h), `counts[r]` floats per worker. Non-blocking
  /// in-place all-gather: worker r's part lies at its offset in `data` on r and reaches every
  /// worker's `data` at the same offset.
  virtual int StartAllgather(float* data, const std::vector<int>& counts) = 0;
  /// Blocking gather: worker r's `counts[r]` floats at `send` land one after another, in rank
  /// order, in `recv` on `root` (recv is unused elsewhere).
  virtual void Gather(const float* send, float* recv, const std::vector<int>& counts, int root) = 0;
};

/// The single-worker stand-in: every collective is the identity.
std::unique_ptr<Communicator> MakeLocalCommunicator();

/// Over an MPI communicator (MPI_Comm passed as its integer/pointer handle value).
std::unique_ptr<Communicator> MakeMpiCommunicator(void* mpi_comm);

}  // namespace gdlam::worker
