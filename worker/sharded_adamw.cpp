#include "worker/sharded_adamw.h"

#include <cmath>

#include "common/error.h"  // GDLAM_ASSERT

namespace gdlam::worker {

namespace {
torch::Tensor View(float* data, size_t n) { return torch::from_blob(data, {int64_t(n)}, torch::kFloat); }
}  // namespace

ShardedAdamW::ShardedAdamW(std::vector<std::pair<std::string, torch::Tensor>> params, double beta1, double beta2,
                           double eps, double weight_decay, std::vector<bool> decay, GradBuckets* buckets,
                           Communicator* comm)
    : params_(std::move(params)), decay_(std::move(decay)), buckets_(buckets), comm_(comm), beta1_(beta1),
      beta2_(beta2), eps_(eps), wd_(weight_decay) {
  GDLAM_ASSERT(decay_.size() == params_.size(), "ShardedAdamW: {} decay flags for {} parameters", decay_.size(),
               params_.size());
  const auto ranges = buckets_->ParamRanges();
  GDLAM_ASSERT(ranges.size() == params_.size(), "ShardedAdamW: buckets over {} parameters, optimizer over {}",
               ranges.size(), params_.size());
  by_tensor_.assign(params_.size(), std::vector<std::vector<sharding::Segment>>(size_t(comm_->size())));
  for (int r = 0; r < comm_->size(); ++r) {
    auto segs = sharding::Segments(buckets_->layout().Owned(r), ranges);
    for (const auto& s : segs) by_tensor_[size_t(s.tensor)][size_t(r)].push_back(s);
    if (r == comm_->rank()) segments_ = std::move(segs);
  }
  const int64_t n = int64_t(buckets_->layout().shard_size(comm_->rank()));
  const auto on = params_.empty() ? torch::TensorOptions() : params_[0].second.options();  // the parameters' device
  m_ = torch::zeros({n}, on.dtype(torch::kFloat));
  v_ = torch::zeros({n}, on.dtype(torch::kFloat));
}

torch::Tensor ShardedAdamW::GradSquaredParts() {
  // ATen's float sums (cascaded) per segment, at most one 4 MB piece each, added in double on the
  // host in segment order, as the replicated path sums per tensor; the caller reads them with its
  // other values (on a GPU one read per segment would wait once per segment). One float-to-double
  // cast of the whole shard instead took 1.6 s per 50 M parameters (bench_optimizer); BLAS sdot's
  // single float accumulator was 1e-5 off.
  const auto g = buckets_->flat();
  std::vector<torch::Tensor> each;
  for (const auto& s : segments_) each.push_back(g.narrow(0, int64_t(s.flat), int64_t(s.count)).pow(2).sum().reshape({1}));
  return each.empty() ? torch::empty({0}, g.options()) : torch::cat(each);
}

double ShardedAdamW::GradSquaredNorm(const double* parts) {
  double local = 0;
  for (size_t i = 0; i < segments_.size(); ++i) local += parts[i];
  return comm_->AllreduceSumDouble(local);
}

double ShardedAdamW::GradSquaredNorm() {
  const auto host = GradSquaredParts().to(torch::kCPU, torch::kDouble).contiguous();  // float to double: exact
  return GradSquaredNorm(host.data_ptr<double>());
}

void ShardedAdamW::ScaleGrad(double scale) {
  const auto g = buckets_->flat();
  for (const auto& s : segments_) g.narrow(0, int64_t(s.flat), int64_t(s.count)).mul_(scale);
}

double ShardedAdamW::Step(double lr) {
  torch::NoGradGuard no_grad;
  ++t_;
  const double bc1 = 1 - std::pow(beta1_, double(t_)), bc2 = 1 - std::pow(beta2_, double(t_));
  const auto flat = buckets_->flat();
  const auto& pieces = buckets_->layout().pieces();
  int bucket = 0;  // the bucket whose parts are being updated (segments are in flat order)
  for (const auto& s : segments_) {
    // On a GPU each bucket's all-gather starts once its parts are updated (GradBuckets).
    while (bucket + 1 < int(pieces.size()) && s.flat >= pieces[size_t(bucket) + 1].at(0).flat)
      buckets_->StartAllgather(bucket++);
    // The update is made in the parameter itself (every worker holds all of it), from the
    // averaged gradient in flat, which it then overwrites for the all-gather.
    auto p = params_[size_t(s.tensor)].second.view({-1}).narrow(0, int64_t(s.tensor_offset), int64_t(s.count));
    auto g = flat.narrow(0, int64_t(s.flat), int64_t(s.count));
    auto m = m_.narrow(0, int64_t(s.shard), int64_t(s.count)), v = v_.narrow(0, int64_t(s.shard), int64_t(s.count));
    AdamWUpdate(p, g, m, v, decay_[size_t(s.tensor)], lr, beta1_, beta2_, eps_, wd_, bc1, bc2);
    g.copy_(p);
  }
  return buckets_->AllgatherParameters();
}

torch::Tensor ShardedAdamW::GatherMoment(size_t i, bool second) {
  torch::NoGradGuard no_grad;
  const auto& state = second ? v_ : m_;
  const auto& mine = by_tensor_[i][size_t(comm_->rank())];
  std::vector<int> counts;
  for (const auto& segs : by_tensor_[i]) {
    size_t n = 0;
    for (const auto& s : segs) n += s.count;
    counts.push_back(int(n));
  }
  std::vector<float> send(size_t(counts[size_t(comm_->rank())]));
  size_t pos = 0;
  for (const auto& s : mine) {
    View(send.data() + pos, s.count).copy_(state.narrow(0, int64_t(s.shard), int64_t(s.count)));
    pos += s.count;
  }
  const auto& p = params_[i].second;
  if (comm_->rank() != 0) {
    comm_->Gather(send.data(), nullptr, counts, 0);
    return {};
  }
  std::vector<float> recv(size_t(p.numel()));
  comm_->Gather(send.data(), recv.data(), counts, 0);
  auto whole = torch::empty({p.numel()});
  pos = 0;
  for (const auto& segs : by_tensor_[i])  // rank order, each rank's segments in flat order
    for (const auto& s : segs) {
      whole.narrow(0, int64_t(s.tensor_offset), int64_t(s.count)).copy_(View(recv.data() + pos, s.count));
      pos += s.count;
    }
  return whole.view(p.sizes());
}

void ShardedAdamW::GatherMoments(std::vector<torch::Tensor>* exp_avg, std::vector<torch::Tensor>* exp_avg_sq) {
  exp_avg->clear(), exp_avg_sq->clear();
  for (size_t i = 0; i < params_.size(); ++i) {
    auto m = GatherMoment(i, false), v = GatherMoment(i, true);
    if (comm_->rank() == 0) exp_avg->push_back(m), exp_avg_sq->push_back(v);
  }
}

void ShardedAdamW::LoadMoments(const std::vector<torch::Tensor>& exp_avg, const std::vector<torch::Tensor>& exp_avg_sq) {
  GDLAM_ASSERT(exp_avg.size() == params_.size() && exp_avg_sq.size() == params_.size(),
               "LoadMoments: {} / {} moments for {} parameters", exp_avg.size(), exp_avg_sq.size(), params_.size());
  torch::NoGradGuard no_grad;
  for (const auto& s : segments_) {
    m_.narrow(0, int64_t(s.shard), int64_t(s.count))
        .copy_(exp_avg[size_t(s.tensor)].reshape({-1}).narrow(0, int64_t(s.tensor_offset), int64_t(s.count)));
    v_.narrow(0, int64_t(s.shard), int64_t(s.count))
        .copy_(exp_avg_sq[size_t(s.tensor)].reshape({-1}).narrow(0, int64_t(s.tensor_offset), int64_t(s.count)));
  }
}

}  // namespace gdlam::worker
