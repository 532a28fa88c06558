// The model-family interface and the baseline families: the vector quantiser on hand-computed
// values (assignment with ties, straight-through gradient, codebook and commitment terms and
// their gradients, code restart), UniVLA's parts (1-D positions, causal temporal attention, the
// objective, gradient flow), DreamDojo's (patches, temporal attention, pixel MSE + beta KL on
// hand-computed moments, the eval code), Moto's (the legacy VQ weighting, gradient flow, the
// code re-read from predicted pixels) and GDLAM behind the interface giving what its own parts
// give; NSVQ on hand values (the substitution, its gradients, LAPA's replacement of dead codes)
// and LAPA's parts (the difference latent, the stop-gradient decoder queries, the schedule).
#include <gtest/gtest.h>

#include <cmath>

#include <torch/library.h>  // TORCH_LIBRARY_IMPL: the test's meta convolution

#include "common/error.h"           // GDLAM_CHECK
#include "config/config.h"          // config::Load
#include "model/family.h"           // BuildModel
#include "model/dreamdojo_lam.h"    // DreamdojoLamImpl
#include "model/gdlam_model.h"      // GdlamModelImpl
#include "model/lapa_lam.h"         // LapaLamImpl
#include "model/lpips.h"            // Lpips
#include "model/nsvq.h"             // NoiseSubstitutionVq
#include "model/moto_lam.h"         // MotoLamImpl
#include "model/space_time.h"       // SpaceTimeBlock, Sinusoidal1d, Patchify
#include "model/univla_lam.h"       // UnivlaLamImpl
#include "model/vector_quantizer.h" // VectorQuantizer

