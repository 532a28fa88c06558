#include "model/univla_lam.h"

#include "common/error.h"  // GDLAM_CHECK
#include "model/precision.h"  // Fp32

namespace gdlam::model {

UnivlaLamImpl::UnivlaLamImpl(const pb::Config& cfg, const std::string& weights) : cfg_(cfg) {
  tokenizer = register_module("tokenizer", BuildFrozenTokenizer(cfg, weights, &arch_));
  const auto& u = cfg.model().univla();
  const int64_t D = arch_.hidden, W = u.width(), Q = u.num_queries(), C = u.vq().code_dim(), P = arch_.grid() * arch_.grid();
  GDLAM_CHECK(W % u.num_heads() == 0, "model.univla.num_heads = {} does not divide model.univla.width = {}", u.num_heads(), W);
  queries = register_parameter("queries", torch::empty({Q, D}).uniform_(-1, 1));
  enc_in = register_module("enc_in", InProjection(D, W));
  dec_in = register_module("dec_in", InProjection(W, W));
  pos = register_buffer("pos", Sinusoidal1d(Q + P, W));
  enc_blocks = register_module("enc_blocks", torch::nn::ModuleList());
  for (int i = 0; i < u.encoder_depth(); ++i) enc_blocks->push_back(SpaceTimeBlock(W, u.num_heads(), true));
  dec_blocks = register_module("dec_blocks", torch::nn::ModuleList());
  for (int i = 0; i < u.decoder_depth(); ++i) dec_blocks->push_back(SpaceTimeBlock(W, u.num_heads(), false));
  to_codebook = register_module("to_codebook", torch::nn::Linear(W, C));
  vq = register_module("vq", VectorQuantizer(u.vq().codebook_size(), C));
  patch_up = register_module("patch_up", torch::nn::Linear(D, W));
  action_up = register_module("action_up", torch::nn::Linear(C, W));
  dec_out = register_module("dec_out", torch::nn::Linear(W, D));
  SetAttentionKind(*this, cfg.model().attention() == pb::ModelConfig::MATH ? AttentionKind::kMath : AttentionKind::kFused);
}

CodeShape UnivlaLamImpl::code_shape() const {
  const auto& u = cfg_.model().univla();
  return {1, u.num_queries(), u.vq().code_dim()};
}

torch::Tensor UnivlaLamImpl::EncodeContinuous(const torch::Tensor& u_t, const torch::Tensor& u_t1) {
  const int64_t B = u_t.size(0), Q = queries.size(0);
  const auto q = queries.unsqueeze(0).expand({B, Q, queries.size(1)});
  auto x = torch::stack({torch::cat({q, u_t}, 1), torch::cat({q, u_t1}, 1)}, 1);  // [B, 2, Q + P, D]
  x = enc_in->forward(x) + pos;
  for (const auto& b : *enc_blocks) x = b->as<SpaceTimeBlock>()->forward(x);
  return to_codebook(x.select(1, 1).narrow(1, 0, Q));  // the second frame's queries: the change
}

torch::Tensor UnivlaLamImpl::Decode(const torch::Tensor& u_t, const torch::Tensor& z_q, torch::Tensor* code_mass) {
  const int64_t Q = z_q.size(1), P = u_t.size(1);
  auto x = torch::cat({action_up(z_q), patch_up(u_t)}, 1).unsqueeze(1);  // [B, 1, Q + P, W]
  x = dec_in->forward(x) + pos;
  torch::Tensor w, mass;
  for (const auto& b : *dec_blocks) {
    x = b->as<SpaceTimeBlock>()->forward(x, code_mass ? &w : nullptr);
    if (code_mass) {  // [B, H, Q + P, Q + P]: the current tokens' rows, the action tokens' columns
      const auto m = w.narrow(2, Q, P).narrow(3, 0, Q).sum(-1).mean(1);  // [B, P]
      mass = mass.defined() ? mass + m : m;
    }
  }
  if (code_mass) *code_mass = mass.defined() ? mass / double(dec_blocks->size()) : torch::zeros({u_t.size(0), P}, u_t.options());
  return dec_out(x.squeeze(1).narrow(1, Q, P));
}

torch::Tensor UnivlaLamImpl::CodeAttention(const torch::Tensor& u_t, const torch::Tensor& code) {
  torch::Tensor mass;
  Decode(u_t, code.reshape({code.size(0), code.size(1) * code.size(2), code.size(3)}), &mass);
  return mass;
}

PairEncoding UnivlaLamImpl::EncodePair(const torch::Tensor& x_t, const torch::Tensor& x_t1) {
  const auto [u_t, u_t1] = PairTokens(*tokenizer, x_t, x_t1);
  PairEncoding e{u_t, u_t1, {}};
  e.code = Reencode(e.frame, e.future);
  return e;
}

torch::Tensor UnivlaLamImpl::PredictNext(const torch::Tensor& u_t, const torch::Tensor& code) {
  return Decode(u_t, code.reshape({code.size(0), code.size(1) * code.size(2), code.size(3)}));
}

torch::Tensor UnivlaLamImpl::Reencode(const torch::Tensor& u_t, const torch::Tensor& future) {
  return vq->Project(EncodeContinuous(u_t, future)).unsqueeze(1);  // [B, 1, Q, C]
}

torch::Tensor UnivlaLamImpl::ProjectCode(const torch::Tensor& code) { return vq->Project(code); }

TrainOutputs UnivlaLamImpl::TrainForward(const TrainInputs& in) {
  const auto [u_t, u_t1] = PairTokens(*tokenizer, in.x_t, in.x_t1, in.u_t, in.u_t1);
  const auto q = vq(EncodeContinuous(u_t, u_t1));
  const auto pred = Decode(u_t, q.z_q);
  const auto& vc = cfg_.model().univla().vq();
  TrainOutputs r;
  const auto mse = (Fp32(pred) - Fp32(u_t1)).pow(2).mean();  // UniVLA genie/model.py: mse_loss
  r.total = mse + vc.codebook_weight() * q.codebook_loss + vc.commitment() * q.commitment_loss;
  r.terms = {{"total", r.total}, {"feature_mse", mse}, {"codebook", q.codebook_loss}, {"commitment", q.commitment_loss}};
  r.diagnostics = UsageDiagnostics(q.usage);
  r.code_usage = q.usage;
  return r;
}

void UnivlaLamImpl::AfterStep(int64_t step, uint64_t seed, const torch::Tensor& usage) {
  RestartOnSchedule(*vq, cfg_.model().univla().vq().restart_every(), step, seed, usage);
}

}  // namespace gdlam::model
