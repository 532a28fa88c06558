#include "worker/grad_buckets.h"

#include <chrono>

#include "common/error.h"  // GDLAM_ASSERT

namespace gdlam::worker {

namespace {
double Now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }
}  // namespace

GradBuckets::GradBuckets(std::vector<torch::Tensor> params, const Options& options, Communicator* comm)
    : params_(std::move(params)), comm_(comm), options_(options) {
  GDLAM_ASSERT(options_.reduce_type == torch::kFloat || (options_.on_device && !options_.shard),
               "gradient buckets in {}: on a device reducer, replicated only", c10::toString(options_.reduce_type));
  prescale_ = 1.0f / float(comm_->size());
  // train.bucket_mb counts float32 gradients: the same layout whatever train.grad_reduce (bfloat16
  // buckets then hold half the bytes), so the two reductions group the same parameters.
  const size_t cap = std::max<size_t>(1, size_t(options_.bucket_mb * 1024 * 1024 / sizeof(float)));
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
  total_ = total;
  std::vector<int> parts;
  for (const auto& b : buckets_) parts.push_back(int(b.params.size()));
  order_ = std::make_unique<sharding::IssueOrder>(parts);
  if (options_.shard) {
    std::vector<size_t> sizes;
    for (const auto& b : buckets_) sizes.push_back(b.size);
    if (options_.on_device) {  // equal parts: each bucket moves to its padded place
      layout_ = std::make_unique<sharding::ShardLayout>(sharding::ShardLayout::Padded(sizes, comm_->size(), kAlign));
      for (size_t k = 0; k < buckets_.size(); ++k) {
        const size_t to = layout_->pieces()[k].at(0).flat;
        for (int i : buckets_[k].params) slots_[size_t(i)].offset += to - buckets_[k].offset;
        buckets_[k].offset = to;
      }
      total_ = layout_->total();
    } else {
      layout_ = std::make_unique<sharding::ShardLayout>(sizes, comm_->size(), kPiece);
    }
  }
  if (!options_.on_device) flat_.resize(total_);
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
  GDLAM_ASSERT(options_.on_device, "UseDeviceReducer on host buckets");
  GDLAM_ASSERT(!armed_, "UseDeviceReducer during a backward");
  device_ = device;
  // Zeros: the padding of the sharded layout stays zero (no gradient is written there).
  flat_device_ = torch::zeros({int64_t(total_)}, params_.at(0).options().dtype(options_.reduce_type));
}

torch::Tensor GradBuckets::flat() {
  if (options_.on_device) {
    GDLAM_ASSERT(flat_device_.defined(), "device buckets used before UseDeviceReducer");
    return flat_device_;
  }
  return torch::from_blob(flat_.data(), {int64_t(flat_.size())}, torch::kFloat);
}

torch::Tensor GradBuckets::SlotOf(size_t i) {
  const auto& p = params_[i];
  return flat().narrow(0, int64_t(slots_[i].offset), p.numel()).view(p.sizes());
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
  // MPI reads host memory: the same arithmetic on the device, then one copy down. A bfloat16
  // bucket: the float32 sum, scaled, rounded once.
  if (dst.device() != grad.device() || dst.scalar_type() != grad.scalar_type())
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
      if (options_.shard)
        device_->ReduceScatterSum(flat_device_.data_ptr<float>() + b.offset, layout_->pieces()[size_t(k)].at(0).part);
      else
        device_->AllreduceSum(static_cast<char*>(flat_device_.data_ptr()) + b.offset * flat_device_.element_size(),
                              b.size, options_.reduce_type);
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
  gathered_ = 0;
  if (options_.shard) return t1 - t0;  // the optimizer reads its parts of flat()
  torch::NoGradGuard no_grad;
  for (size_t i = 0; i < params_.size(); ++i) {
    auto src = SlotOf(i);
    if (!params_[i].grad().defined()) params_[i].mutable_grad() = torch::zeros_like(params_[i]);
    params_[i].mutable_grad().copy_(src);
  }
  return t1 - t0;
}

void GradBuckets::StartAllgather(int bucket) {
  GDLAM_ASSERT(options_.shard, "StartAllgather without optimizer sharding");
  if (!device_) return;
  GDLAM_ASSERT(bucket == gathered_, "all-gather of bucket {} out of order (next: {})", bucket, gathered_);
  const auto& piece = layout_->pieces()[size_t(bucket)].at(0);
  device_->Allgather(flat_device_.data_ptr<float>() + piece.flat, piece.part);
  ++gathered_;
}

double GradBuckets::AllgatherParameters() {
  GDLAM_ASSERT(options_.shard, "AllgatherParameters without optimizer sharding");
  const double t0 = Now();
  if (device_) {  // queued, not waited for: its GPU time is inside the step's
    while (gathered_ < num_buckets()) StartAllgather(gathered_);
    device_->JoinCurrentStream();
  } else {
    std::vector<int> handles;
    for (const auto& bucket : layout_->pieces())
      for (const auto& piece : bucket) handles.push_back(comm_->StartAllgather(flat_.data() + piece.flat, piece.counts));
    for (int h : handles) comm_->Wait(h);
  }
  torch::NoGradGuard no_grad;
  for (size_t i = 0; i < params_.size(); ++i) params_[i].copy_(SlotOf(i));
  return device_ ? 0 : Now() - t0;
}

}  // namespace gdlam::worker
