#include "model/precision.h"

#include <ATen/autocast_mode.h>  // at::autocast

#include <algorithm>
#include <cstdlib>

namespace gdlam::model {

AutocastState AutocastState::Current() {
  namespace ac = at::autocast;
  return {ac::is_autocast_enabled(at::kCPU), ac::is_autocast_enabled(at::kCUDA), ac::get_autocast_dtype(at::kCPU),
          ac::get_autocast_dtype(at::kCUDA)};
}

AutocastScope::AutocastScope(const AutocastState& s) { Enter(s); }

AutocastScope::AutocastScope(torch::Device device, pb::TrainConfig::Precision precision) {
  if (precision == pb::TrainConfig::FP32) return;
  AutocastState s = AutocastState::Current();
  if (device.is_cuda()) s.cuda = true, s.cuda_dtype = at::kBFloat16;
  else s.cpu = true, s.cpu_dtype = at::kBFloat16;
  Enter(s);
}

void AutocastScope::Enter(const AutocastState& s) {
  namespace ac = at::autocast;
  saved_ = AutocastState::Current();
  ac::set_autocast_enabled(at::kCPU, s.cpu);
  ac::set_autocast_enabled(at::kCUDA, s.cuda);
  ac::set_autocast_dtype(at::kCPU, s.cpu_dtype);
  ac::set_autocast_dtype(at::kCUDA, s.cuda_dtype);
  ac::increment_nesting();
  entered_ = true;
}

AutocastScope::~AutocastScope() {
  if (!entered_) return;
  namespace ac = at::autocast;
  if (ac::decrement_nesting() == 0) ac::clear_cache();  // the bf16 copies of the weights
  ac::set_autocast_enabled(at::kCPU, saved_.cpu);
  ac::set_autocast_enabled(at::kCUDA, saved_.cuda);
  ac::set_autocast_dtype(at::kCPU, saved_.cpu_dtype);
  ac::set_autocast_dtype(at::kCUDA, saved_.cuda_dtype);
}

torch::Tensor Fp32(const torch::Tensor& t) {
  if (!t.defined() || !t.is_floating_point() || t.scalar_type() == torch::kFloat) return t;
  return t.to(torch::kFloat);
}

void ApplyNumerics(const pb::TrainConfig& t) {
  auto& ctx = at::globalContext();
  const bool tf32 = t.tf32() && !t.deterministic();
  ctx.setAllowTF32CuBLAS(tf32);
  ctx.setAllowTF32CuDNN(tf32);
  // A fixed workspace makes cuBLAS's reductions repeatable; an existing setting is the user's.
  if (t.deterministic()) setenv("CUBLAS_WORKSPACE_CONFIG", ":4096:8", /*overwrite=*/0);
  ctx.setDeterministicAlgorithms(t.deterministic(), /*warn_only=*/false);
  ctx.setDeterministicCuDNN(t.deterministic());
  ctx.setBenchmarkCuDNN(false);
}

torch::Tensor BilinearMatrix(int64_t in, int64_t out) {
  // F::interpolate's source index of output cell i: (i + 0.5) * in / out - 0.5, clamped at 0;
  // the weight splits between its floor and the next cell (the last cell repeats at the edge).
  auto r = torch::zeros({out, in}, torch::kFloat);
  auto* a = r.data_ptr<float>();
  const float scale = float(in) / float(out);
  for (int64_t i = 0; i < out; ++i) {
    const float src = std::max(scale * (float(i) + 0.5f) - 0.5f, 0.0f);
    const int64_t lo = std::min(int64_t(src), in - 1), hi = std::min(lo + 1, in - 1);
    const float w = src - float(lo);
    a[i * in + lo] += 1 - w;
    a[i * in + hi] += w;
  }
  return r;
}

}  // namespace gdlam::model
