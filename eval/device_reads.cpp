#include "eval/device_reads.h"

#include <algorithm>

#include "model/device.h"  // Synchronize

namespace gdlam::eval {

void DeviceReads::AddTo(double* to, const torch::Tensor& v, int64_t stride) {
  Read r;
  r.add_to = to;
  r.stride = stride;
  Give(std::move(r), v.to(torch::kDouble));
}

void DeviceReads::AppendTo(std::vector<float>* dst, const torch::Tensor& v) {
  Read r;
  r.append_to = dst;
  Give(std::move(r), v.to(torch::kFloat));
}

void DeviceReads::Give(Read r, const torch::Tensor& v) {
  const auto flat = v.contiguous().view(-1);
  if (flat.is_cpu()) {
    if (queue_.empty()) {  // nothing before it is waiting: land it now
      r.host = flat;
      Land(r);
      return;
    }
    r.host = flat.clone();  // behind device values: queued, and a copy in case the caller reuses v
  } else {
    // Pinned, so that the copy is asynchronous (to pageable memory it waits for the stream);
    // the caching host allocator keeps the block until the copy is done.
    r.host = torch::empty({flat.numel()}, flat.options().device(torch::kCPU).pinned_memory(true));
    r.host.copy_(flat, /*non_blocking=*/true);
    if (std::find(devices_.begin(), devices_.end(), flat.device()) == devices_.end()) devices_.push_back(flat.device());
  }
  queued_bytes_ += size_t(r.host.nbytes());
  queue_.push_back(std::move(r));
  if (queued_bytes_ >= kMaxQueuedBytes) Wait();
}

void DeviceReads::Land(const Read& r) {
  const int64_t n = r.host.numel();
  if (r.add_to != nullptr) {
    const double* p = r.host.data_ptr<double>();
    for (int64_t k = 0; k < n; ++k) r.add_to[k * r.stride] += p[k];
  } else {
    const float* p = r.host.data_ptr<float>();
    r.append_to->insert(r.append_to->end(), p, p + n);
  }
}

void DeviceReads::Wait() {
  for (const auto& d : devices_) model::Synchronize(d);
  devices_.clear();
  for (const auto& r : queue_) Land(r);
  queue_.clear();
  queued_bytes_ = 0;
}

}  // namespace gdlam::eval