namespace gdlam::model {
namespace {

const std::string kSrc = GDLAM_SOURCE_DIR;

pb::Config Smoke(std::vector<std::string> overrides = {}) { return config::Load(kSrc + "/configs/smoke.pbtxt", overrides); }

pb::Config UnivlaSmoke(std::vector<std::string> overrides = {}) {
  std::vector<std::string> o = {"model.family=UNIVLA", "model.univla.width=32", "model.univla.encoder_depth=1",
                                "model.univla.decoder_depth=1", "model.univla.num_heads=2",
                                "model.univla.vq.code_dim=8", "model.univla.vq.codebook_size=4"};
  o.insert(o.end(), overrides.begin(), overrides.end());
  return Smoke(o);
}

// Codebook e0 = (0, 0), e1 = (1, 0), e2 = (0, 2) and four tokens:
//   z0 = (0.9, 0.1): d^2 = 0.82, 0.02, 4.42 -> e1;   z1 = (0.2, 1.2): 1.48, 2.08, 0.68 -> e2;
//   z2 = (0.5, 0.0): 0.25, 0.25, 4.25 -> e0 (tie, the lower index);   z3 = (0.1, 1.9): -> e2.
// z - e: (-0.1, 0.1), (0.2, -0.8), (0.5, 0), (0.1, -0.1); squares sum to 0.97 over 8 elements.
struct HandCase {
  VectorQuantizer vq{3, 2};
  torch::Tensor z;
  HandCase() {
    torch::NoGradGuard g;
    vq->codebook.copy_(torch::tensor({0.f, 0.f, 1.f, 0.f, 0.f, 2.f}).view({3, 2}));
    z = torch::tensor({0.9f, 0.1f, 0.2f, 1.2f, 0.5f, 0.0f, 0.1f, 1.9f}).view({1, 4, 2});
  }
};

TEST(VectorQuantizer, NearestCodeWithTiesToTheLowerIndexAndUsage) {
  HandCase h;
  const auto q = h.vq(h.z);
  EXPECT_TRUE(torch::equal(q.indices, torch::tensor({1, 2, 0, 2}, torch::kLong).view({1, 4})));
  EXPECT_TRUE(torch::equal(q.usage, torch::tensor({1.f, 1.f, 2.f})));
  EXPECT_TRUE(torch::allclose(q.z_q, torch::tensor({1.f, 0.f, 0.f, 2.f, 0.f, 0.f, 0.f, 2.f}).view({1, 4, 2})));
  EXPECT_NEAR(q.codebook_loss.item<double>(), 0.97 / 8, 1e-6);
  EXPECT_NEAR(q.commitment_loss.item<double>(), 0.97 / 8, 1e-6);
  EXPECT_TRUE(torch::allclose(h.vq->Project(h.z), q.z_q));
}

TEST(VectorQuantizer, StraightThroughCodebookAndCommitmentGradients) {
  HandCase h;
  // Straight through: d(sum w * z_q)/dz = w, and the codebook gets nothing from that path.
  auto z = h.z.clone().requires_grad_(true);
  auto w = torch::arange(8, torch::kFloat).view({1, 4, 2});
  (h.vq(z).z_q * w).sum().backward();
  EXPECT_TRUE(torch::allclose(z.grad(), w));
  EXPECT_FALSE(h.vq->codebook.grad().defined() && h.vq->codebook.grad().abs().sum().item<float>() > 0);
  // Codebook term: d/de_k = -2/8 sum over its tokens of (z - e); the encoder gets none of it.
  z.mutable_grad() = torch::Tensor();
  h.vq(z).codebook_loss.backward();
  const auto expect_e = torch::tensor({-0.125f, 0.f, 0.025f, -0.025f, -0.075f, 0.225f}).view({3, 2});
  EXPECT_TRUE(torch::allclose(h.vq->codebook.grad(), expect_e, 1e-5, 1e-6)) << h.vq->codebook.grad();
  EXPECT_FALSE(z.grad().defined() && z.grad().abs().sum().item<float>() > 0);
  // Commitment: d/dz = 2/8 (z - e); the codebook gets none of it.
  h.vq->codebook.mutable_grad().zero_();
  h.vq(z).commitment_loss.backward();
  const auto expect_z = torch::tensor({-0.1f, 0.1f, 0.2f, -0.8f, 0.5f, 0.f, 0.1f, -0.1f}).view({1, 4, 2}) * 0.25f;
  EXPECT_TRUE(torch::allclose(z.grad(), expect_z, 1e-5, 1e-6)) << z.grad();
  EXPECT_EQ(h.vq->codebook.grad().abs().sum().item<float>(), 0.f);
}

TEST(VectorQuantizer, RestartMovesOnlyUnusedCodesNearUsedOnesTheSameForTheSameSeed) {
  torch::manual_seed(3);
  VectorQuantizer a(4, 8), b(4, 8);
  {
    torch::NoGradGuard g;
    b->codebook.copy_(a->codebook);
  }
  const auto before = a->codebook.detach().clone();
  const auto usage = torch::tensor({3.f, 0.f, 1.f, 0.f});
  EXPECT_EQ(a->Restart(usage, 42), 2);
  EXPECT_EQ(b->Restart(usage, 42), 2);
  EXPECT_TRUE(torch::equal(a->codebook, b->codebook));  // what every worker computes
  const auto after = a->codebook.detach();
  EXPECT_TRUE(torch::equal(after[0], before[0]));
  EXPECT_TRUE(torch::equal(after[2], before[2]));
  const double sd = before.std().item<double>();
  for (int k : {1, 3}) {
    const double to0 = (after[k] - before[0]).abs().max().item<double>(), to2 = (after[k] - before[2]).abs().max().item<double>();
    EXPECT_LT(std::min(to0, to2), 0.06 * sd) << "code " << k << " is not a copy of a used code";
    EXPECT_GT(std::min(to0, to2), 0.0) << "code " << k << " is an exact copy: it would never part from its source";
  }
  EXPECT_EQ(a->Restart(torch::ones({4}), 1), 0);  // every code used: nothing moves
}

TEST(Univla, Sinusoidal1dOnHandValues) {
  const auto pe = Sinusoidal1d(3, 4);  // channel 2i: sin(p / 10000^(2i/4)), 2i+1: cos
  EXPECT_FLOAT_EQ(pe[0][0].item<float>(), 0.f);
  EXPECT_FLOAT_EQ(pe[0][1].item<float>(), 1.f);
  EXPECT_NEAR(pe[1][0].item<float>(), std::sin(1.0), 1e-6);
  EXPECT_NEAR(pe[1][1].item<float>(), std::cos(1.0), 1e-6);
  EXPECT_NEAR(pe[2][2].item<float>(), std::sin(2.0 / 100.0), 1e-6);
  EXPECT_NEAR(pe[2][3].item<float>(), std::cos(2.0 / 100.0), 1e-6);
}

TEST(Univla, TemporalAttentionIsCausalOverThePair) {
  torch::manual_seed(0);
  SpaceTimeBlock block(16, 2, true);
  auto x = torch::randn({2, 2, 5, 16});
  auto y = x.clone();
  y.select(1, 1).add_(torch::randn({2, 5, 16}));  // the second frame changes
  torch::NoGradGuard g;
  const auto ox = block(x), oy = block(y);
  EXPECT_TRUE(torch::allclose(ox.select(1, 0), oy.select(1, 0)));  // the first frame cannot see it
  EXPECT_FALSE(torch::allclose(ox.select(1, 1), oy.select(1, 1)));
}

TEST(Univla, ObjectiveIsFeatureMsePlusCodebookPlusBetaCommitmentAndEveryPartLearns) {
  torch::manual_seed(1);
  const auto cfg = UnivlaSmoke({"model.univla.vq.commitment=0.5"});
  auto m = BuildModel(cfg);
  ASSERT_EQ(m->family(), "UNIVLA");
  auto& u = dynamic_cast<UnivlaLamImpl&>(*m);
  m->train();
  TrainInputs in;
  in.x_t = torch::randn({3, 3, 64, 64}), in.x_t1 = torch::randn({3, 3, 64, 64});
  const auto out = m->TrainForward(in);
  std::map<std::string, double> t;
  for (const auto& [k, v] : out.terms) t[k] = v.item<double>();
  EXPECT_NEAR(t["total"], t["feature_mse"] + t["codebook"] + 0.5 * t["commitment"], 1e-5 * std::abs(t["total"]));
  EXPECT_NEAR(t["codebook"], t["commitment"], 1e-6);  // the same value, different gradients
  EXPECT_EQ(out.code_usage.sum().item<float>(), 3.f * 4.f);  // B x Q tokens
  out.total.backward();
  for (const auto& p : u.tokenizer->parameters()) EXPECT_FALSE(p.grad().defined());
  for (auto* part : {&u.enc_in, &u.dec_in}) {
    double g = 0;
    for (const auto& p : (*part)->parameters()) g += p.grad().abs().sum().item<double>();
    EXPECT_GT(g, 0);
  }
  EXPECT_GT(u.queries.grad().abs().sum().item<double>(), 0);
  EXPECT_GT(u.vq->codebook.grad().abs().sum().item<double>(), 0);
}

TEST(Univla, TheDecoderGradientReachesTheEncoderStraightThrough) {
  torch::manual_seed(2);
  auto m = BuildModel(UnivlaSmoke({"model.univla.vq.commitment=0"}));
  auto& u = dynamic_cast<UnivlaLamImpl&>(*m);
  m->train();
  TrainInputs in;
  in.x_t = torch::randn({2, 3, 64, 64}), in.x_t1 = torch::randn({2, 3, 64, 64});
  // Feature MSE alone: without the straight-through path the encoder would get no gradient.
  const auto out = m->TrainForward(in);
  out.terms[1].second.backward();
  ASSERT_EQ(out.terms[1].first, "feature_mse");
  EXPECT_GT(u.to_codebook->weight.grad().abs().sum().item<double>(), 0);
  EXPECT_FALSE(u.vq->codebook.grad().defined() && u.vq->codebook.grad().abs().sum().item<double>() > 0);
}

TEST(Univla, TheEvalCodeIsQuantisedAndProjectionKeepsIt) {
  torch::manual_seed(3);
  auto m = BuildModel(UnivlaSmoke());
  m->eval();
  torch::NoGradGuard g;
  const auto x = torch::randn({2, 3, 64, 64}), x1 = torch::randn({2, 3, 64, 64});
  const auto p = m->EncodePair(x, x1);
  EXPECT_EQ(p.code.sizes(), (std::vector<int64_t>{2, 1, 4, 8}));
  EXPECT_EQ(p.frame.sizes(), (std::vector<int64_t>{2, 64, 64}));  // the tokenizer's tokens
  EXPECT_TRUE(torch::equal(m->ProjectCode(p.code), p.code));
  const auto& book = dynamic_cast<UnivlaLamImpl&>(*m).vq->codebook;
  const auto rows = p.code.reshape({-1, 1, 8});
  EXPECT_EQ((rows - book.unsqueeze(0)).abs().sum(-1).eq(0).any(1).all().item<bool>(), true);  // each token a code
  EXPECT_EQ(m->PredictNext(p.frame, p.code).sizes(), p.future.sizes());
  EXPECT_FALSE(m->Gates(p.frame, p.code).defined());
  EXPECT_FALSE(m->variational());
}

TEST(Families, GdlamBehindTheInterfaceGivesWhatItsOwnPartsGive) {
  torch::manual_seed(4);
  auto m = BuildModel(Smoke());
  ASSERT_EQ(m->family(), "GDLAM");
  auto& g = dynamic_cast<GdlamModelImpl&>(*m);
  m->eval();
  torch::NoGradGuard ng;
  const auto x = torch::randn({2, 3, 64, 64}), x1 = torch::randn({2, 3, 64, 64});
  const auto p = m->EncodePair(x, x1);
  const auto lat = g.Encode(x, x1);
  EXPECT_TRUE(torch::equal(p.code, lat.a));
  EXPECT_TRUE(torch::equal(m->PredictNext(p.frame, p.code), g.Predict(p.frame, lat.a).z));
  EXPECT_TRUE(torch::equal(m->Gates(p.frame, p.code), g.Gates(p.frame, lat.a)));
  EXPECT_TRUE(torch::equal(m->Reencode(p.frame, p.future), lat.a));
  EXPECT_EQ(m->code_shape().units(), 4 * 32);
  EXPECT_EQ(m->NoiseShape(), (std::vector<int64_t>{4, 1, 32}));
}

}  // namespace
}  // namespace gdlam::model

