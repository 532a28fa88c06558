#include "worker/adamw.h"

#include <cmath>

#include "common/error.h"  // GDLAM_ASSERT

namespace gdlam::worker {

AdamW::AdamW(std::vector<std::pair<std::string, torch::Tensor>> params, double beta1, double beta2, double eps,
             double weight_decay, std::vector<bool> decay)
    : params_(std::move(params)), decay_(std::move(decay)), beta1_(beta1), beta2_(beta2), eps_(eps), wd_(weight_decay) {
  if (decay_.empty()) decay_.assign(params_.size(), true);
  GDLAM_ASSERT(decay_.size() == params_.size(), "AdamW: {} decay flags for {} parameters", decay_.size(), params_.size());
  for (const auto& [name, p] : params_) {
    m_.push_back(torch::zeros_like(p));
    v_.push_back(torch::zeros_like(p));
  }
}

void AdamWUpdate(torch::Tensor& p, const torch::Tensor& g, torch::Tensor& m, torch::Tensor& v, bool decay, double lr,
                 double beta1, double beta2, double eps, double weight_decay, double bc1, double bc2) {
  if (decay) p.mul_(1 - lr * weight_decay);
  m.mul_(beta1).add_(g, 1 - beta1);
  v.mul_(beta2).addcmul_(g, g, 1 - beta2);
  auto denom = (v / bc2).sqrt_().add_(eps);
  p.addcdiv_(m, denom, -lr / bc1);
}

void AdamW::Step(double lr) {
  torch::NoGradGuard no_grad;
  ++t_;
  const double bc1 = 1 - std::pow(beta1_, double(t_)), bc2 = 1 - std::pow(beta2_, double(t_));
  for (size_t i = 0; i < params_.size(); ++i) {
    auto& p = params_[i].second;
    if (!p.grad().defined()) continue;
    AdamWUpdate(p, p.grad(), m_[i], v_[i], decay_[i], lr, beta1_, beta2_, eps_, wd_, bc1, bc2);
  }
}

}  // namespace gdlam::worker
