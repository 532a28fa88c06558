// AdamW with decoupled weight decay (Loshchilov & Hutter; PyTorch's ordering), written out so
// its whole state (moments and step count) is explicit and saved bit-exactly in checkpoints.
// Table "Main hyperparameters": AdamW, weight decay 1e-2, applied to the tensors that
// model::DecayedParameters marks (matrices only, unless train.decay_all).
#pragma once

#include <torch/torch.h>

#include <string>
#include <vector>

namespace gdlam::worker {

/// One AdamW update of p in place, PyTorch's order: p <- p (1 - lr wd) if decayed; m, v
/// updated from g; p <- p - lr m_hat / (sqrt(v_hat) + eps), with bc1, bc2 the bias corrections
/// 1 - beta^t of this step. Elementwise, so a slice of a tensor updates exactly as within it.
void AdamWUpdate(torch::Tensor& p, const torch::Tensor& g, torch::Tensor& m, torch::Tensor& v, bool decay, double lr,
                 double beta1, double beta2, double eps, double weight_decay, double bc1, double bc2);

class AdamW {
 public:
  /// decay[i]: whether params[i] is decayed (empty: all are).
  AdamW(std::vector<std::pair<std::string, torch::Tensor>> params, double beta1, double beta2, double eps,
        double weight_decay, std::vector<bool> decay = {});
  /// p <- p (1 - lr wd) where decayed; m, v updated; p <- p - lr m_hat / (sqrt(v_hat) + eps).
  void Step(double lr);
  int64_t step_count() const { return t_; }
  void set_step_count(int64_t t) { t_ = t; }
  const std::vector<std::pair<std::string, torch::Tensor>>& params() const { return params_; }
  bool decayed(size_t i) const { return decay_[i]; }
  std::vector<torch::Tensor>& exp_avg() { return m_; }     // [param]
  std::vector<torch::Tensor>& exp_avg_sq() { return v_; }  // [param]

 private:
  std::vector<std::pair<std::string, torch::Tensor>> params_;  // [param]
  std::vector<torch::Tensor> m_, v_;                           // [param]
  std::vector<bool> decay_;                                    // [param]
  double beta1_, beta2_, eps_, wd_;
  int64_t t_ = 0;
};

}  // namespace gdlam::worker
