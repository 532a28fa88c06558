#include "model/gdlam_model.h"

#include <spdlog/spdlog.h>

#include <cmath>
#include <limits>

#include "common/error.h"   // GDLAM_CHECK
#include "model/device.h"   // SmallConstant, ToDevice
#include "model/precision.h"  // Fp32

namespace gdlam::model {

torch::Tensor ToSignedUnit(const torch::Tensor& x, bool imagenet) {
  if (!imagenet) return 2 * x - 1;
  const auto on = torch::TensorOptions().device(x.device());  // on the frames' device (a GPU's)
  const auto mean = SmallConstant({0.485f, 0.456f, 0.406f}, on).view({1, 3, 1, 1});
  const auto sd = SmallConstant({0.229f, 0.224f, 0.225f}, on).view({1, 3, 1, 1});
  return 2 * (x * sd + mean) - 1;
}

torch::Tensor OracleCode(const torch::Tensor& values, int64_t N, int64_t T, int64_t d) {
  const int64_t B = values.size(0), K = values.size(1);
  auto v = values - values.mean(0, true);
  v = v / (v.pow(2).mean(0, true).sqrt() + 1e-6);  // a constant factor (std 0) stays 0
  auto gen = at::detail::createCPUGenerator(0x0AC1E);  // the same projection in every run
  const auto proj = ToDevice(at::normal(0.0, 1.0, {K, N * T * d}, gen) / std::sqrt(double(K)), values.device());
  auto a = torch::matmul(v, proj).view({B, N, T, d});
  return torch::nn::functional::normalize(a, torch::nn::functional::NormalizeFuncOptions().dim(-1).eps(1e-6));
}

namespace {
GroupedPredictorOptions::GlobalCondition GlobalConditionOf(const pb::PredictorConfig& p) {
  using GC = GroupedPredictorOptions::GlobalCondition;
  switch (p.global_condition()) {
    case pb::PredictorConfig::MEAN: return GC::kMean;
    case pb::PredictorConfig::CODE_FREE: return GC::kCodeFree;
    default: return GC::kConcat;
  }
}
}  // namespace

std::vector<std::pair<std::string, torch::Tensor>> CodeDiagnosticTensors(const GroupLatents& l) {
  torch::NoGradGuard g;
  return {{"code_spread", (1 - l.a.mean(0).pow(2).sum(-1)).mean()},  // a is unit per token
          {"mu_norm", l.mu.pow(2).sum({2, 3}).sqrt().mean()},
          {"sigma", (0.5 * l.logvar).exp().mean()}};
}

std::vector<std::pair<std::string, double>> CodeDiagnostics(const GroupLatents& l) {
  std::vector<std::pair<std::string, double>> out;
  for (const auto& [name, v] : CodeDiagnosticTensors(l)) out.emplace_back(name, v.item<double>());
  return out;
}

GdlamModelImpl::GdlamModelImpl(const pb::Config& cfg, const std::string& weights_arg) : cfg_(cfg) {
  const auto& m = cfg.model();
  tokenizer = register_module("tokenizer", BuildFrozenTokenizer(cfg, weights_arg, &arch_));
  const int64_t D = arch_.hidden, d = m.latent_dim(), N = m.num_groups(), G = arch_.grid(), T = m.tokens_per_group();
  GDLAM_CHECK(D % m.delta_encoder().num_heads() == 0, "model.delta_encoder.num_heads = {} does not divide the tokenizer width {}",
              m.delta_encoder().num_heads(), D);
  delta_encoder = register_module(
      "delta_encoder", DeltaEncoder(DeltaEncoderOptions(D, d, G)
                                        .depth(m.delta_encoder().depth())
                                        .heads(m.delta_encoder().num_heads())
                                        .mlp_ratio(m.delta_encoder().mlp_ratio())
                                        .layer_scale_init(m.delta_encoder().layer_scale_init())
                                        .checkpoint(cfg.train().activation_checkpointing())));
  const auto& ge = m.grouped_encoder();
  grouped_encoder = register_module("grouped_encoder", GroupedEncoder(GroupedEncoderOptions(d, N, G)
                                                                          .tokens_per_group(T)
                                                                          .width(ge.width())
                                                                          .depth(ge.depth())
                                                                          .heads(ge.num_heads())
                                                                          .mlp_ratio(ge.mlp_ratio())
                                                                          .logvar_min(ge.logvar_min())
                                                                          .logvar_max(ge.logvar_max())
                                                                          .difference_memory(ge.memory() == pb::GroupedEncoderConfig::PAIR_AND_DIFFERENCE)
                                                                          .logvar_init(ge.has_logvar_init() ? ge.logvar_init() : std::numeric_limits<double>::quiet_NaN())
                                                                          .shared_bottleneck(m.ablation().shared_bottleneck())));
  const auto& p = m.predictor();
  predictor = register_module("predictor", GroupedPredictor(GroupedPredictorOptions(d, N, G)
                                                                .tokens_per_group(T)
                                                                .width(p.width())
                                                                .depth(p.depth())
                                                                .heads(p.num_heads())
                                                                .mlp_ratio(p.mlp_ratio())
                                                                .global_condition(GlobalConditionOf(p))
                                                                .checkpoint(cfg.train().activation_checkpointing())
                                                                .gate(SpatialGateOptions(N, d, G)
                                                                          .gate_grid(p.gate_grid())
                                                                          .hidden(p.gate_hidden())
                                                                          .init_bias(p.gate_init_bias())
                                                                          .compete(p.gate_competition())
                                                                          .reads_tokens(p.gate_reads_tokens())
                                                                          .nonzero_init(m.ablation().nonzero_gate_init())
                                                                          .matmul_upsample(cfg.train().deterministic())
                                                                          .uniform(m.ablation().uniform_gate()))));
  pixel_decoder = register_module("pixel_decoder", PixelDecoder(d, m.pixel_decoder().width(), G, arch_.patch));
  if (!m.pixel_decoder().lpips_weights().empty()) {
    lpips = register_module("lpips", Lpips());
    lpips->LoadSafetensors(m.pixel_decoder().lpips_weights());
  } else {
    spdlog::info("LPIPS off: no model.pixel_decoder.lpips_weights given; the pixel loss is MSE only");
  }
  if (m.ablation().uniform_gate()) spdlog::info("ablation: uniform gate (every gate is 1)");
  if (m.ablation().shared_bottleneck()) spdlog::info("ablation: shared bottleneck (one head, split post hoc)");
  if (m.ablation().nonzero_gate_init()) spdlog::info("ablation: non-zero gate init");
  SetAttentionKind(*this, m.attention() == pb::ModelConfig::MATH ? AttentionKind::kMath : AttentionKind::kFused);
}

torch::Tensor GdlamModelImpl::Tokenize(const torch::Tensor& x) { return tokenizer(x); }

std::pair<DeltaEncoding, DeltaEncoding> GdlamModelImpl::EncodeFrames(const torch::Tensor& x_t, const torch::Tensor& x_t1,
                                                                     const torch::Tensor& u_t, const torch::Tensor& u_t1) {
  const int64_t B = x_t.size(0);
  GDLAM_ASSERT(u_t.defined() == u_t1.defined(), "cached tokens for one frame of the pair only");
  // Both frames in one batch; cached tokens are the tokenizer's own output (gdlam precompute).
  auto u = u_t.defined() ? torch::cat({u_t, u_t1}, 0) : tokenizer(torch::cat({x_t, x_t1}, 0));
  // Appendix D: the frozen patch tokens on the unit hypersphere (model.tokenizer.l2_normalize).
  if (cfg_.model().tokenizer().l2_normalize())
    u = torch::nn::functional::normalize(u, torch::nn::functional::NormalizeFuncOptions().dim(-1).eps(1e-6));
  auto e = delta_encoder(u);
  return {{e.z.narrow(0, 0, B), e.c.narrow(0, 0, B)}, {e.z.narrow(0, B, B), e.c.narrow(0, B, B)}};
}

GroupLatents GdlamModelImpl::Encode(const torch::Tensor& x_t, const torch::Tensor& x_t1) {
  auto [e_t, e_t1] = EncodeFrames(x_t, x_t1);
  return grouped_encoder(e_t.c, e_t1.c);
}

Prediction GdlamModelImpl::Predict(const torch::Tensor& c_t, const torch::Tensor& a) { return predictor(c_t, a); }

torch::Tensor GdlamModelImpl::Gates(const torch::Tensor& c_t, const torch::Tensor& a) { return predictor->gate(a, c_t); }

std::string GdlamModelImpl::TokenizerHash() { return TokenizerHashOf(*tokenizer); }

torch::Tensor GdlamModelImpl::Decode(const torch::Tensor& c) { return pixel_decoder(c); }

StepOutputs GdlamModelImpl::Forward(const torch::Tensor& x_t, const torch::Tensor& x_t1, const LossWeights& w,
                                    double anti_leak_p, const StepNoise& noise, const torch::Tensor& u_t,
                                    const torch::Tensor& u_t1) {
  // x_t, x_t1: [B, 3, H, W]
  StepOutputs out;
  const int64_t B = x_t.size(0);
  auto [e_t, e_t1] = EncodeFrames(x_t, x_t1, u_t, u_t1);
  out.c_t = e_t.c;
  out.c_t1 = e_t1.c;
  out.latents = grouped_encoder(e_t.c, e_t1.c, noise.eps);  // the action is always inferred from (z_t, z_{t+1})
  if (noise.oracle.defined()) {  // diagnostic: the true action in the code's place (train.oracle_code)
    const auto& a = out.latents.a;
    out.latents.a = OracleCode(noise.oracle, a.size(1), a.size(2), a.size(3));
  }
  const auto target = e_t1.c.detach();           // sg[z_{t+1}]
  // Anti-leak (DESIGN 5): with probability p the predictor is fed sg[z_{t+1}] instead of z_t.
  const auto u = noise.anti_leak.defined() ? noise.anti_leak : torch::rand({B}, torch::TensorOptions().device(target.device()));
  out.anti_leak = u < anti_leak_p;
  auto input = torch::where(out.anti_leak.view({B, 1, 1}), target, e_t.c);
  out.prediction = predictor(input, out.latents.a);

  auto& L = out.loss;
  L.latent_mse = LossLatentMse(out.prediction.z, target);
  L.latent_cos = LossLatentCos(out.prediction.z, target);
  L.anchor = (Fp32(pixel_decoder(e_t.c)) - x_t).pow(2).mean();  // current frame from its own tokens
  auto x_hat = Fp32(pixel_decoder(out.prediction.z));           // decoded future frame
  L.pixel_mse = (x_hat - x_t1).pow(2).mean();
  const bool imagenet = cfg_.data().normalize() == pb::DataConfig::IMAGENET;
  L.pixel_lpips = has_lpips() ? Fp32(lpips(ToSignedUnit(x_hat, imagenet), ToSignedUnit(x_t1, imagenet))).mean()
                              : torch::zeros({}, x_hat.options());  // on the device: the trainer concatenates the terms
  L.rec = w.pixel_mse * L.pixel_mse + w.pixel_lpips * L.pixel_lpips + w.anchor * L.anchor + w.latent_mse * L.latent_mse +
          w.latent_cos * L.latent_cos;
  L.kl_per_group = LossKlPerGroup(out.latents.mu, out.latents.logvar);
  L.kl = L.kl_per_group.sum();
  L.mx = LossMx(out.latents.a);
  L.gs = LossGs(out.latents.a);
  L.ge = LossGe(out.prediction.gates);
  L.orth = LossOrth(out.latents.a, cfg_.model().static_group());
  L.total = L.rec + w.beta_kl * L.kl + w.lambda_mx * L.mx + w.lambda_gs * L.gs + w.lambda_ge * L.ge + w.lambda_orth * L.orth;
  return out;
}

}  // namespace gdlam::model

