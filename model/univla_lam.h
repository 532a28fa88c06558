// The UniVLA / MVP-LAM family (Table 1's feature-space baselines; UniVLA's
// latent_action_model/genie/modules/lam.py, the task-centric stage 1 without its language
// conditioning, which needs instructions these data do not have). Frozen tokenizer features of
// both frames, each with the same learned action queries in front, pass a spatio-temporal
// transformer (spatial attention per frame, causal temporal attention per position); the second
// frame's queries, projected to the code width and vector-quantised, are the code [B, 1, Q, C]
// (one block: a monolithic code). A spatial transformer over [action tokens; current frame's
// tokens] predicts the next frame's features; feature MSE + the VQ terms.
#pragma once

#include <torch/torch.h>

#include "model/latent_action_model.h"  // LatentActionModel
#include "model/space_time.h"           // SpaceTimeBlock, Sinusoidal1d, InProjection
#include "model/tokenizer.h"            // Tokenizer, TokenizerArch
#include "model/vector_quantizer.h"     // VectorQuantizer
#include "proto/config.pb.h"            // pb::Config

namespace gdlam::model {

class UnivlaLamImpl : public LatentActionModel {
 public:
  UnivlaLamImpl(const pb::Config& cfg, const std::string& weights = "");

  std::string family() const override { return "UNIVLA"; }
  CodeShape code_shape() const override;
  int64_t grid() const override { return arch_.grid(); }
  int64_t token_width() const override { return arch_.hidden; }
  torch::Tensor Tokenize(const torch::Tensor& x) override { return tokenizer(x); }
  std::string TokenizerHash() override { return TokenizerHashOf(*tokenizer); }
  /// frame = u_t, future = u_{t+1} (the tokenizer's tokens), code = the quantised queries.
  PairEncoding EncodePair(const torch::Tensor& x_t, const torch::Tensor& x_t1) override;
  torch::Tensor PredictNext(const torch::Tensor& u_t, const torch::Tensor& code) override;
  torch::Tensor Reencode(const torch::Tensor& u_t, const torch::Tensor& future) override;
  torch::Tensor ProjectCode(const torch::Tensor& code) override;  // the nearest codebook vectors
  torch::Tensor Gates(const torch::Tensor&, const torch::Tensor&) override { return {}; }  // none
  /// The decoder's self-attention mass from each current token onto the action tokens.
  torch::Tensor CodeAttention(const torch::Tensor& u_t, const torch::Tensor& code) override;
  bool has_code_attention() const override { return true; }
  torch::Tensor TokenizerSpace(const torch::Tensor& predicted) override { return predicted; }
  TrainOutputs TrainForward(const TrainInputs& in) override;
  /// Every vq.restart_every steps: codes no token of the step's global batch chose restart.
  void AfterStep(int64_t step, uint64_t seed, const torch::Tensor& usage) override;

  /// The encoder's continuous code [B, Q, C] of the token pair (before quantisation).
  torch::Tensor EncodeContinuous(const torch::Tensor& u_t, const torch::Tensor& u_t1);
  /// The predicted next tokens [B, P, D] of u_t [B, P, D] under quantised tokens z_q [B, Q, C];
  /// `code_mass` (optional) receives CodeAttention's map [B, P].
  torch::Tensor Decode(const torch::Tensor& u_t, const torch::Tensor& z_q, torch::Tensor* code_mass = nullptr);

  pb::Config cfg_;
  TokenizerArch arch_;
  Tokenizer tokenizer{nullptr};
  torch::Tensor queries;  // [Q, D] learned action queries, U(-1, 1) (UniVLA's action_latent)
  torch::nn::Sequential enc_in{nullptr}, dec_in{nullptr};  // LN - Linear - LN (UniVLA's ffn in)
  torch::Tensor pos;      // buffer [Q + P, W]
  torch::nn::ModuleList enc_blocks{nullptr}, dec_blocks{nullptr};
  torch::nn::Linear to_codebook{nullptr}, patch_up{nullptr}, action_up{nullptr}, dec_out{nullptr};
  VectorQuantizer vq{nullptr};
};
TORCH_MODULE(UnivlaLam);

}  // namespace gdlam::model
