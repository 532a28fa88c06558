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
  segments_ = sharding::Segments(buckets_->layout().Owned(comm_->rank()), ranges);
  const int64_t n = int64_t(buckets_->layout().shard_size(comm_->rank()));
  m_ = torch::zeros({n});
  v_ = torch::zeros({n});
}

double ShardedAdamW::GradSquaredNorm() {
  auto& g = buckets_->grad_shard();
  const double local = View(g.data(), g.size()).pow(2).sum(torch::kDouble).item<double>();
  return comm_->AllreduceSumDouble(local);
}

void ShardedAdamW::ScaleGrad(double s) {
  auto& g = buckets_->grad_shard();
  View(g.data(), g.size()).mul_(s);
}

double ShardedAdamW::Step(double lr) {
  torch::NoGradGuard no_grad;
  ++t_;
  const double bc1 = 1 - std::pow(beta1_, double(t_)), bc2 = 1 - std::pow(beta2_, double(t_));
  float* flat = buckets_->flat();
  float* grad = buckets_->grad_shard().data();
  for (const auto& s : segments_) {
    const auto& param = params_[size_t(s.tensor)].second;
    auto p = View(flat + s.flat, s.count);
    p.copy_(param.view({-1}).narrow(0, int64_t(s.tensor_offset), int64_t(s.count)));  // every worker holds all
    auto m = m_.narrow(0, int64_t(s.shard), int64_t(s.count)), v = v_.narrow(0, int64_t(s.shard), int64_t(s.count));
    AdamWUpdate(p, View(grad + s.shard, s.count), m, v, decay_[size_t(s.tensor)], lr, beta1_, beta2_, eps_, wd_, bc1, bc2);
  }
  return buckets_->AllgatherParameters();
}

void ShardedAdamW::GatherMoments(std::vector<torch::Tensor>* exp_avg, std::vector<torch::Tensor>* exp_avg_sq) {
  // Through the flat buffer, free between steps: parts in place, gathered piece by piece.
  torch::NoGradGuard no_grad;
  float* flat = buckets_->flat();
  const auto ranges = buckets_->ParamRanges();
  for (auto [state, out] : {std::pair{&m_, exp_avg}, std::pair{&v_, exp_avg_sq}}) {
    for (const auto& s : segments_)
      View(flat + s.flat, s.count).copy_(state->narrow(0, int64_t(s.shard), int64_t(s.count)));
    for (const auto& bucket : buckets_->layout().pieces())
      for (const auto& piece : bucket) comm_->Gather(flat + piece.flat, piece.counts, 0);
    out->clear();
    if (comm_->rank() != 0) continue;
    for (size_t i = 0; i < params_.size(); ++i)
      out->push_back(View(flat + ranges[i].first, ranges[i].second).view(params_[i].second.sizes()).clone());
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