namespace gdlam::model {
namespace {

pb::Config DreamdojoSmoke(std::vector<std::string> overrides = {}) {
  std::vector<std::string> o = {"model.family=DREAMDOJO", "model.dreamdojo.width=32", "model.dreamdojo.encoder_depth=1",
                                "model.dreamdojo.decoder_depth=1", "model.dreamdojo.num_heads=2",
                                "model.dreamdojo.patch_size=16", "model.dreamdojo.latent_dim=8"};
  o.insert(o.end(), overrides.begin(), overrides.end());
  return config::Load(std::string(GDLAM_SOURCE_DIR) + "/configs/smoke.pbtxt", o);
}

TEST(Dreamdojo, PatchesInRowColumnChannelOrderAndBack) {
  const auto x = torch::arange(2 * 3 * 4 * 4, torch::kFloat).view({2, 3, 4, 4});
  const auto p = Patchify(x, 2);  // [2, 4 patches, 2 * 2 * 3]
  ASSERT_EQ(p.sizes(), (std::vector<int64_t>{2, 4, 12}));
  // Patch 1 of image 0 is rows 0-1, columns 2-3; its first values: (row 0, col 2) of channels 0, 1, 2.
  EXPECT_EQ(p[0][1][0].item<float>(), x[0][0][0][2].item<float>());
  EXPECT_EQ(p[0][1][1].item<float>(), x[0][1][0][2].item<float>());
  EXPECT_EQ(p[0][1][3].item<float>(), x[0][0][0][3].item<float>());
  EXPECT_EQ(p[0][1][6].item<float>(), x[0][0][1][2].item<float>());
  EXPECT_TRUE(torch::equal(Unpatchify(p, 2, 4, 4), x));
}

TEST(Dreamdojo, TemporalAttentionSeesBothFrames) {
  torch::manual_seed(0);
  SpaceTimeBlock block(16, 2, true, /*causal=*/false);
  auto x = torch::randn({1, 2, 3, 16});
  auto y = x.clone();
  // Not a constant shift: the block's layer norms remove it before either attention sees it.
  y.select(1, 1).add_(torch::randn({1, 3, 16}));
  torch::NoGradGuard g;
  EXPECT_FALSE(torch::allclose(block(x).select(1, 0), block(y).select(1, 0), 1e-3, 1e-3));
}

TEST(Dreamdojo, ObjectiveIsPixelMsePlusBetaKlOnHandValues) {
  torch::manual_seed(5);
  auto m = BuildModel(DreamdojoSmoke({"model.dreamdojo.beta=0.5"}));
  ASSERT_EQ(m->family(), "DREAMDOJO");
  auto& d = dynamic_cast<DreamdojoLamImpl&>(*m);
  m->train();
  TrainInputs in;
  in.x_t = torch::randn({2, 3, 64, 64}), in.x_t1 = torch::randn({2, 3, 64, 64});
  in.noise.eps = torch::zeros({2, 1, 1, 8});  // z = mu: the reconstruction is the eval decode's
  const auto out = m->TrainForward(in);
  std::map<std::string, double> t;
  for (const auto& [k, v] : out.terms) t[k] = v.item<double>();
  // KL of N(mu, e^logvar) to N(0, 1), summed over the code, batch mean, from the encoder's moments.
  torch::NoGradGuard g;
  const auto frame = Patchify(d.ToUnit(in.x_t), 16), future = Patchify(d.ToUnit(in.x_t1), 16);
  const auto [mu, logvar] = d.Moments(frame, future);
  const double kl = (0.5 * (mu.pow(2) + logvar.exp() - 1 - logvar).sum(1)).mean().item<double>();
  EXPECT_NEAR(t["kl"], kl, 1e-5 * std::max(1.0, kl));
  const double mse = (d.Decode(frame, mu) - future).pow(2).mean().item<double>();
  EXPECT_NEAR(t["pixel_mse"], mse, 1e-6);
  EXPECT_NEAR(t["total"], mse + 0.5 * kl, 1e-5 * std::max(1.0, t["total"]));
  // The decoder's output is a frame in [0, 1] (a sigmoid); ToUnit undoes the ImageNet normalisation.
  const auto pred = d.Decode(frame, mu);
  EXPECT_GE(pred.min().item<float>(), 0.f);
  EXPECT_LE(pred.max().item<float>(), 1.f);
  EXPECT_TRUE(torch::allclose(d.FromUnit(d.ToUnit(in.x_t)), in.x_t, 1e-5, 1e-5));
}

TEST(Dreamdojo, EveryPartLearnsAndTheEvalCodeIsTheMean) {
  torch::manual_seed(6);
  auto m = BuildModel(DreamdojoSmoke());
  auto& d = dynamic_cast<DreamdojoLamImpl&>(*m);
  m->train();
  TrainInputs in;
  in.x_t = torch::randn({2, 3, 64, 64}), in.x_t1 = torch::randn({2, 3, 64, 64});
  m->TrainForward(in).total.backward();
  for (const auto& p : d.tokenizer->parameters()) EXPECT_FALSE(p.grad().defined());
  EXPECT_GT(d.prompt.grad().abs().sum().item<double>(), 0);
  EXPECT_GT(d.fc->weight.grad().abs().sum().item<double>(), 0);
  EXPECT_GT(d.action_up->weight.grad().abs().sum().item<double>(), 0);
  m->eval();
  torch::NoGradGuard g;
  const auto p = m->EncodePair(in.x_t, in.x_t1);
  EXPECT_EQ(p.code.sizes(), (std::vector<int64_t>{2, 1, 1, 8}));
  EXPECT_EQ(m->grid(), 4);  // 64 px in patches of 16
  const auto c = m->EncodeCode(in.x_t, in.x_t1);
  EXPECT_TRUE(torch::equal(c.code, p.code));
  EXPECT_TRUE(torch::equal(c.mu, p.code));
  ASSERT_TRUE(c.logvar.defined());
  const auto eps = torch::ones_like(c.mu);
  EXPECT_TRUE(torch::allclose(m->PosteriorSample(c.mu, c.logvar, eps), c.mu + torch::exp(0.5 * c.logvar)));  // no renorm
  EXPECT_EQ(m->TokenizerSpace(m->PredictNext(p.frame, p.code)).sizes(), m->Tokenize(in.x_t1).sizes());
}

}  // namespace
}  // namespace gdlam::model

