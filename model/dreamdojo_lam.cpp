#include "model/dreamdojo_lam.h"

#include "common/error.h"  // GDLAM_CHECK
#include "model/precision.h"  // Fp32

namespace gdlam::model {

DreamdojoLamImpl::DreamdojoLamImpl(const pb::Config& cfg, const std::string& weights) : cfg_(cfg) {
  tokenizer = register_module("tokenizer", BuildFrozenTokenizer(cfg, weights, &arch_));
  const auto& o = cfg.model().dreamdojo();
  const int64_t p = o.patch_size(), S = cfg.data().image_size(), W = o.width(), L = o.latent_dim();
  GDLAM_CHECK(S % p == 0, "model.dreamdojo.patch_size = {} does not divide data.image_size = {}", p, S);
  GDLAM_CHECK(W % o.num_heads() == 0, "model.dreamdojo.num_heads = {} does not divide model.dreamdojo.width = {}",
              o.num_heads(), W);
  const int64_t in = p * p * 3, P = (S / p) * (S / p);
  prompt = register_parameter("prompt", torch::empty({in}).uniform_(-1, 1));
  enc_in = register_module("enc_in", InProjection(in, W));
  dec_in = register_module("dec_in", InProjection(W, W));
  pos = register_buffer("pos", Sinusoidal1d(1 + P, W));
  enc_blocks = register_module("enc_blocks", torch::nn::ModuleList());
  for (int i = 0; i < o.encoder_depth(); ++i) enc_blocks->push_back(SpaceTimeBlock(W, o.num_heads(), true, false));
  dec_blocks = register_module("dec_blocks", torch::nn::ModuleList());
  for (int i = 0; i < o.decoder_depth(); ++i) dec_blocks->push_back(SpaceTimeBlock(W, o.num_heads(), false));
  enc_out = register_module("enc_out", torch::nn::Linear(W, W));
  fc = register_module("fc", torch::nn::Linear(W, 2 * L));
  patch_up = register_module("patch_up", torch::nn::Linear(in, W));
  action_up = register_module("action_up", torch::nn::Linear(L, W));
  dec_out = register_module("dec_out", torch::nn::Linear(W, in));
  SetAttentionKind(*this, cfg.model().attention() == pb::ModelConfig::MATH ? AttentionKind::kMath : AttentionKind::kFused);
}

torch::Tensor DreamdojoLamImpl::ToUnit(const torch::Tensor& x) const {
  return ToUnitPixels(x, cfg_.data().normalize() == pb::DataConfig::IMAGENET);
}

torch::Tensor DreamdojoLamImpl::FromUnit(const torch::Tensor& x) const {
  return FromUnitPixels(x, cfg_.data().normalize() == pb::DataConfig::IMAGENET);
}

std::pair<torch::Tensor, torch::Tensor> DreamdojoLamImpl::Moments(const torch::Tensor& frame, const torch::Tensor& future) {
  const int64_t B = frame.size(0), L = cfg_.model().dreamdojo().latent_dim();
  const auto a = prompt.view({1, 1, -1}).expand({B, 1, prompt.size(0)});
  auto x = torch::stack({torch::cat({a, frame}, 1), torch::cat({a, future}, 1)}, 1);  // [B, 2, 1 + P, in]
  x = enc_in->forward(x) + pos;
  for (const auto& b : *enc_blocks) x = b->as<SpaceTimeBlock>()->forward(x);
  const auto m = fc(enc_out(x.select(1, 1).select(1, 0)));  // the second frame's prompt: [B, 2L]
  return {m.narrow(1, 0, L), m.narrow(1, L, L)};
}

torch::Tensor DreamdojoLamImpl::Decode(const torch::Tensor& frame, const torch::Tensor& z) {
  const int64_t P = frame.size(1);
  auto x = (patch_up(frame) + action_up(z).unsqueeze(1)).unsqueeze(1);  // the code added to every patch
  x = dec_in->forward(x) + pos.narrow(0, 0, P);
  for (const auto& b : *dec_blocks) x = b->as<SpaceTimeBlock>()->forward(x);
  return torch::sigmoid(dec_out(x.squeeze(1)));
}

PairEncoding DreamdojoLamImpl::EncodePair(const torch::Tensor& x_t, const torch::Tensor& x_t1) {
  const int64_t p = cfg_.model().dreamdojo().patch_size();
  PairEncoding e{Patchify(ToUnit(x_t), p), Patchify(ToUnit(x_t1), p), {}};
  e.code = Reencode(e.frame, e.future);
  return e;
}

PairCode DreamdojoLamImpl::EncodeCode(const torch::Tensor& x_t, const torch::Tensor& x_t1) {
  const int64_t p = cfg_.model().dreamdojo().patch_size(), B = x_t.size(0), L = cfg_.model().dreamdojo().latent_dim();
  auto [mu, logvar] = Moments(Patchify(ToUnit(x_t), p), Patchify(ToUnit(x_t1), p));
  mu = mu.view({B, 1, 1, L});
  return {mu, mu, logvar.view({B, 1, 1, L})};
}

torch::Tensor DreamdojoLamImpl::PredictNext(const torch::Tensor& frame, const torch::Tensor& code) {
  return Decode(frame, code.reshape({code.size(0), -1}));
}

torch::Tensor DreamdojoLamImpl::Reencode(const torch::Tensor& frame, const torch::Tensor& future) {
  const int64_t B = frame.size(0), L = cfg_.model().dreamdojo().latent_dim();
  return Moments(frame, future).first.view({B, 1, 1, L});  // eval: the mean (DreamDojo's z_rep)
}

torch::Tensor DreamdojoLamImpl::TokenizerSpace(const torch::Tensor& predicted) {
  const int64_t S = cfg_.data().image_size(), p = cfg_.model().dreamdojo().patch_size();
  return Tokenize(FromUnit(Unpatchify(predicted, p, S, S)));
}

TrainOutputs DreamdojoLamImpl::TrainForward(const TrainInputs& in) {
  const int64_t p = cfg_.model().dreamdojo().patch_size(), B = in.x_t.size(0);
  const auto frame = Patchify(ToUnit(in.x_t), p), future = Patchify(ToUnit(in.x_t1), p);
  const auto [mu_any, logvar_any] = Moments(frame, future);
  const auto mu = Fp32(mu_any), logvar = Fp32(logvar_any);  // reparameterisation and KL in float32
  const auto eps = in.noise.eps.defined() ? in.noise.eps.reshape({B, -1}) : torch::randn_like(mu);
  const auto z = mu + eps * torch::exp(0.5 * logvar);  // reparameterised
  const auto mse = (Fp32(Decode(frame, z)) - future).pow(2).mean();  // lam/model.py: mse_loss on [0, 1] frames
  const auto kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp()).sum(1)).mean();
  TrainOutputs r;
  r.total = mse + cfg_.model().dreamdojo().beta() * kl;
  r.terms = {{"total", r.total}, {"pixel_mse", mse}, {"kl", kl}};
  r.kl_per_group = kl.reshape({1});
  r.diagnostics = {{"mu_norm", mu.detach().pow(2).sum(1).sqrt().mean()},
                   {"sigma", (0.5 * logvar.detach()).exp().mean()}};
  return r;
}

}  // namespace gdlam::model
