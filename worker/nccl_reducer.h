// The gradient all-reduce of CUDA workers over NCCL (DESIGN 2), beside the MPI communicator,
// which stays for control messages and for CPU workers. One NCCL communicator over the workers
// (its unique id broadcast over MPI); collectives run on a communication stream of their own,
// each after an event recorded on the compute stream when its bucket is filled, so they overlap
// the rest of backward; the compute stream then waits on the last of them, so the host never
// blocks on the GPU before the optimizer. One thread of the reducer's own issues every NCCL
// call, in the order they were enqueued (the buckets' fixed order, sharding/issue_order.h), the
// same on every worker. NCCL and CUDA types stay out of this header.
#pragma once

#include <torch/torch.h>

#include <cstddef>
#include <memory>

#include "worker/communicator.h"  // Communicator

namespace gdlam::worker {

class DeviceReducer {
 public:
  virtual ~DeviceReducer() = default;
  /// Each call enqueues one in-place collective over the workers on device memory that outlives
  /// the step, after the work the calling thread's current stream has queued so far.
  /// The sum of `n` elements at `data` (float or bfloat16: train.grad_reduce).
  virtual void AllreduceSum(void* data, size_t n, torch::ScalarType type) = 0;
  /// Optimizer sharding: `data` holds W parts of `part` floats; afterwards worker r's part
  /// (at data + r * part) holds the sum of every worker's part r, the others are unspecified.
  virtual void ReduceScatterSum(float* data, size_t part) = 0;
  /// Optimizer sharding: worker r's part (at data + r * part) reaches every worker's `data`.
  virtual void Allgather(float* data, size_t part) = 0;
  /// Makes the calling thread's current stream wait for every collective enqueued so far; waits
  /// on the host only until they have been issued (never for the GPU).
  virtual void JoinCurrentStream() = 0;
  /// Seconds from the first collective's start to the last's end before the last join (read
  /// from CUDA events after the step's host read has synchronised; 0 before any).
  virtual double LastSeconds() = 0;
};

/// True when this build has NCCL (GDLAM_WITH_NCCL).
bool BuiltWithNccl();

/// NCCL over the workers of `comm` on `device` (a CUDA device, current). A collective call: every
/// worker of `comm` must make it. A UserError where the build has no NCCL or NCCL fails to start.
std::unique_ptr<DeviceReducer> MakeNcclReducer(Communicator* comm, torch::Device device);

}  // namespace gdlam::worker
