#include "eval/device_reads.h"

#include "common/error.h"  // GDLAM_ASSERT
#include "model/device.h"  // Synchronize

namespace gdlam::eval {

void DeviceReads::AddTo(double* to, const torch::Tensor& v, int64_t stride) {
  Read r;
  r.add_to = to;
  r.stride = stride;
  Give(r, v.to(torch::kDouble));
}

void DeviceReads::AppendTo(std::vector<float>* dst, const torch::Tensor& v) {
  Read r;
  r.append_to = dst;
  Give(r, v.to(torch::kFloat));
}

void DeviceReads::Give(Read r, const torch::Tensor& v) {
  const auto flat = v.contiguous().view(-1);
  r.n = flat.numel();
  if (flat.is_cpu()) {
    if (queue_.empty()) {  // nothing before it is waiting: land it now
      Land(r, flat);
      return;
    }
    chunks_.push_back(flat.clone());  // behind device values: queued, a copy in case the caller reuses v
    r.chunk = int(chunks_.size()) - 1;
    queue_.push_back(r);
  } else {
    GDLAM_ASSERT(!device_ || *device_ == flat.device(), "device reads from {} and {}", device_->str(),
                 flat.device().str());
    device_ = flat.device();
    Staged& s = flat.scalar_type() == torch::kDouble ? doubles_ : floats_;
    s.values.push_back(flat);
    s.versions.push_back(flat._version());
    s.reads.push_back(queue_.size());
    queue_.push_back(r);
    if (doubles_.values.size() + floats_.values.size() >= kMaxStaged) Flush();
  }
  queued_bytes_ += size_t(flat.nbytes());  // on the device until Flush, then on the host
  if (queued_bytes_ >= kMaxQueuedBytes) Wait();
}

void DeviceReads::Copy(Staged* s) {
  if (s->values.empty()) return;
  for (size_t i = 0; i < s->values.size(); ++i)
    GDLAM_ASSERT(s->values[i]._version() == s->versions[i], "a tensor given to DeviceReads changed in place before Flush");
  const auto joined = s->values.size() == 1 ? s->values[0] : torch::cat(s->values);
  // Pinned, so that the copy is asynchronous (to pageable memory it waits for the stream); the
  // caching host allocator keeps the block from reuse until the copy is done.
  auto host = torch::empty({joined.numel()}, joined.options().device(torch::kCPU).pinned_memory(true));
  host.copy_(joined, /*non_blocking=*/true);
  chunks_.push_back(host);
  int64_t at = 0;
  for (size_t q : s->reads) {
    queue_[q].chunk = int(chunks_.size()) - 1;
    queue_[q].offset = at;
    at += queue_[q].n;
  }
  s->values.clear();
  s->versions.clear();
  s->reads.clear();
}

void DeviceReads::Flush() {
  Copy(&doubles_);
  Copy(&floats_);
}

void DeviceReads::Land(const Read& r, const torch::Tensor& host) {
  if (r.add_to != nullptr) {
    const double* p = host.data_ptr<double>() + r.offset;
    for (int64_t k = 0; k < r.n; ++k) r.add_to[k * r.stride] += p[k];
  } else {
    const float* p = host.data_ptr<float>() + r.offset;
    r.append_to->insert(r.append_to->end(), p, p + r.n);
  }
}

void DeviceReads::Wait() {
  Flush();
  if (device_) model::Synchronize(*device_);
  device_.reset();
  for (const auto& r : queue_) Land(r, chunks_.at(size_t(r.chunk)));
  queue_.clear();
  chunks_.clear();
  queued_bytes_ = 0;
}

}  // namespace gdlam::eval
