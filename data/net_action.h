// Appendix B, "Horizon-consistent action target": the net relative action of an H-step chunk.
//   a_net[1:6] = sum_{t=1..H} a_raw[t, 1:6],   a_net[7] = a_raw[H, 7]
//   mu_hat[1:6] = H mu[1:6], sigma_hat[1:6] = sqrt(H) sigma[1:6], mu_hat[7] = mu[7], sigma_hat[7] = sigma[7]
//   a_net_norm = (a_net - mu_hat) / (sigma_hat + eps)
// Stored actions are raw (not z-scored), so the inversion step of Appendix B is the identity.
#pragma once

#include <string>
#include <vector>

namespace gdlam::data {

/// raw: [H, A] row-major; mean/std: [A] dataset statistics; out: [A]. With A = 7 the last column
/// is the gripper (terminal value); with another A every column is treated as continuous.
void NetRelativeAction(const float* raw, int horizon, int action_dim, const std::vector<double>& mean,
                       const std::vector<double>& std, double eps, float* out);

/// Combines factor rows [H, K] of a pair the same way, without normalisation: "sum" columns are
/// summed, "last" columns take the last row.
void NetFactors(const float* rows, int horizon, const std::vector<std::string>& reduce, float* out);

}  // namespace gdlam::data
