#include "model/vector_quantizer.h"

#include <ATen/CPUGeneratorImpl.h>  // at::make_generator<at::CPUGeneratorImpl>

#include <spdlog/spdlog.h>

#include "common/error.h"  // GDLAM_CHECK
#include "data/rng.h"      // SplitMix64
#include "model/precision.h"  // Fp32: distances and losses in float32 under bf16 autocast

namespace gdlam::model {

VectorQuantizerImpl::VectorQuantizerImpl(int64_t K, int64_t C) {
  codebook = register_parameter("codebook", torch::empty({K, C}).uniform_(-1.0 / double(K), 1.0 / double(K)));
}

torch::Tensor NearestCode(const torch::Tensor& z, const torch::Tensor& codebook) {
  GDLAM_ASSERT(z.size(-1) == codebook.size(1), "quantiser input width {} vs codebook width {}", z.size(-1), codebook.size(1));
  torch::NoGradGuard g;
  const auto flat = Fp32(z).reshape({-1, 1, z.size(-1)});
  const auto d2 = (flat - codebook.unsqueeze(0)).pow(2).sum(-1);  // [M, K]
  auto sizes = z.sizes().vec();
  sizes.pop_back();
  return d2.argmin(1).reshape(sizes);  // the first minimum: ties go to the lower index
}

torch::Tensor VectorQuantizerImpl::Nearest(const torch::Tensor& z) { return NearestCode(z, codebook); }

torch::Tensor VectorQuantizerImpl::Project(const torch::Tensor& z) {
  torch::NoGradGuard g;
  return codebook.index_select(0, Nearest(z).reshape({-1})).reshape(z.sizes());
}

Quantized VectorQuantizerImpl::forward(const torch::Tensor& z_in) {
  const auto z = Fp32(z_in);
  Quantized q;
  q.indices = Nearest(z);
  const auto e = codebook.index_select(0, q.indices.reshape({-1})).reshape(z.sizes());  // gradient to the codebook
  q.codebook_loss = (z.detach() - e).pow(2).mean();
  q.commitment_loss = (z - e.detach()).pow(2).mean();
  q.z_q = z + (e - z).detach();
  q.usage = torch::zeros({codes()}, z.options().dtype(torch::kFloat))
                .index_add_(0, q.indices.reshape({-1}), torch::ones({q.indices.numel()}, z.options().dtype(torch::kFloat)));
  return q;
}

int64_t VectorQuantizerImpl::Restart(const torch::Tensor& usage, uint64_t seed) {
  const auto u = usage.to(torch::kCPU, torch::kFloat).contiguous();
  GDLAM_ASSERT(u.numel() == codes(), "usage of {} codes for a codebook of {}", u.numel(), codes());
  const auto used = torch::nonzero(u > 0).reshape({-1}), dead = torch::nonzero(u == 0).reshape({-1});
  if (dead.numel() == 0 || used.numel() == 0) return 0;
  torch::NoGradGuard g;
  auto gen = at::make_generator<at::CPUGeneratorImpl>(seed);
  const auto pick = used.index_select(0, at::randint(used.numel(), {dead.numel()}, gen, torch::TensorOptions().dtype(torch::kLong)));
  const auto book = codebook.detach().to(torch::kCPU);
  const double sd = book.std().item<double>();
  const auto fresh = book.index_select(0, pick) + 0.01 * sd * at::normal(0.0, 1.0, {dead.numel(), book.size(1)}, gen);
  codebook.index_copy_(0, dead.to(codebook.device()), fresh.to(codebook.device()));
  return dead.numel();
}

std::vector<std::pair<std::string, torch::Tensor>> UsageDiagnostics(const torch::Tensor& usage) {
  torch::NoGradGuard g;
  const auto p = usage / usage.sum();
  return {{"codes_used", (usage > 0).sum().to(torch::kFloat)},
          {"code_perplexity", torch::exp(-(p * torch::log(p.clamp_min(1e-12))).sum())}};
}

void RestartOnSchedule(VectorQuantizerImpl& vq, int64_t every, int64_t step, uint64_t seed, const torch::Tensor& usage) {
  if (every <= 0 || (step + 1) % every != 0) return;
  const int64_t n = vq.Restart(usage, data::SplitMix64(seed ^ data::SplitMix64(uint64_t(step) + 0x5EC0DEull)));
  if (n > 0) spdlog::info("step {}: {} of {} codes unused in the batch restarted", step + 1, n, vq.codes());
}

}  // namespace gdlam::model
