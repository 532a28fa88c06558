#include "model/nsvq.h"

#include <ATen/CPUGeneratorImpl.h>  // at::make_generator<at::CPUGeneratorImpl>

#include "common/error.h"             // GDLAM_ASSERT
#include "model/device.h"            // ToDevice
#include "model/precision.h"         // Fp32
#include "model/vector_quantizer.h"  // NearestCode

namespace gdlam::model {

bool LapaReplacementStep(int64_t s) {
  if (s <= 0) return false;
  return (s < 100 && s % 10 == 0) || (s < 1000 && s % 100 == 0) || (s < 5000 && s % 500 == 0);
}

NoiseSubstitutionVqImpl::NoiseSubstitutionVqImpl(int64_t K, int64_t C) {
  codebook = register_parameter("codebook", torch::randn({K, C}));
  uses = register_buffer("uses", torch::zeros({K}));
}

NoiseSubstituted NoiseSubstitutionVqImpl::forward(const torch::Tensor& z_in, const torch::Tensor& v_in) {
  const auto z = Fp32(z_in), v = Fp32(v_in);  // the substitution in float32 under bf16 autocast
  GDLAM_ASSERT(v.sizes() == z.sizes(), "noise of {} values for {} token values", v.numel(), z.numel());
  NoiseSubstituted r;
  r.indices = NearestCode(z, codebook);
  const auto e = codebook.index_select(0, r.indices.reshape({-1})).reshape(z.sizes());  // gradient to the codes
  const auto residual = (z - e).pow(2).sum(-1, true).sqrt();
  const auto v_norm = v.pow(2).sum(-1, true).sqrt();
  r.q = z + (residual / v_norm + 1e-12) * v;  // nsvq.py: the 1e-12 is added to the ratio
  r.usage = torch::zeros({codes()}, z.options().dtype(torch::kFloat))
                .index_add_(0, r.indices.reshape({-1}), torch::ones({r.indices.numel()}, z.options().dtype(torch::kFloat)));
  return r;
}

torch::Tensor NoiseSubstitutionVqImpl::Project(const torch::Tensor& z) {
  torch::NoGradGuard g;
  return codebook.index_select(0, NearestCode(z, codebook).reshape({-1})).reshape(z.sizes());
}

void NoiseSubstitutionVqImpl::CountUse(const torch::Tensor& usage) {
  GDLAM_ASSERT(usage.numel() == codes(), "usage of {} codes for a codebook of {}", usage.numel(), codes());
  torch::NoGradGuard g;
  // On the host, then one copy that does not wait for the step's work queued on a GPU.
  uses.add_(ToDevice((usage.to(torch::kCPU) > 0).to(torch::kFloat), uses.device()));
}

int64_t NoiseSubstitutionVqImpl::ReplaceDead(double below, uint64_t seed) {
  torch::NoGradGuard g;
  const auto u = uses.to(torch::kCPU);
  const auto alive = torch::nonzero(u >= below).reshape({-1}), dead = torch::nonzero(u < below).reshape({-1});
  auto gen = at::make_generator<at::CPUGeneratorImpl>(seed);
  const auto book = codebook.detach().to(torch::kCPU);
  int64_t replaced = 0;
  if (alive.numel() == 0) {
    codebook.add_((1e-12 * at::normal(0.0, 1.0, book.sizes(), gen)).to(codebook.device()));
  } else if (dead.numel() > 0) {
    // Fewer alive than dead: the alive ones repeated ceil(dead / alive) times and shuffled (nsvq.py's
    // int(dead / (alive + eps)) + 1 is the ceiling: the eps keeps an exact quotient below its
    // integer); else the alive ones in index order. The first `dead` of them are copied.
    auto source = alive;
    if (alive.numel() < dead.numel()) {
      const auto pool = alive.repeat({(dead.numel() + alive.numel() - 1) / alive.numel()});
      source = pool.index_select(0, at::randperm(pool.numel(), gen, torch::TensorOptions().dtype(torch::kLong)));
    }
    source = source.narrow(0, 0, dead.numel());
    const auto fresh = book.index_select(0, source) + 1e-12 * at::normal(0.0, 1.0, {dead.numel(), book.size(1)}, gen);
    codebook.index_copy_(0, dead.to(codebook.device()), fresh.to(codebook.device()));
    replaced = dead.numel();
  }
  uses.zero_();
  return replaced;
}

}  // namespace gdlam::model
