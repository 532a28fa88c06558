#include "worker/nccl_reducer.h"

#include "common/error.h"  // GDLAM_CHECK

#ifdef GDLAM_WITH_NCCL
#include <c10/cuda/CUDAGuard.h>   // CUDAGuard
#include <c10/cuda/CUDAStream.h>  // getCurrentCUDAStream, getStreamFromPool
#include <cuda_runtime_api.h>
#include <nccl.h>

#include <condition_variable>
#include <deque>
#include <mutex>
#include <thread>
#include <vector>
#endif

namespace gdlam::worker {

#ifdef GDLAM_WITH_NCCL
bool BuiltWithNccl() { return true; }

namespace {

void CudaCheck(cudaError_t e, const char* what) {
  GDLAM_CHECK(e == cudaSuccess, "CUDA: {} failed: {}", what, cudaGetErrorString(e));
}

void NcclCheck(ncclResult_t r, const char* what) {
  GDLAM_CHECK(r == ncclSuccess, "NCCL: {} failed: {} ({})", what, ncclGetErrorString(r), ncclGetLastError(nullptr));
}

class NcclReducer final : public DeviceReducer {
 public:
  NcclReducer(Communicator* comm, torch::Device device)
      : device_(device), stream_(c10::cuda::getStreamFromPool(/*isHighPriority=*/true, device.index())),
        rank_(comm->rank()) {
    c10::cuda::CUDAGuard guard(device);
    // Worker 0's id and whether it got one: the others do not wait in NCCL for a worker that failed.
    struct {
      int ok = 0;
      ncclUniqueId id;
    } start;
    ncclResult_t got = ncclSuccess;
    if (comm->rank() == 0) start.ok = (got = ncclGetUniqueId(&start.id)) == ncclSuccess;
    comm->BroadcastBytes(&start, sizeof(start), 0);
    if (comm->rank() == 0) NcclCheck(got, "ncclGetUniqueId");
    GDLAM_CHECK(start.ok, "NCCL: worker 0 could not make the communicator's id");
    NcclCheck(ncclCommInitRank(&nccl_, comm->size(), start.id, comm->rank()), "ncclCommInitRank");
    CudaCheck(cudaEventCreate(&first_), "cudaEventCreate");  // timing events
    CudaCheck(cudaEventCreate(&last_), "cudaEventCreate");
    thread_ = std::thread([this] { Issue(); });
  }

  ~NcclReducer() override {
    {
      std::lock_guard<std::mutex> lock(mu_);
      stop_ = true;
    }
    cv_.notify_all();
    thread_.join();
    // Collectives never joined (a step that failed midway) or a failed one may wait forever for
    // the other workers: abort the communicator instead of waiting for them.
    if (issued_ != joined_through_ || !error_.empty()) {
      ncclCommAbort(nccl_);
    } else {
      cudaStreamSynchronize(stream_.stream());
      ncclCommDestroy(nccl_);
    }
    cudaEventDestroy(first_);
    cudaEventDestroy(last_);
  }

  void AllreduceSum(void* data, size_t n, torch::ScalarType type) override {
    GDLAM_ASSERT(type == torch::kFloat || type == torch::kBFloat16, "NCCL all-reduce of {}", c10::toString(type));
    Enqueue({Op::kAllreduce, data, n, type == torch::kFloat ? ncclFloat : ncclBfloat16, nullptr});
  }
  void ReduceScatterSum(float* data, size_t part) override { Enqueue({Op::kReduceScatter, data, part, ncclFloat, nullptr}); }
  void Allgather(float* data, size_t part) override { Enqueue({Op::kAllgather, data, part, ncclFloat, nullptr}); }

  void JoinCurrentStream() override {
    c10::cuda::CUDAGuard guard(device_);
    std::unique_lock<std::mutex> lock(mu_);
    done_cv_.wait(lock, [this] { return issued_ == enqueued_; });
    GDLAM_CHECK(error_.empty(), "{}", error_);
    joined_through_ = issued_;
    if (step_issued_ == 0) {  // nothing this step: no interval to report (not the previous step's)
      joined_ = false;
      return;
    }
    CudaCheck(cudaEventRecord(last_, stream_.stream()), "cudaEventRecord");
    CudaCheck(cudaStreamWaitEvent(c10::cuda::getCurrentCUDAStream(device_.index()).stream(), last_, 0),
              "cudaStreamWaitEvent");
    joined_ = true;
    step_issued_ = 0;
  }

