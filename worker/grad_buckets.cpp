#include "worker/grad_buckets.h"

#include <chrono>

#include "common/error.h"  // GDLAM_ASSERT

namespace gdlam::worker {

namespace {
double Now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }
}  // namespace

GradBuckets::GradBuckets(std::vector<torch::Tensor> params, double bucket_mb, Communicator* comm, bool shard,
                         DeviceReducer* device)
    : params_(std::move(params)), comm_(comm), device_(device), shard_(shard) {
  prescale_ = 1.0f / float(comm_->size());
  const size_t cap = std::max<size_t>(1, size_t(bucket_mb * 1024 * 1024 / sizeof(float)));
  slots_.resize(params_.size());
  seen_.assign(params_.size(), false);
  size_t total = 0;
  for (int i = int(params_.size()) - 1; i >= 0; --i) {  // reverse: the order backward yields them
    const size_t n = size_t(params_[size_t(i)].numel());
    if (buckets_.empty() || (buckets_.back().size + n > cap && !buckets_.back().params.empty())) {
      buckets_.emplace_back();
      buckets_.back().offset = total;
    }
    auto& b = buckets_.back();
    slots_[size_t(i)] = {int(buckets_.size()) - 1, total};
    b.params.push_back(i);
    b.size += n;
    total += n;
  }
  flat_.resize(total);
  std::vector<int> parts;
  for (const auto& b : buckets_) parts.push_back(int(b.params.size()));
  order_ = std::make_unique<sharding::IssueOrder>(parts);
  if (shard_) {
    std::vector<size_t> sizes;
    for (const auto& b : buckets_) sizes.push_back(b.size);
    layout_ = std::make_unique<sharding::ShardLayout>(sizes, comm_->size(), kPiece);
  }
  if (device) UseDeviceReducer(device);
  for (size_t i = 0; i < params_.size(); ++i)
    params_[i].register_hook([this, i](torch::Tensor g) {
      OnGrad(int(i), g);
      return g;
    });
}

std::vector<std::pair<size_t, size_t>> GradBuckets::ParamRanges() const {
  std::vector<std::pair<size_t, size_t>> r;
  for (size_t i = 0; i < params_.size(); ++i) r.emplace_back(slots_[i].offset, size_t(params_[i].numel()));
  return r;
}

void GradBuckets::UseDeviceReducer(DeviceReducer* device) {
  GDLAM_ASSERT(!shard_, "optimizer sharding with a device reducer");
  GDLAM_ASSERT(!armed_, "UseDeviceReducer during a backward");
  device_ = device;
  flat_device_ = torch::zeros({int64_t(flat_.size())}, params_.at(0).options().dtype(torch::kFloat));
  std::vector<float>().swap(flat_);
}

torch::Tensor GradBuckets::SlotOf(size_t i) {
  const auto& p = params_[i];
  if (device_) return flat_device_.narrow(0, int64_t(slots_[i].offset), p.numel()).view(p.sizes());
  return torch::from_blob(flat_.data() + slots_[i].offset, p.sizes(), torch::kFloat);
}

void GradBuckets::BeginBackward(bool communicate) {
  armed_ = communicate;
  order_->Reset();
  first_start_ = 0;
  std::fill(seen_.begin(), seen_.end(), false);
  for (auto& b : buckets_) b.handle = -1, b.started = b.done = false;
}

void GradBuckets::OnGrad(int i, const torch::Tensor& grad) {
  if (!armed_) return;
  auto& p = params_[size_t(i)];
  GDLAM_ASSERT(!seen_[size_t(i)], "gradient of parameter {} arrived twice in one backward", i);
  seen_[size_t(i)] = true;
  // The hook sees this backward's gradient before it is accumulated: add earlier micro-batches.
  torch::NoGradGuard no_grad;
  auto dst = SlotOf(size_t(i));
  if (!device_ && !grad.is_cpu())  // MPI reads host memory: the same arithmetic on the device, then one copy down
    dst.copy_(p.grad().defined() ? (p.grad() + grad).mul_(prescale_) : grad * prescale_);
  else if (p.grad().defined()) torch::add_out(dst, p.grad(), grad).mul_(prescale_);
  else torch::mul_out(dst, grad, prescale_);
  Start(order_->Ready(slots_[size_t(i)].bucket));
  Progress();
}

void GradBuckets::Start(const std::vector<int>& which) {
  for (int k : which) {
    auto& b = buckets_[size_t(k)];
    if (first_start_ == 0) first_start_ = Now();
    if (device_) {  // enqueued after the copies above on this stream; the host goes on
      device_->AllreduceSum(flat_device_.data_ptr<float>() + b.offset, b.size);
      b.done = true;
    } else {
      b.handle = comm_->StartAllreduceSum(flat_.data() + b.offset, b.size);
    }
    b.started = true;
  }
}

void GradBuckets::Progress() {
  if (device_) return;
  for (auto& b : buckets_)
    if (b.started && !b.done) b.done = comm_->Test(b.handle);
}

double GradBuckets::FinishBackward() {
  GDLAM_ASSERT(armed_, "FinishBackward without a communicating backward");
  const double t0 = Now();
  // Parameters that got no gradient in this step contribute zeros (the same set on every worker).
  for (size_t i = 0; i < params_.size(); ++i) {
    if (seen_[i]) continue;
    torch::NoGradGuard no_grad;
    auto dst = SlotOf(i);
    if (params_[i].grad().defined()) dst.copy_(params_[i].grad() * prescale_);
    else dst.zero_();
    seen_[i] = true;
    Start(order_->Ready(slots_[i].bucket));
  }
  GDLAM_ASSERT(order_->all_started(), "{} of {} buckets started after backward", order_->started(), buckets_.size());
  if (device_) device_->JoinCurrentStream();  // the stream waits, not the host
  for (auto& b : buckets_)
    if (!b.done) comm_->Wait(b.handle), b.done = true;
  const double t1 = Now();
  comm_total_s_ = first_start_ > 0 ? t1 - first_start_ : 0;
  armed_ = false;
  if (shard_) return t1 - t0;  // the optimizer reads its parts of flat_
  torch::NoGradGuard no_grad;
  for (size_t i = 0; i < params_.size(); ++i) {
    auto src = SlotOf(i);
    if (!params_[i].grad().defined()) params_[i].mutable_grad() = torch::zeros_like(params_[i]);
    params_[i].mutable_grad().copy_(src);
  }
  return t1 - t0;
}

double GradBuckets::AllgatherParameters() {
  GDLAM_ASSERT(shard_, "AllgatherParameters without optimizer sharding");
  const double t0 = Now();
  std::vector<int> handles;
  for (const auto& bucket : layout_->pieces())
    for (const auto& piece : bucket) handles.push_back(comm_->StartAllgather(flat_.data() + piece.flat, piece.counts));
  for (int h : handles) comm_->Wait(h);
  torch::NoGradGuard no_grad;
  for (size_t i = 0; i < params_.size(); ++i)
    params_[i].copy_(torch::from_blob(flat_.data() + slots_[i].offset, params_[i].sizes(), torch::kFloat));
  return Now() - t0;
}

}  // namespace gdlam::worker
