// The numerics of a training step (DESIGN 2, "Precision"): train.precision's autocast and its
// float32 islands, and the process-wide switches train.tf32 and train.deterministic.
#pragma once

#include <torch/torch.h>

#include "proto/config.pb.h"  // pb::TrainConfig

namespace gdlam::model {

/// This thread's autocast state for the CPU and CUDA. Activation checkpointing captures it in the
/// forward and runs its recomputation under it: backward runs outside the forward's scope (on a
/// GPU, on the autograd engine's own thread), where autocast is off.
struct AutocastState {
  bool cpu = false, cuda = false;
  at::ScalarType cpu_dtype = at::kBFloat16, cuda_dtype = at::kBFloat16;
  static AutocastState Current();
};

/// Sets an autocast state for its lifetime and restores the one before; nested scopes keep the
/// cast weights cached until the outermost one ends (as torch.autocast does).
class AutocastScope {
 public:
  explicit AutocastScope(const AutocastState& s);
  /// train.precision on `device`: BF16 casts to bfloat16 on that device's type; FP32 leaves the
  /// state as it is.
  AutocastScope(torch::Device device, pb::TrainConfig::Precision precision);
  ~AutocastScope();
  AutocastScope(const AutocastScope&) = delete;
  AutocastScope& operator=(const AutocastScope&) = delete;

 private:
  void Enter(const AutocastState& s);
  AutocastState saved_;
  bool entered_ = false;
};

/// Autocast off for its lifetime: a float32 island inside a bf16 forward.
class Fp32Scope : public AutocastScope {
 public:
  Fp32Scope() : AutocastScope(AutocastState{}) {}
};

/// A floating tensor as float32: the reparameterisation, the KL, the quantiser's distances and
/// every loss reduction read their inputs through it (Appendix D). The same tensor when it is
/// float32 already (or undefined), so an FP32 run computes exactly what it did before.
torch::Tensor Fp32(const torch::Tensor& t);

/// train.tf32 and train.deterministic for this process, before its first CUDA call (cuBLAS reads
/// CUBLAS_WORKSPACE_CONFIG when it creates its handle). Safe on the CPU, where they change nothing
/// but the flags.
void ApplyNumerics(const pb::TrainConfig& t);

/// The bilinear interpolation of a side of `in` cells to `out` cells as a matrix [out, in]
/// (align_corners = false, as F::interpolate): R_y m R_x^T upsamples m. train.deterministic uses
/// it for the gate, whose F::interpolate has no deterministic CUDA backward.
torch::Tensor BilinearMatrix(int64_t in, int64_t out);

}  // namespace gdlam::model