namespace gdlam::model {
namespace {

pb::Config MotoSmoke(std::vector<std::string> overrides = {}) {
  std::vector<std::string> o = {"model.family=MOTO", "model.moto.width=32", "model.moto.encoder_depth=1",
                                "model.moto.decoder_width=32", "model.moto.decoder_depth=1", "model.moto.num_heads=2",
                                "model.moto.patch_size=16", "model.moto.vq.codebook_size=8", "model.moto.vq.code_dim=4"};
  o.insert(o.end(), overrides.begin(), overrides.end());
  return config::Load(std::string(GDLAM_SOURCE_DIR) + "/configs/smoke.pbtxt", o);
}

TEST(Moto, ObjectiveWeighsCommitmentAndCodebookAsConfiguredAndEveryPartLearns) {
  torch::manual_seed(7);
  auto m = BuildModel(MotoSmoke({"model.moto.vq.commitment=1", "model.moto.vq.codebook_weight=0.25"}));
  ASSERT_EQ(m->family(), "MOTO");
  auto& mo = dynamic_cast<MotoLamImpl&>(*m);
  m->train();
  TrainInputs in;
  in.x_t = torch::randn({2, 3, 64, 64}), in.x_t1 = torch::randn({2, 3, 64, 64});
  const auto out = m->TrainForward(in);
  std::map<std::string, double> t;
  for (const auto& [k, v] : out.terms) t[k] = v.item<double>();
  EXPECT_NEAR(t["total"], t["pixel_mse"] + t["commitment"] + 0.25 * t["codebook"], 1e-5 * std::abs(t["total"]));
  EXPECT_EQ(out.code_usage.sum().item<float>(), 2.f * 8.f);  // B x 8 queries
  out.total.backward();
  for (const auto& p : mo.tokenizer->parameters()) EXPECT_FALSE(p.grad().defined());
  EXPECT_GT(mo.projection->weight.grad().abs().sum().item<double>(), 0);
  EXPECT_GT(mo.pool->weight.grad().abs().sum().item<double>(), 0);
  EXPECT_GT(mo.vq->codebook.grad().abs().sum().item<double>(), 0);
  EXPECT_GT(mo.queries.grad().abs().sum().item<double>(), 0);
}

TEST(Moto, TheCodeIsQuantisedAndReencodingReadsThePredictedPixels) {
  torch::manual_seed(8);
  auto m = BuildModel(MotoSmoke());
  m->eval();
  torch::NoGradGuard g;
  const auto x = torch::randn({2, 3, 64, 64}), x1 = torch::randn({2, 3, 64, 64});
  const auto p = m->EncodePair(x, x1);
  EXPECT_EQ(p.code.sizes(), (std::vector<int64_t>{2, 1, 8, 4}));
  EXPECT_EQ(p.frame.sizes(), (std::vector<int64_t>{2, 16, 16 * 16 * 3}));  // 64 px in patches of 16
  EXPECT_TRUE(torch::equal(m->ProjectCode(p.code), p.code));
  EXPECT_TRUE(torch::equal(m->Reencode(p.frame, p.future), p.code));  // the true future gives the pair's code
  const auto pred = m->PredictNext(p.frame, p.code);
  EXPECT_EQ(pred.sizes(), p.future.sizes());
  EXPECT_EQ(m->TokenizerSpace(pred).sizes(), m->Tokenize(x1).sizes());
  EXPECT_FALSE(m->variational());
}

}  // namespace
}  // namespace gdlam::model