  double LastSeconds() override {
    std::lock_guard<std::mutex> lock(mu_);
    if (!joined_) return 0;
    float ms = 0;
    if (cudaEventSynchronize(last_) != cudaSuccess || cudaEventElapsedTime(&ms, first_, last_) != cudaSuccess) return 0;
    return double(ms) / 1e3;
  }

 private:
  enum class Op { kAllreduce, kReduceScatter, kAllgather };
  struct Task {
    Op op;
    void* data;
    size_t n;  // all-reduce: elements; reduce-scatter and all-gather: one worker's part
    ncclDataType_t type;
    cudaEvent_t ready;
  };

  // In place as NCCL defines it: the part of worker r is at data + r * n.
  ncclResult_t Run(const Task& t, cudaStream_t s) {
    if (t.op == Op::kAllreduce) return ncclAllReduce(t.data, t.data, t.n, t.type, ncclSum, nccl_, s);
    float* base = static_cast<float*>(t.data);
    float* mine = base + size_t(rank_) * t.n;
    if (t.op == Op::kReduceScatter) return ncclReduceScatter(base, mine, t.n, ncclFloat, ncclSum, nccl_, s);
    return ncclAllGather(mine, base, t.n, ncclFloat, nccl_, s);
  }

  // Queued for the issuing thread after an event on the caller's current stream.
  void Enqueue(Task t) {
    c10::cuda::CUDAGuard guard(device_);
    CudaCheck(cudaEventCreateWithFlags(&t.ready, cudaEventDisableTiming), "cudaEventCreateWithFlags");
    CudaCheck(cudaEventRecord(t.ready, c10::cuda::getCurrentCUDAStream(device_.index()).stream()), "cudaEventRecord");
    {
      std::lock_guard<std::mutex> lock(mu_);
      queue_.push_back(t);
      ++enqueued_;
    }
    cv_.notify_all();
  }

  // The one thread that calls NCCL: tasks in the order they were enqueued.
  void Issue() {
    c10::cuda::CUDAGuard guard(device_);
    while (true) {
      Task t;
      bool first = false;
      {
        std::unique_lock<std::mutex> lock(mu_);
        cv_.wait(lock, [this] { return stop_ || !queue_.empty(); });
        if (queue_.empty()) return;  // stop_
        t = queue_.front();
        queue_.pop_front();
        first = step_issued_ == 0;
      }
      std::string err;
      bool failed_before = false;
      {
        std::lock_guard<std::mutex> lock(mu_);
        failed_before = !error_.empty();
      }
      const auto s = stream_.stream();
      if (failed_before) err = "skipped after an earlier failure";  // issue nothing more
      else if (cudaStreamWaitEvent(s, t.ready, 0) != cudaSuccess) err = "cudaStreamWaitEvent failed";
      cudaEventDestroy(t.ready);  // released once the wait is done
      if (err.empty() && first && cudaEventRecord(first_, s) != cudaSuccess) err = "cudaEventRecord failed";
      if (err.empty()) {
        const ncclResult_t r = Run(t, s);
        if (r != ncclSuccess) err = std::string("NCCL: a collective failed: ") + ncclGetErrorString(r);
      }
      {
        std::lock_guard<std::mutex> lock(mu_);
        ++issued_, ++step_issued_;
        if (!err.empty() && error_.empty()) error_ = err;
      }
      done_cv_.notify_all();
    }
  }

  torch::Device device_;
  c10::cuda::CUDAStream stream_;
  int rank_;
  ncclComm_t nccl_ = nullptr;
  cudaEvent_t first_ = nullptr, last_ = nullptr;
  std::thread thread_;
  std::mutex mu_;
  std::condition_variable cv_, done_cv_;
  std::deque<Task> queue_;
  size_t enqueued_ = 0, issued_ = 0, step_issued_ = 0, joined_through_ = 0;
  bool stop_ = false, joined_ = false;
  std::string error_;
};

}  // namespace

std::unique_ptr<DeviceReducer> MakeNcclReducer(Communicator* comm, torch::Device device) {
  GDLAM_CHECK(device.is_cuda(), "the NCCL gradient all-reduce needs a CUDA device, not {}", device.str());
  return std::make_unique<NcclReducer>(comm, device);
}

#else
bool BuiltWithNccl() { return false; }

std::unique_ptr<DeviceReducer> MakeNcclReducer(Communicator*, torch::Device) {
  throw UserError("train.nccl = true on a GPU: this build has no NCCL (none was found when it was configured); "
                  "set train.nccl = false to reduce the gradients over MPI through host memory");
}
#endif

}  // namespace gdlam::worker
