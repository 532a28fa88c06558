#include "data/net_action.h"

#include <cmath>

namespace gdlam::data {

void NetRelativeAction(const float* raw, int horizon, int action_dim, const std::vector<double>& mean,
                       const std::vector<double>& std, double eps, float* out) {
  const int gripper = action_dim == 7 ? 6 : -1;  // Appendix B: 6 continuous channels + gripper
  for (int a = 0; a < action_dim; ++a) {
    double net, mu_hat, sigma_hat;
    if (a == gripper) {
      net = raw[(horizon - 1) * action_dim + a];
      mu_hat = mean[size_t(a)];
      sigma_hat = std[size_t(a)];
    } else {
      net = 0;
      for (int t = 0; t < horizon; ++t) net += raw[t * action_dim + a];
      mu_hat = horizon * mean[size_t(a)];
      sigma_hat = std::sqrt(double(horizon)) * std[size_t(a)];
    }
    out[a] = float((net - mu_hat) / (sigma_hat + eps));
  }
}

void NetFactors(const float* rows, int horizon, const std::vector<std::string>& reduce, float* out) {
  const int k_count = int(reduce.size());
  for (int k = 0; k < k_count; ++k) {
    if (reduce[size_t(k)] == "last") {
      out[k] = rows[(horizon - 1) * k_count + k];
    } else {
      double s = 0;
      for (int t = 0; t < horizon; ++t) s += rows[t * k_count + k];
      out[k] = float(s);
    }
  }
}

}  // namespace gdlam::data