namespace gdlam::model {
namespace {

// NSVQ on hand values. Codebook e0 = (0, 0), e1 = (1, 0); z0 = (0.9, 0.1) -> e1, z1 = (0.1, -0.1)
// -> e0, both at distance r = sqrt(0.02). Noise v0 = (3, 4) (|v0| = 5), v1 = (0, -2) (|v1| = 2):
//   q0 = z0 + (r / 5) (3, 4),   q1 = z1 + (r / 2) (0, -2) = (0.1, -0.1 - r).
// Gradients of sum(q0 + q1): d/de1 = (7 / 5) (e1 - z0) / r = 1.4 (0.7071, -0.7071);
// d/de0 = (-2 / 2) (e0 - z1) / r = (0.7071, -0.7071); d/dz0 = (1, 1) + 1.4 (z0 - e1) / r.
TEST(Nsvq, SubstitutionOnHandValuesAndItsGradients) {
  NoiseSubstitutionVq vq(2, 2);
  {
    torch::NoGradGuard g;
    vq->codebook.copy_(torch::tensor({0.f, 0.f, 1.f, 0.f}).view({2, 2}));
  }
  auto z = torch::tensor({0.9f, 0.1f, 0.1f, -0.1f}).view({2, 2}).requires_grad_(true);
  const auto v = torch::tensor({3.f, 4.f, 0.f, -2.f}).view({2, 2});
  const auto s = vq(z, v);
  const double r = std::sqrt(0.02), h = std::sqrt(0.5);
  EXPECT_TRUE(torch::equal(s.indices, torch::tensor({1, 0}, torch::kLong)));
  EXPECT_TRUE(torch::equal(s.usage, torch::tensor({1.f, 1.f})));
  const auto want = torch::tensor({float(0.9 + 3 * r / 5), float(0.1 + 4 * r / 5), 0.1f, float(-0.1 - r)}).view({2, 2});
  EXPECT_TRUE(torch::allclose(s.q, want, 1e-6, 1e-6));
  // The substitute lies exactly as far from z as the chosen code.
  EXPECT_TRUE(torch::allclose((s.q - z).norm(2, 1), torch::full({2}, float(r)), 1e-6, 1e-6));
  s.q.sum().backward();
  const auto gc = vq->codebook.grad();
  EXPECT_TRUE(torch::allclose(gc, torch::tensor({float(h), float(-h), float(1.4 * h), float(-1.4 * h)}).view({2, 2}), 1e-5, 1e-5));
  EXPECT_NEAR(z.grad()[0][0].item<double>(), 1 - 1.4 * h, 1e-5);
  EXPECT_NEAR(z.grad()[0][1].item<double>(), 1 + 1.4 * h, 1e-5);
  // Evaluation: the chosen code itself.
  EXPECT_TRUE(torch::equal(vq->Project(z.detach()), torch::tensor({1.f, 0.f, 0.f, 0.f}).view({2, 2})));
}

TEST(Nsvq, LapaReplacesOnItsScheduleOnly) {
  for (int64_t s : {10, 20, 90, 100, 500, 900, 1000, 1500, 4500}) EXPECT_TRUE(LapaReplacementStep(s)) << s;
  for (int64_t s : {0, 1, 9, 95, 150, 950, 1100, 4999, 5000, 5500}) EXPECT_FALSE(LapaReplacementStep(s)) << s;
}

TEST(Nsvq, DeadCodesCopyUsedOnesAndTheCountsRestart) {
  const auto book = torch::tensor({0.5f, 0.1f, -0.3f, 0.7f, 0.2f, -0.9f, 0.4f, 0.6f}).view({4, 2});
  const auto run = [&](uint64_t seed, torch::Tensor uses, int64_t* replaced) {
    NoiseSubstitutionVq vq(4, 2);
    torch::NoGradGuard g;
    vq->codebook.copy_(book);
    vq->uses.copy_(uses);
    *replaced = vq->ReplaceDead(6.4, seed);
    EXPECT_TRUE(torch::equal(vq->uses, torch::zeros({4})));
    return vq->codebook.detach().clone();
  };
  int64_t n = 0;
  const auto after = run(3, torch::tensor({10.f, 0.f, 3.f, 7.f}), &n);  // codes 1 and 2 are dead
  EXPECT_EQ(n, 2);
  EXPECT_TRUE(torch::equal(after[0], book[0]));
  EXPECT_TRUE(torch::equal(after[3], book[3]));
  // As many alive as dead: the alive ones in index order (the 1e-12 noise is below float
  // resolution at these values).
  EXPECT_TRUE(torch::equal(after[1], book[0]));
  EXPECT_TRUE(torch::equal(after[2], book[3]));
  // Fewer alive than dead: each dead code copies the one alive code.
  const auto one = run(5, torch::tensor({0.f, 0.f, 9.f, 1.f}), &n);
  EXPECT_EQ(n, 3);
  for (int k = 0; k < 4; ++k) EXPECT_TRUE(torch::equal(one[k], book[2])) << k;
  EXPECT_TRUE(torch::equal(run(4, torch::tensor({1.f, 2.f, 3.f, 6.f}), &n), book));   // none alive: no copy
  EXPECT_EQ(n, 0);
  NoiseSubstitutionVq vq(4, 2);
  vq->CountUse(torch::tensor({0.f, 3.f, 1.f, 0.f}));
  vq->CountUse(torch::tensor({2.f, 5.f, 0.f, 0.f}));
  EXPECT_TRUE(torch::equal(vq->uses, torch::tensor({1.f, 2.f, 1.f, 0.f})));  // steps chosen, not tokens
}

// nsvq.py's pool of copies holds ceil(dead / alive) of each alive code: with 2 alive and 4 dead
// each alive code is copied exactly twice whatever the shuffle (a pool of floor(4 / 2) + 1 = 3
// each would copy one of them three times for some seeds).
TEST(Nsvq, ThePoolOfCopiesHoldsEachAliveCodeCeilDeadOverAliveTimes) {
  const auto book = torch::arange(12, torch::kFloat).view({6, 2});
  for (uint64_t seed = 0; seed < 16; ++seed) {
    NoiseSubstitutionVq vq(6, 2);
    torch::NoGradGuard g;
    vq->codebook.copy_(book);
    vq->uses.copy_(torch::tensor({0.f, 5.f, 0.f, 0.f, 3.f, 0.f}));  // codes 1 and 4 alive at 1.6
    EXPECT_EQ(vq->ReplaceDead(1.6, seed), 4);
    int from1 = 0, from4 = 0;
    for (int k : {0, 2, 3, 5}) {
      from1 += torch::equal(vq->codebook[k], book[1]);
      from4 += torch::equal(vq->codebook[k], book[4]);
    }
    EXPECT_EQ(from1, 2) << "seed " << seed;
    EXPECT_EQ(from4, 2) << "seed " << seed;
  }
}

pb::Config LapaSmoke(std::vector<std::string> overrides = {}) {
  std::vector<std::string> o = {"model.family=LAPA", "model.lapa.width=32", "model.lapa.spatial_depth=1",
                                "model.lapa.temporal_depth=1", "model.lapa.decoder_depth=1", "model.lapa.num_heads=2",
                                "model.lapa.patch_size=8", "model.lapa.codebook_size=4", "model.lapa.code_dim=8"};
  o.insert(o.end(), overrides.begin(), overrides.end());
  return config::Load(std::string(GDLAM_SOURCE_DIR) + "/configs/smoke.pbtxt", o);
}

TEST(Lapa, ObjectiveIsPixelMseOfTheNoiseSubstitutedDecodeAndEveryPartLearns) {
  torch::manual_seed(9);
  auto m = BuildModel(LapaSmoke());
  ASSERT_EQ(m->family(), "LAPA");
  auto& l = dynamic_cast<LapaLamImpl&>(*m);
  m->train();
  TrainInputs in;
  in.x_t = torch::randn({2, 3, 64, 64}), in.x_t1 = torch::randn({2, 3, 64, 64});
  ASSERT_EQ(m->NoiseShape(), (std::vector<int64_t>{4, 8}));  // an 8 x 8 patch grid pooled to 2 x 2 tokens
  in.noise.eps = torch::randn({2, 4, 8});
  const auto out = m->TrainForward(in);
  {
    torch::NoGradGuard g;
    const bool imagenet = l.cfg_.data().normalize() == pb::DataConfig::IMAGENET;
    const auto frame = Patchify(ToUnitPixels(in.x_t, imagenet), 8), future = Patchify(ToUnitPixels(in.x_t1, imagenet), 8);
    const auto q = l.vq(l.Encode(frame, future), in.noise.eps).q;
    const double mse = (l.Decode(frame, q) - future).pow(2).mean().item<double>();
    EXPECT_NEAR(out.total.item<double>(), mse, 1e-6 * mse);
  }
  ASSERT_EQ(out.terms.size(), 2u);  // total and pixel_mse: no codebook or commitment term
  EXPECT_EQ(out.code_usage.sum().item<float>(), 2.f * 4.f);
  out.total.backward();
  for (const auto& p : l.tokenizer->parameters()) EXPECT_FALSE(p.grad().defined());
  for (const auto& item : l.named_parameters()) {
    const auto& name = item.key();
    // The tokenizer is frozen; the last pooling convolution's bias cancels in the difference.
    if (name.rfind("tokenizer.", 0) == 0 || name == "down2.bias") continue;
    ASSERT_TRUE(item.value().grad().defined()) << name;
    EXPECT_GT(item.value().grad().abs().sum().item<double>(), 0) << name;
  }
}

TEST(Lapa, TheLatentIsADifferenceTheDecoderQueriesAreStopGradientAndTheCodeIsQuantised) {
  torch::manual_seed(10);
  auto m = BuildModel(LapaSmoke());
  auto& l = dynamic_cast<LapaLamImpl&>(*m);
  const auto x = torch::rand({2, 3, 64, 64}), x1 = torch::rand({2, 3, 64, 64});
  const auto f = Patchify(x, 8), f1 = Patchify(x1, 8);
  // The latent is a difference of two poolings: the last convolution's bias cancels.
  const auto z = l.Encode(f, f1).detach();
  {
    torch::NoGradGuard g;
    l.down2->bias.add_(1.5);
  }
  EXPECT_TRUE(torch::allclose(l.Encode(f, f1).detach(), z, 1e-5, 1e-5));
  EXPECT_FALSE(torch::allclose(l.Pool(torch::zeros({2, 64, 32})), torch::zeros({2, 4, 8})));
  // The decoder reads the patch embeddings without a gradient back into them.
  l.Decode(f, torch::randn({2, 4, 8})).sum().backward();
  for (const auto& p : l.patch_embed->parameters()) EXPECT_FALSE(p.grad().defined() && p.grad().abs().sum().item<double>() > 0);
  m->eval();
  torch::NoGradGuard g;
  const auto p = m->EncodePair(x, x1);
  EXPECT_EQ(p.code.sizes(), (std::vector<int64_t>{2, 1, 4, 8}));
  EXPECT_TRUE(torch::equal(m->ProjectCode(p.code), p.code));
  EXPECT_TRUE(torch::equal(m->Reencode(p.frame, p.future), p.code));
  const auto pred = m->PredictNext(p.frame, p.code);
  EXPECT_EQ(pred.sizes(), p.future.sizes());
  EXPECT_EQ(m->TokenizerSpace(pred).sizes(), m->Tokenize(x1).sizes());
  EXPECT_FALSE(m->variational());
  ASSERT_EQ(m->StepState().size(), 1u);
  EXPECT_EQ(m->StepState()[0].first, "vq.uses");
}

// Attention::Weights are the weights forward applies: out(weights @ values) is forward's output.
TEST(Families, AttentionWeightsAreTheOnesForwardApplies) {
  torch::manual_seed(12);
  Attention a(AttentionOptions(8, 2));
  const auto x = torch::randn({2, 3, 8}), kv = torch::randn({2, 5, 8});
  torch::NoGradGuard g;
  const auto w = a->Weights(x, kv);  // [B, H, Lq, Lk]
  ASSERT_EQ(w.sizes(), (std::vector<int64_t>{2, 2, 3, 5}));
  EXPECT_TRUE(torch::allclose(w.sum(-1), torch::ones({2, 2, 3}), 1e-6, 1e-6));
  const auto v = a->value(kv).view({2, 5, 2, 4}).transpose(1, 2);  // [B, H, Lk, dh]
  const auto o = torch::matmul(w, v).transpose(1, 2).reshape({2, 3, 8});
  EXPECT_TRUE(torch::allclose(a->out(o), a->forward(x, kv), 1e-5, 1e-5));
}

// Appendix H's gate of a monolithic baseline: where the decoder attends to the code. UniVLA's
// current tokens and LAPA's patch queries each put a mass in (0, 1) on the action tokens (the
// rest goes to the current tokens or the null tokens); asking for it changes no prediction.
// Decoders that add the code to every token (Moto, DreamDojo) and GDLAM have no such map.
TEST(Families, TheDecodersAttentionToTheCodeLeavesThePredictionAsItIs) {
  torch::manual_seed(13);
  const auto x = torch::rand({2, 3, 64, 64}), x1 = torch::rand({2, 3, 64, 64});
  for (const auto& cfg : {UnivlaSmoke(), LapaSmoke({"model.lapa.decoder_depth=2"})}) {
    auto m = BuildModel(cfg);
    m->eval();
    torch::NoGradGuard g;
    const auto p = m->EncodePair(x, x1);
    const auto before = m->PredictNext(p.frame, p.code);
    ASSERT_TRUE(m->has_code_attention()) << m->family();
    const auto mass = m->CodeAttention(p.frame, p.code);
    ASSERT_EQ(mass.sizes(), (std::vector<int64_t>{2, m->grid() * m->grid()})) << m->family();
    EXPECT_GT(mass.min().item<double>(), 0) << m->family();
    EXPECT_LT(mass.max().item<double>(), 1) << m->family();
    EXPECT_TRUE(torch::equal(m->PredictNext(p.frame, p.code), before)) << m->family();
  }
  // LAPA with one decoder block: the map is that block's cross-attention mass on the 4 action
  // tokens of its 6 context tokens (2 null), by hand from the block's own parts.
  auto m = BuildModel(LapaSmoke());
  auto& l = dynamic_cast<LapaLamImpl&>(*m);
  m->eval();
  torch::NoGradGuard g;
  const auto p = m->EncodePair(x, x1);
  const auto z = p.code.reshape({2, 4, 8});
  auto* block = l.decoder[0]->as<LapaBlock>();
  const auto actions = l.project_out(z.contiguous().reshape({2, 8, 4}).transpose(1, 2));
  auto h = (l.patch_embed->forward(p.frame) + l.pos).unsqueeze(1);  // [B, 1, P, W]
  auto gpe = h.permute({0, 3, 1, 2}).reshape({2, 32, 1, 8, 8});
  gpe = block->peg(torch::nn::functional::pad(gpe, torch::nn::functional::PadFuncOptions({1, 1, 1, 1, 2, 0})));
  h = h + gpe.reshape({2, 32, 1, 64}).permute({0, 2, 3, 1});
  const auto s = block->norm1(h).reshape({2, 64, 32});
  h = h + block->self(s, s).reshape({2, 1, 64, 32});
  const auto ctx = torch::cat({block->norm_context(actions), block->null_context.unsqueeze(0).expand({2, 2, 32})}, 1);
  const auto w = block->cross->Weights(block->norm2(h).reshape({2, 64, 32}), ctx);  // [B, H, P, 6]
  EXPECT_TRUE(torch::allclose(m->CodeAttention(p.frame, p.code), w.narrow(3, 0, 4).sum(-1).mean(1), 1e-6, 1e-6));
  for (const auto& cfg : {MotoSmoke(), DreamdojoSmoke(), Smoke()}) {
    auto other = BuildModel(cfg);
    EXPECT_FALSE(other->has_code_attention()) << other->family();
    EXPECT_FALSE(other->CodeAttention(torch::zeros({1}), torch::zeros({1})).defined()) << other->family();
  }
}

TEST(Lapa, AfterStepCountsUsesAndReplacesDeadCodesAtStep10) {
  torch::manual_seed(11);
  auto m = BuildModel(LapaSmoke());
  auto& l = dynamic_cast<LapaLamImpl&>(*m);
  const auto before = l.vq->codebook.detach().clone();
  for (int64_t s = 0; s < 10; ++s) m->AfterStep(s, 1, torch::tensor({5.f, 0.f, 3.f, 0.f}));
  EXPECT_TRUE(torch::equal(l.vq->uses, torch::tensor({10.f, 0.f, 10.f, 0.f})));
  EXPECT_TRUE(torch::equal(l.vq->codebook.detach(), before));
  m->AfterStep(10, 1, torch::tensor({5.f, 0.f, 3.f, 0.f}));  // LAPA's first replacement
  EXPECT_TRUE(torch::equal(l.vq->uses, torch::zeros({4})));
  const auto after = l.vq->codebook.detach();
  EXPECT_TRUE(torch::equal(after[0], before[0]) && torch::equal(after[2], before[2]));
  EXPECT_TRUE(torch::equal(after[1], before[0]) && torch::equal(after[3], before[2]));  // in index order
}

}  // namespace
}  // namespace gdlam::model

