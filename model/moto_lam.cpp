#include "model/moto_lam.h"

#include "common/error.h"  // GDLAM_CHECK
#include "model/precision.h"  // Fp32

namespace gdlam::model {

namespace {
torch::nn::Sequential Resampler(int64_t in, int64_t hidden, int64_t out) {  // Linear - Tanh - Linear
  return torch::nn::Sequential(torch::nn::Linear(in, hidden), torch::nn::Tanh(), torch::nn::Linear(hidden, out));
}
torch::Tensor Blocks(const torch::nn::ModuleList& blocks, torch::Tensor x) {  // [B, L, W], spatial blocks
  x = x.unsqueeze(1);
  for (const auto& b : *blocks) x = b->as<SpaceTimeBlock>()->forward(x);
  return x.squeeze(1);
}
}  // namespace

MotoLamImpl::MotoLamImpl(const pb::Config& cfg, const std::string& weights) : cfg_(cfg) {
  tokenizer = register_module("tokenizer", BuildFrozenTokenizer(cfg, weights, &arch_));
  const auto& o = cfg.model().moto();
  const int64_t D = arch_.hidden, H = o.width(), Hd = o.decoder_width(), Q = o.num_queries(), C = o.vq().code_dim();
  const int64_t P = arch_.grid() * arch_.grid(), p = o.patch_size(), S = cfg.data().image_size();
  GDLAM_CHECK(S % p == 0, "model.moto.patch_size = {} does not divide data.image_size = {}", p, S);
  GDLAM_CHECK(H % o.num_heads() == 0 && Hd % o.num_heads() == 0,
              "model.moto.num_heads = {} must divide model.moto.width = {} and decoder_width = {}", o.num_heads(), H, Hd);
  // m_former.py: zero queries and separator, Gaussian positions and token type (initializer_range 0.02).
  queries = register_parameter("queries", torch::zeros({Q, H}));
  sep = register_parameter("sep", torch::zeros({H}));
  pos = register_parameter("pos", torch::randn({Q + 2 * P + 1, H}) * 0.02);
  token_type = register_parameter("token_type", torch::randn({H}) * 0.02);  // legacy: one type for all
  projection = register_module("projection", torch::nn::Linear(D, H));
  enc_blocks = register_module("enc_blocks", torch::nn::ModuleList());
  for (int i = 0; i < o.encoder_depth(); ++i) enc_blocks->push_back(SpaceTimeBlock(H, o.num_heads(), false));
  enc_norm = register_module("enc_norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({H})));
  down = register_module("down", Resampler(H, Hd, C));  // latent_motion_tokenizer.py vq_down_resampler
  up = register_module("up", Resampler(C, C, Hd));      // vq_up_resampler
  vq = register_module("vq", VectorQuantizer(o.vq().codebook_size(), C));
  const int64_t Pd = (S / p) * (S / p);
  patch_embed = register_module("patch_embed", torch::nn::Linear(p * p * 3, Hd));
  pool = register_module("pool", torch::nn::Linear(Q * Hd, Hd));  // modeling_lmd_vit.py query_pooling_layer
  dec_pos = register_parameter("dec_pos", torch::randn({Pd, Hd}) * 0.02);
  dec_blocks = register_module("dec_blocks", torch::nn::ModuleList());
  for (int i = 0; i < o.decoder_depth(); ++i) dec_blocks->push_back(SpaceTimeBlock(Hd, o.num_heads(), false));
  dec_norm = register_module("dec_norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({Hd})));
  dec_out = register_module("dec_out", torch::nn::Linear(Hd, p * p * 3));
  SetAttentionKind(*this, cfg.model().attention() == pb::ModelConfig::MATH ? AttentionKind::kMath : AttentionKind::kFused);
}

CodeShape MotoLamImpl::code_shape() const {
  const auto& o = cfg_.model().moto();
  return {1, o.num_queries(), o.vq().code_dim()};
}

torch::Tensor MotoLamImpl::EncodeContinuous(const torch::Tensor& u_t, const torch::Tensor& u_t1) {
  const int64_t B = u_t.size(0), Q = queries.size(0), H = queries.size(1);
  auto x = torch::cat({queries.unsqueeze(0).expand({B, Q, H}), projection(u_t), sep.view({1, 1, H}).expand({B, 1, H}),
                       projection(u_t1)},
                      1);
  x = enc_norm(Blocks(enc_blocks, x + pos + token_type));
  return down->forward(x.narrow(1, 0, Q));
}

torch::Tensor MotoLamImpl::Decode(const torch::Tensor& frame, const torch::Tensor& z_q) {
  const int64_t B = frame.size(0);
  const auto motion = pool(up->forward(z_q).reshape({B, 1, -1}));  // [B, 1, Hd]: added to every patch
  const auto x = dec_norm(Blocks(dec_blocks, patch_embed(frame) + motion + dec_pos));
  return dec_out(x);
}

PairEncoding MotoLamImpl::EncodePair(const torch::Tensor& x_t, const torch::Tensor& x_t1) {
  const int64_t p = cfg_.model().moto().patch_size();
  const auto [u_t, u_t1] = PairTokens(*tokenizer, x_t, x_t1);
  return {Patchify(x_t, p), Patchify(x_t1, p), vq->Project(EncodeContinuous(u_t, u_t1)).unsqueeze(1)};
}

torch::Tensor MotoLamImpl::PredictNext(const torch::Tensor& frame, const torch::Tensor& code) {
  return Decode(frame, code.reshape({code.size(0), code.size(1) * code.size(2), code.size(3)}));
}

torch::Tensor MotoLamImpl::Reencode(const torch::Tensor& frame, const torch::Tensor& future) {
  const int64_t S = cfg_.data().image_size(), p = cfg_.model().moto().patch_size();
  const auto [u_t, u_t1] = PairTokens(*tokenizer, Unpatchify(frame, p, S, S), Unpatchify(future, p, S, S));
  return vq->Project(EncodeContinuous(u_t, u_t1)).unsqueeze(1);
}

torch::Tensor MotoLamImpl::TokenizerSpace(const torch::Tensor& predicted) {
  const int64_t S = cfg_.data().image_size(), p = cfg_.model().moto().patch_size();
  return Tokenize(Unpatchify(predicted, p, S, S));
}

TrainOutputs MotoLamImpl::TrainForward(const TrainInputs& in) {
  const int64_t p = cfg_.model().moto().patch_size();
  const auto [u_t, u_t1] = PairTokens(*tokenizer, in.x_t, in.x_t1, in.u_t, in.u_t1);
  const auto q = vq(EncodeContinuous(u_t, u_t1));
  const auto mse = (Fp32(Decode(Patchify(in.x_t, p), q.z_q)) - Patchify(in.x_t1, p)).pow(2).mean();  // recons_loss
  const auto& vc = cfg_.model().moto().vq();
  TrainOutputs r;
  // latent_motion_tokenizer.py: recons + commit_loss_w (1) x VectorQuantizer2's legacy loss, which
  // weighs the commitment 1 and the codebook beta (vq.codebook_weight here).
  r.total = mse + vc.commitment() * q.commitment_loss + vc.codebook_weight() * q.codebook_loss;
  r.terms = {{"total", r.total}, {"pixel_mse", mse}, {"codebook", q.codebook_loss}, {"commitment", q.commitment_loss}};
  r.diagnostics = UsageDiagnostics(q.usage);
  r.code_usage = q.usage;
  return r;
}

void MotoLamImpl::AfterStep(int64_t step, uint64_t seed, const torch::Tensor& usage) {
  RestartOnSchedule(*vq, cfg_.model().moto().vq().restart_every(), step, seed, usage);
}

}  // namespace gdlam::model