namespace gdlam::model {

CodeShape GdlamModelImpl::code_shape() const {
  const auto& m = cfg_.model();
  return {m.num_groups(), m.tokens_per_group(), m.latent_dim()};
}

PairEncoding GdlamModelImpl::EncodePair(const torch::Tensor& x_t, const torch::Tensor& x_t1) {
  auto [e_t, e_t1] = EncodeFrames(x_t, x_t1);
  auto a = grouped_encoder(e_t.c, e_t1.c).a;
  return {e_t.c, e_t1.c, a};
}

torch::Tensor GdlamModelImpl::Reencode(const torch::Tensor& c_t, const torch::Tensor& future) {
  return grouped_encoder(c_t, future).a;
}

torch::Tensor GdlamModelImpl::ProjectCode(const torch::Tensor& a) {
  // The group tokens live on the unit sphere (renorm), so a perturbed code is projected back.
  return torch::nn::functional::normalize(a, torch::nn::functional::NormalizeFuncOptions().dim(-1).eps(1e-6));
}

std::vector<int64_t> GdlamModelImpl::NoiseShape() const {
  const auto s = code_shape();
  return {s.groups, s.tokens, s.dim};
}

TrainOutputs GdlamModelImpl::TrainForward(const TrainInputs& in) {
  auto out = Forward(in.x_t, in.x_t1, in.weights, in.anti_leak_p, in.noise, in.u_t, in.u_t1);
  const auto& L = out.loss;
  TrainOutputs r;
  r.total = L.total;
  r.terms = {{"total", L.total}, {"rec", L.rec},   {"pixel_mse", L.pixel_mse}, {"pixel_lpips", L.pixel_lpips},
             {"anchor", L.anchor}, {"latent_mse", L.latent_mse}, {"latent_cos", L.latent_cos}, {"kl", L.kl},
             {"mx", L.mx}, {"gs", L.gs}, {"ge", L.ge}, {"orth", L.orth}};
  r.kl_per_group = L.kl_per_group;
  r.diagnostics = CodeDiagnosticTensors(out.latents);
  return r;
}

}  // namespace gdlam::model