namespace gdlam::model {
namespace {

// The GPU path's placement, checked without a GPU: every family's training and evaluation
// forward, and the backward, on LibTorch's meta device. A tensor made on the CPU inside them (a
// constant, a draw, an index) then meets the parameters' device as it would on a GPU and throws
// ("not on the expected device"); only 0-d CPU tensors pass, on a GPU as here. Meta tensors carry
// shapes and no values, so the paper's full-size model runs in this test as well.
struct PlacementCase {
  std::string name;
  pb::Config cfg;
};

std::vector<PlacementCase> PlacementCases() {
  const std::string cfgs = kSrc + "/configs/";
  std::vector<PlacementCase> c = {
      {"smoke", Smoke()},
      {"smoke, checkpointing", Smoke({"train.activation_checkpointing=true"})},
      {"smoke, deterministic", Smoke({"train.deterministic=true"})},  // the gate's upsampling as a matmul
      {"smoke, math attention", Smoke({"model.attention=MATH"})},
      {"smoke, shared bottleneck", Smoke({"model.ablation.shared_bottleneck=true"})},
      {"smoke, uniform gate", Smoke({"model.ablation.uniform_gate=true"})},
      {"smoke, gate variants", Smoke({"model.predictor.gate_competition=true", "model.predictor.gate_reads_tokens=true",
                                      "model.predictor.global_condition=MEAN"})},
      {"smoke, code-free condition", Smoke({"model.predictor.global_condition=CODE_FREE"})},
      {"smoke, patch tokenizer", Smoke({"model.tokenizer.kind=PATCH", "model.tokenizer.use_swiglu=true"})},
      {"study n4", config::Load(cfgs + "study/n4.pbtxt")},
      {"study n1", config::Load(cfgs + "study/n1.pbtxt")},
      {"paper", config::Load(cfgs + "paper.pbtxt")},
      {"univla", UnivlaSmoke()},
      {"dreamdojo", DreamdojoSmoke()},
      {"moto", MotoSmoke()},
      {"lapa", LapaSmoke()},
  };
  for (const char* f : {"univla", "dreamdojo", "moto", "lapa"})
    c.push_back({std::string("study ") + f, config::Load(cfgs + "study/baselines/" + f + ".pbtxt")});
  return c;
}

// LibTorch's C++ build has no meta kernels for a number of operators (theirs are written in Python,
// torch/_meta_registrations.py): for those the test registers one that first checks the devices as
// a GPU kernel would (a CPU tensor of one or more dimensions beside a meta one is refused), then
// runs the CPU kernel on zeros of the arguments' shapes and hands its outputs back as meta tensors.
bool IsMeta(const c10::IValue& v) { return v.isTensor() && v.toTensor().defined() && v.toTensor().is_meta(); }

// Applies f to every tensor an IValue holds (a tensor, a list of tensors or of optional ones).
template <class F>
c10::IValue MapTensors(const c10::IValue& v, F f) {
  if (v.isTensor()) return v.toTensor().defined() ? c10::IValue(f(v.toTensor())) : v;
  if (v.isTensorList()) {
    std::vector<torch::Tensor> out;
    for (const auto& t : v.toTensorVector()) out.push_back(t.defined() ? f(t) : t);
    return out;
  }
  if (v.isOptionalTensorList()) {
    c10::List<std::optional<torch::Tensor>> out;
    for (const std::optional<torch::Tensor> t : v.toOptionalTensorList())
      out.push_back(t.has_value() && t->defined() ? std::optional<torch::Tensor>(f(*t)) : t);
    return out;
  }
  return v;
}

void ViaCpu(const c10::OperatorHandle& op, torch::jit::Stack* stack) {
  const auto& schema = op.schema();
  const size_t n = schema.arguments().size(), first = stack->size() - n;
  for (size_t i = first; i < stack->size(); ++i)
    MapTensors((*stack)[i], [&](const torch::Tensor& t) {
      TORCH_CHECK(t.is_meta() || t.dim() == 0, schema.name(), ": a tensor of shape ", t.sizes(), " on ", t.device(),
                  " met tensors on meta (the device placement check; \"not on the expected device\" on a GPU)");
      return t;
    });
  std::vector<c10::IValue> given(stack->begin() + long(first), stack->end());  // an out= variant's meta outputs
  for (size_t i = first; i < stack->size(); ++i) {
    auto& a = (*stack)[i];
    if (a.isDevice() && a.toDevice().is_meta()) a = c10::Device(torch::kCPU);
    else a = MapTensors(a, [](const torch::Tensor& t) {
      return t.is_meta() ? torch::zeros(t.sizes(), t.options().device(torch::kCPU)) : t;
    });
  }
  std::vector<c10::IValue> cpu(stack->begin() + long(first), stack->end());
  {
    at::AutoDispatchBelowADInplaceOrView below_autograd;
    op.callBoxed(stack);
  }
  // An argument the operator writes (an out= tensor) takes the shape the CPU kernel gave its copy,
  // and a result that is such an argument is the caller's own meta tensor.
  c10::IValue written;
  for (size_t i = 0; i < n; ++i) {
    const auto* alias = schema.arguments()[i].alias_info();
    if (alias && alias->isWrite() && IsMeta(given[i])) {
      given[i].toTensor().resize_(cpu[i].toTensor().sizes());
      if (written.isNone()) written = given[i];
    }
  }
  for (size_t k = 0, i = stack->size() - schema.returns().size(); i < stack->size(); ++k, ++i)
    (*stack)[i] = schema.returns()[k].alias_info() && !written.isNone()
                      ? written
                      : MapTensors((*stack)[i], [](const torch::Tensor& t) { return t.to(torch::kMeta); });
}

// The operators the families reach that have no C++ meta kernel (found by running this test).
TORCH_LIBRARY_IMPL(aten, Meta, m) {
  for (const char* op : {"convolution", "convolution_backward", "native_batch_norm", "native_layer_norm_backward", "relu",
                         "where.self", "where.self_out", "abs.out", "logical_and.out", "index_select"})
    m.impl(op, torch::CppFunction::makeFromBoxedFunction<&ViaCpu>());
}

// Moves a module built on the CPU (as every caller builds) to the meta device. Module::to would
// refuse (its set_data allows only CPU-to-GPU kinds of moves), so each parameter's and buffer's
// tensor is replaced in place, as set_data does after its check: the module's own handles then
// see meta tensors. Only for modules that have not run a backward yet (no gradient accumulators).
void MoveToMeta(torch::nn::Module& m) {
  torch::NoGradGuard no_grad;
  auto move = [](const torch::Tensor& t) {
    if (t.device().is_meta()) return;  // a tied tensor, moved already
    const auto meta = t.detach().to(torch::kMeta);
    t.unsafeGetTensorImpl()->shallow_copy_from(meta.getIntrusivePtr());
  };
  for (const auto& p : m.parameters()) move(p);
  for (const auto& b : m.buffers()) move(b);
}

LatentActionModelPtr OnMeta(const pb::Config& cfg) {
  auto m = BuildModel(cfg);
  MoveToMeta(*m);
  return m;
}

TEST(Families, EveryForwardAndBackwardKeepsItsTensorsOnTheParametersDevice) {
  const auto meta = torch::TensorOptions().device(torch::kMeta);
  for (const auto& [name, cfg] : PlacementCases()) {
    SCOPED_TRACE(name);
    auto m = OnMeta(cfg);
    const int64_t B = 2, S = cfg.data().image_size();
    const auto x = torch::empty({B, 3, S, S}, meta);
    std::vector<int64_t> tokens;  // the feature cache's [B, P, D], as the tokenizer gives them
    {
      torch::NoGradGuard no_grad;
      tokens = m->Tokenize(x).sizes().vec();
    }
    std::vector<int64_t> eps_shape = {B};
    for (int64_t s : m->NoiseShape()) eps_shape.push_back(s);
    // Pixels and the feature cache's tokens; the caller's noise and the family's own draws.
    for (const bool cache : {false, true})
      for (const bool given_noise : {false, true}) {
        SCOPED_TRACE(std::string(cache ? "cache" : "pixels") + (given_noise ? ", given noise" : ", own noise"));
        m->train();
        TrainInputs in;
        in.x_t = x, in.x_t1 = x;
        if (cache) in.u_t = torch::empty(tokens, meta), in.u_t1 = in.u_t;
        in.weights.beta_kl = 1e-3, in.weights.lambda_mx = 0.1, in.weights.lambda_gs = 0.05;
        in.weights.lambda_ge = 0.05, in.weights.lambda_orth = 0.1;
        in.anti_leak_p = 0.5;
        if (given_noise) {
          if (eps_shape.size() > 1) in.noise.eps = torch::empty(eps_shape, meta);
          in.noise.anti_leak = torch::empty({B}, meta);
        }
        TrainOutputs out;
        ASSERT_NO_THROW(out = m->TrainForward(in));
        ASSERT_TRUE(out.total.device().is_meta());
        for (const auto& [term, v] : out.terms) EXPECT_TRUE(v.device().is_meta()) << term;
        for (const auto& [diag, v] : out.diagnostics) EXPECT_TRUE(v.device().is_meta()) << diag;
        ASSERT_NO_THROW(out.total.backward());
        for (const auto& p : m->parameters()) {
          EXPECT_TRUE(!p.grad().defined() || p.grad().device().is_meta());
        }
      }
    // Evaluation: what eval, diagnose, encode and precompute call.
    torch::NoGradGuard no_grad;
    m->eval();
    PairEncoding e;
    ASSERT_NO_THROW(e = m->EncodePair(x, x));
    EXPECT_NO_THROW(m->EncodeCode(x, x));
    EXPECT_NO_THROW(m->Tokenize(x));
    EXPECT_NO_THROW(m->PredictNext(e.frame, e.code));
    EXPECT_NO_THROW(m->Reencode(e.frame, e.future));
    EXPECT_NO_THROW(m->TokenizerSpace(e.future));
    EXPECT_NO_THROW(m->ProjectCode(e.code));
    if (m->variational()) {
      const auto pc = m->EncodeCode(x, x);
      EXPECT_NO_THROW(m->PosteriorSample(pc.mu, pc.logvar, torch::empty(pc.mu.sizes(), meta)));
    }
    if (m->has_gates()) {
      EXPECT_NO_THROW(m->Gates(e.frame, e.code));
    }
    if (m->has_code_attention()) {
      EXPECT_NO_THROW(m->CodeAttention(e.frame, e.code));
    }
  }
}

// LPIPS (user weights, so no config of the list above has it) and its input scaling.
TEST(Families, LpipsAndItsInputScalingKeepTheirTensorsOnTheInputsDevice) {
  const auto x = torch::empty({2, 3, 64, 64}, torch::TensorOptions().device(torch::kMeta));
  Lpips lp;
  MoveToMeta(*lp);
  torch::Tensor d;
  ASSERT_NO_THROW(d = lp(ToSignedUnit(x, /*imagenet=*/true), ToSignedUnit(x, /*imagenet=*/false)));
  EXPECT_TRUE(d.device().is_meta());
  EXPECT_EQ(d.sizes(), torch::IntArrayRef({2}));
}

}  // namespace
}  // namespace gdlam::model
