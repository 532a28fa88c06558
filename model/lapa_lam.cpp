#include "model/lapa_lam.h"

#include <spdlog/spdlog.h>

#include "common/error.h"        // GDLAM_CHECK
#include "data/rng.h"            // SplitMix64
#include "model/precision.h"     // Fp32
#include "model/space_time.h"    // InProjection, Patchify, ToUnitPixels
#include "model/vector_quantizer.h"  // UsageDiagnostics

namespace gdlam::model {

namespace F = torch::nn::functional;

LapaBlockImpl::LapaBlockImpl(int64_t W, int64_t heads, int64_t g, bool along_time, bool with_cross)
    : grid(g), temporal(along_time) {
  // attention.py PEG: Conv3d(dim, dim, 3, groups = dim), time padded (2, 0): causal.
  peg = register_module("peg", torch::nn::Conv3d(torch::nn::Conv3dOptions(W, W, 3).groups(W)));
  norm1 = register_module("norm1", torch::nn::LayerNorm(torch::nn::LayerNormOptions({W})));
  self = register_module("self", Attention(AttentionOptions(W, heads)));
  if (with_cross) {
    norm_context = register_module("norm_context", torch::nn::LayerNorm(torch::nn::LayerNormOptions({W})));
    norm2 = register_module("norm2", torch::nn::LayerNorm(torch::nn::LayerNormOptions({W})));
    cross = register_module("cross", Attention(AttentionOptions(W, heads)));
    null_context = register_parameter("null_context", torch::randn({2, W}));  // attention.py num_null_kv = 2
  }
  norm3 = register_module("norm3", torch::nn::LayerNorm(torch::nn::LayerNormOptions({W})));
  mlp = register_module("mlp", Mlp(W, 4 * W));
}

torch::Tensor LapaBlockImpl::forward(torch::Tensor x, const torch::Tensor& context, torch::Tensor* context_mass) {
  const int64_t B = x.size(0), T = x.size(1), S = x.size(2), W = x.size(3);
  GDLAM_ASSERT(S == grid * grid, "{} tokens per frame on a {} x {} grid", S, grid, grid);
  auto g = x.permute({0, 3, 1, 2}).reshape({B, W, T, grid, grid});
  g = peg(F::pad(g, F::PadFuncOptions({1, 1, 1, 1, 2, 0})));
  x = x + g.reshape({B, W, T, S}).permute({0, 2, 3, 1});
  if (temporal) {
    const auto t = norm1(x).permute({0, 2, 1, 3}).reshape({B * S, T, W});
    x = x + self(t, t).reshape({B, S, T, W}).permute({0, 2, 1, 3});
  } else {
    const auto s = norm1(x).reshape({B * T, S, W});
    x = x + self(s, s).reshape({B, T, S, W});
  }
  if (!cross.is_empty()) {
    GDLAM_ASSERT(context.defined() && T == 1, "a cross-attention layer needs a context and one frame");
    const auto ctx = torch::cat({norm_context(context), null_context.unsqueeze(0).expand({B, 2, W})}, 1);
    const auto queries = norm2(x).reshape({B, S, W});
    if (context_mass) *context_mass = cross->Weights(queries, ctx).narrow(3, 0, context.size(1)).sum(-1).mean(1);
    x = x + cross(queries, ctx).reshape({B, 1, S, W});
  }
  return x + mlp(norm3(x));
}

LapaLamImpl::LapaLamImpl(const pb::Config& cfg, const std::string& weights) : cfg_(cfg) {
  tokenizer = register_module("tokenizer", BuildFrozenTokenizer(cfg, weights, &arch_));
  const auto& o = cfg.model().lapa();
  const int64_t p = o.patch_size(), S = cfg.data().image_size(), W = o.width(), C = o.code_dim();
  GDLAM_CHECK(S % p == 0, "model.lapa.patch_size = {} does not divide data.image_size = {}", p, S);
  GDLAM_CHECK(W % o.num_heads() == 0, "model.lapa.num_heads = {} does not divide model.lapa.width = {}", o.num_heads(), W);
  const int64_t g = S / p, pooled = (g - 1) / 2 + 1 - 2;  // stride-2 then valid 3x3 convolution
  GDLAM_CHECK(pooled >= 1, "model.lapa: a {} x {} patch grid is too small for the pooling to code tokens (need 5 x 5)", g, g);
  code_tokens_ = pooled * pooled;
  const int64_t in = p * p * 3;
  patch_embed = register_module("patch_embed", InProjection(in, W));
  // LAPA's attention carries a continuous relative-position bias; here fixed 2-D sinusoids are
  // added to the patch embeddings instead (the position generator is kept).
  pos = register_buffer("pos", Sinusoidal2d(g, g, W));
  spatial = register_module("spatial", torch::nn::ModuleList());
  for (int i = 0; i < o.spatial_depth(); ++i) spatial->push_back(LapaBlock(W, o.num_heads(), g, false, false));
  temporal = register_module("temporal", torch::nn::ModuleList());
  for (int i = 0; i < o.temporal_depth(); ++i) temporal->push_back(LapaBlock(W, o.num_heads(), g, true, false));
  decoder = register_module("decoder", torch::nn::ModuleList());
  for (int i = 0; i < o.decoder_depth(); ++i) decoder->push_back(LapaBlock(W, o.num_heads(), g, false, true));
  const auto ln = [W] { return torch::nn::LayerNorm(torch::nn::LayerNormOptions({W})); };
  spatial_norm = register_module("spatial_norm", ln());
  temporal_norm = register_module("temporal_norm", ln());
  decoder_norm = register_module("decoder_norm", ln());
  project_in = register_module("project_in", torch::nn::Linear(W, C));
  down1 = register_module("down1", torch::nn::Conv2d(torch::nn::Conv2dOptions(C, C, 3).stride(2).padding(1)));
  down2 = register_module("down2", torch::nn::Conv2d(torch::nn::Conv2dOptions(C, C, 3)));
  vq = register_module("vq", NoiseSubstitutionVq(o.codebook_size(), C));
  project_out = register_module("project_out", torch::nn::Linear(C, W));
  dec_out = register_module("dec_out", torch::nn::Linear(W, in));
  SetAttentionKind(*this, cfg.model().attention() == pb::ModelConfig::MATH ? AttentionKind::kMath : AttentionKind::kFused);
}

namespace {
// `context_mass` (optional): the mean over the blocks of each one's mass on the context.
torch::Tensor Stack(torch::nn::ModuleList& blocks, torch::nn::LayerNorm& norm, torch::Tensor x,
                    const torch::Tensor& context = {}, torch::Tensor* context_mass = nullptr) {
  torch::Tensor m, sum;
  for (const auto& b : *blocks) {
    x = b->as<LapaBlock>()->forward(x, context, context_mass ? &m : nullptr);
    if (context_mass && m.defined()) sum = sum.defined() ? sum + m : m;
  }
  if (context_mass) *context_mass = sum.defined() ? sum / double(blocks->size()) : sum;
  return norm(x);
}
}  // namespace

torch::Tensor LapaLamImpl::Pool(const torch::Tensor& tokens) {
  const int64_t B = tokens.size(0), g = grid();
  auto x = project_in(tokens).transpose(1, 2).reshape({B, -1, g, g});  // [B, C, g, g]
  x = down2(torch::relu(down1(x)));                                    // [B, C, g', g']
  return x.flatten(2).transpose(1, 2);                                 // [B, g' g', C], row-major
}

torch::Tensor LapaLamImpl::Encode(const torch::Tensor& frame, const torch::Tensor& future) {
  auto x = patch_embed->forward(torch::stack({frame, future}, 1)) + pos;  // [B, 2, P, W]
  x = Stack(temporal, temporal_norm, Stack(spatial, spatial_norm, x));
  return Pool(x.select(1, 1)) - Pool(x.select(1, 0));  // nsvq.py: encode(last) - encode(first)
}

torch::Tensor LapaLamImpl::Decode(const torch::Tensor& frame, const torch::Tensor& z_q, torch::Tensor* code_mass) {
  const int64_t B = z_q.size(0), T = z_q.size(1), C = z_q.size(2);
  // nsvq.py decode reads the [B, T, C] tokens back as [B, C, T] and transposes: a fixed
  // interleaving of the tokens' values, kept as LAPA has it.
  const auto actions = project_out(z_q.contiguous().reshape({B, C, T}).transpose(1, 2));  // [B, T, W]
  // The decoder's queries: the current frame's patch embeddings, stop-gradient (LAQ forward).
  const auto q = (patch_embed->forward(frame).detach() + pos).unsqueeze(1);             // [B, 1, P, W]
  return dec_out(Stack(decoder, decoder_norm, q, actions, code_mass).squeeze(1));
}

torch::Tensor LapaLamImpl::CodeAttention(const torch::Tensor& frame, const torch::Tensor& code) {
  torch::Tensor mass;
  Decode(frame, code.reshape({code.size(0), code.size(1) * code.size(2), code.size(3)}), &mass);
  return mass;
}

bool LapaLamImpl::imagenet() const { return cfg_.data().normalize() == pb::DataConfig::IMAGENET; }

torch::Tensor LapaLamImpl::UnitPatches(const torch::Tensor& x) const {
  return Patchify(ToUnitPixels(x, imagenet()), cfg_.model().lapa().patch_size());
}

PairEncoding LapaLamImpl::EncodePair(const torch::Tensor& x_t, const torch::Tensor& x_t1) {
  PairEncoding e{UnitPatches(x_t), UnitPatches(x_t1), {}};
  e.code = Reencode(e.frame, e.future);
  return e;
}

torch::Tensor LapaLamImpl::PredictNext(const torch::Tensor& frame, const torch::Tensor& code) {
  return Decode(frame, code.reshape({code.size(0), code.size(1) * code.size(2), code.size(3)}));
}

torch::Tensor LapaLamImpl::Reencode(const torch::Tensor& frame, const torch::Tensor& future) {
  return vq->Project(Encode(frame, future)).unsqueeze(1);  // evaluation: the chosen codes themselves
}

torch::Tensor LapaLamImpl::TokenizerSpace(const torch::Tensor& predicted) {
  const int64_t S = cfg_.data().image_size(), p = cfg_.model().lapa().patch_size();
  return Tokenize(FromUnitPixels(Unpatchify(predicted, p, S, S), imagenet()));
}

TrainOutputs LapaLamImpl::TrainForward(const TrainInputs& in) {
  const auto frame = UnitPatches(in.x_t), future = UnitPatches(in.x_t1);
  const auto z = Encode(frame, future);
  const auto v = in.noise.eps.defined() ? in.noise.eps.reshape(z.sizes()) : torch::randn_like(z);
  const auto s = vq(z, v);
  const auto mse = (Fp32(Decode(frame, s.q)) - future).pow(2).mean();  // LAQ: mse_loss on [0, 1] frames
  TrainOutputs r;
  r.total = mse;
  r.terms = {{"total", r.total}, {"pixel_mse", mse}};
  r.diagnostics = UsageDiagnostics(s.usage);
  r.diagnostics.emplace_back("latent_norm", z.detach().pow(2).sum(-1).sqrt().mean());
  r.code_usage = s.usage;
  return r;
}

void LapaLamImpl::AfterStep(int64_t step, uint64_t seed, const torch::Tensor& usage) {
  vq->CountUse(usage);
  const double below = cfg_.model().lapa().dead_below();
  if (below <= 0 || !LapaReplacementStep(step)) return;
  const int64_t n = vq->ReplaceDead(below, data::SplitMix64(seed ^ data::SplitMix64(uint64_t(step) + 0x1A9Aull)));
  if (n > 0) spdlog::info("step {}: {} of {} codes chosen in fewer than {} steps replaced", step + 1, n, vq->codes(), below);
}

}  // namespace gdlam::model
