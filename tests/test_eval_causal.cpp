// Known answers for the model-facing evaluation (Appendix H, Appendix C, Table "Sensitivity"):
// the response-matrix protocol on hand-built models whose groups are disjoint or mixed by
// construction, Diag / Leakage on a hand matrix, the monolithic half split, gate leakage and the
// token fidelity measures on hand-computed values, and the copy-the-current-frame row.
#include <gtest/gtest.h>

#include <torch/torch.h>

#include "common/error.h"  // UserError
#include "eval/causal.h"
#include "eval/device_reads.h"
#include "eval/fidelity.h"
#include "eval/gate_leakage.h"
#include "eval/gate_maps.h"
#include "eval/report.h"
#include "config/config.h"  // config::Load
#include "model/family.h"   // BuildModel

namespace gdlam::eval {
namespace {

constexpr int kGroups = 3, kUnits = 2, kFeatures = 4;

// A linear "model": token p's features = sum_g W[p][g] a_g + offset. Disjoint: W[p][g] = 0 for
// p != g (token g is group g's region), gates one-hot on the group's own token. Re-encoding
// solves the linear map back, so a' is the intervened code, plus `reencode_error` on every unit
// (an imperfect round trip).
CausalSubject LinearSubject(bool disjoint, double reencode_error = 0) {
  torch::manual_seed(3);
  auto W = torch::randn({kGroups, kGroups, kFeatures, kUnits});  // [p, g, F, U]
  if (disjoint) W = W * torch::eye(kGroups).view({kGroups, kGroups, 1, 1});
  const auto offset = torch::ones({kGroups, kFeatures});
  // The whole map as one matrix [P*F, N*U] so re-encoding is a least-squares solve.
  const auto big = W.permute({0, 2, 1, 3}).reshape({kGroups * kFeatures, kGroups * kUnits});
  const auto pinv = torch::pinverse(big);
  CausalSubject s;
  s.groups = kGroups;
  s.decode = [=](const torch::Tensor& a) {
    auto flat = a.reshape({a.size(0), kGroups * kUnits});
    return torch::matmul(flat, big.t()).view({a.size(0), kGroups, kFeatures}) + offset;
  };
  s.reencode = [=](const torch::Tensor& f) {
    auto flat = (f - offset).reshape({f.size(0), kGroups * kFeatures});
    return torch::matmul(flat, pinv.t()).view({f.size(0), kGroups, kUnits}) + reencode_error;
  };
  s.gates = [](const torch::Tensor& a) { return torch::eye(kGroups).unsqueeze(0).expand({a.size(0), kGroups, kGroups}); };
  s.project = [](const torch::Tensor& a) { return a; };
  return s;
}

ResponseSums NoiseResponses(const CausalSubject& s) {
  torch::manual_seed(5);
  const auto a = torch::randn({64, kGroups, kUnits});
  ResponseSums sums(kGroups);
  DeviceReads reads;
  for (int j = 0; j < kGroups; ++j)
    AccumulateResponse(s, a, NoiseIntervention(s, a, j, 0.5, torch::randn({64, kUnits})), j, 1e-6, &sums, &reads);
  reads.Wait();
  return sums;
}

TEST(ResponseMatrix, DisjointGroupsGiveADiagonalMatrix) {
  const auto sums = NoiseResponses(LinearSubject(true));
  EXPECT_LT(sums.Leakage(), 0.01);
  EXPECT_GT(sums.Diag(), 0.1);
  for (int i = 0; i < kGroups; ++i)
    for (int j = 0; j < kGroups; ++j)
      if (i != j) {
        EXPECT_LT(sums.M(i, j), 1e-5) << i << "," << j;
      }
}

TEST(ResponseMatrix, MixedGroupsGiveADenseMatrix) {
  const auto sums = NoiseResponses(LinearSubject(false));
  for (int i = 0; i < kGroups; ++i)
    for (int j = 0; j < kGroups; ++j) EXPECT_GT(sums.M(i, j), 0.05) << i << "," << j;
  EXPECT_GT(sums.Leakage(), 0.2 * sums.Diag());
}

TEST(ResponseMatrix, AnImperfectRoundTripFlattensTheLiteralMatrixButNotTheRoundTripOne) {
  // Disjoint groups whose re-encoding is off by 0.3 on every unit: the literal M (against the
  // true pair's D(z, a)) gets the round-trip error in every entry; against D(z, a'_0) it stays
  // diagonal, and the floor is that error.
  const auto exact = NoiseResponses(LinearSubject(true));
  const auto sums = NoiseResponses(LinearSubject(true, 0.3));
  for (int i = 0; i < kGroups; ++i) {
    EXPECT_GT(sums.Floor()[size_t(i)], 0.05) << i;
    EXPECT_LT(exact.Floor()[size_t(i)], 1e-5) << i;
    for (int j = 0; j < kGroups; ++j) {
      if (i != j) {  // group i's region does not move: the literal entry is exactly its floor
        EXPECT_NEAR(sums.M(i, j), sums.Floor()[size_t(i)], 1e-5) << i << "," << j;
        EXPECT_LT(sums.MFromRoundTrip(i, j), 1e-5) << i << "," << j;
      }
      EXPECT_NEAR(sums.MFromRoundTrip(i, j), exact.M(i, j), 1e-4) << i << "," << j;
    }
  }
  EXPECT_LT(sums.LeakageFromRoundTrip(), 1e-5);
  EXPECT_GT(sums.Leakage(), 0.05);
}

TEST(ResponseMatrix, SwappingInAnotherClipsGroupIsLocalForDisjointGroups) {
  const auto s = LinearSubject(true);
  torch::manual_seed(7);
  const auto a = torch::randn({16, kGroups, kUnits}), donor = torch::randn({16, kGroups, kUnits});
  ResponseSums sums(kGroups);
  DeviceReads reads;
  for (int k = 0; k < kGroups; ++k) AccumulateResponse(s, a, SpliceGroup(a, donor, k), k, 1e-6, &sums, &reads);
  reads.Wait();
  EXPECT_LT(sums.Leakage(), 1e-5);
  EXPECT_GT(sums.Diag(), 0.1);
}

TEST(ResponseMatrix, OneSampleMatchesTheAppendixHFormulaByHand) {
  // One group, one token, one feature: D(a) = 2a + 1, gate 1. a = 1 -> D = 3; intervened a = 2 ->
  // re-encoded a' = 2 -> D = 5. M = |5 - 3| / (|3| + eps0) = 2/3.
  CausalSubject s;
  s.groups = 1;
  s.decode = [](const torch::Tensor& a) { return (2 * a + 1).view({a.size(0), 1, 1}); };
  s.reencode = [](const torch::Tensor& f) { return ((f - 1) / 2).view({f.size(0), 1, 1}); };
  s.gates = [](const torch::Tensor& a) { return torch::ones({a.size(0), 1, 1}); };
  s.project = [](const torch::Tensor& a) { return a; };
  ResponseSums sums(1), off(1);
  DeviceReads reads;
  AccumulateResponse(s, torch::ones({1, 1, 1}), torch::full({1, 1, 1}, 2.0f), 0, 0.0, &sums, &reads);
  reads.Wait();
  EXPECT_NEAR(sums.M(0, 0), 2.0 / 3.0, 1e-6);
  EXPECT_NEAR(sums.MFromRoundTrip(0, 0), 2.0 / 3.0, 1e-6);  // an exact round trip: both readings agree
  EXPECT_NEAR(sums.Floor()[0], 0.0, 1e-7);
  // Re-encoding off by +0.5: a'_0 = E(3) = 1.5 -> D = 4; a' = E(5) = 2.5 -> D = 6.
  // Literal |6 - 3| / 3 = 1; from the round trip |6 - 4| / 3 = 2/3; floor |4 - 3| / 3 = 1/3.
  s.reencode = [](const torch::Tensor& f) { return ((f - 1) / 2 + 0.5).view({f.size(0), 1, 1}); };
  AccumulateResponse(s, torch::ones({1, 1, 1}), torch::full({1, 1, 1}, 2.0f), 0, 0.0, &off, &reads);
  reads.Wait();
  EXPECT_NEAR(off.M(0, 0), 1.0, 1e-6);
  EXPECT_NEAR(off.MFromRoundTrip(0, 0), 2.0 / 3.0, 1e-6);
  EXPECT_NEAR(off.Floor()[0], 1.0 / 3.0, 1e-6);
}

TEST(ResponseSums, DiagAndLeakageOfAHandMatrix) {
  ResponseSums r(2);
  r.sum = {0.9, 0.1, 0.3, 0.7};  // M = [[0.9, 0.1], [0.3, 0.7]] over one sample
  r.count = {1, 1};
  EXPECT_NEAR(r.Diag(), 0.8, 1e-12);
  EXPECT_NEAR(r.Leakage(), 0.2, 1e-12);
}

TEST(CausalLayout, MonolithicCodeIsSplitIntoHalves) {
  auto a = torch::arange(8, torch::kFloat).view({1, 1, 1, 8});  // N = 1, tau = 1, d = 8
  auto s = SubjectCode(a);
  ASSERT_EQ(s.sizes(), (std::vector<int64_t>{1, 2, 4}));
  EXPECT_EQ(s[0][1][0].item<float>(), 4.0f);
  auto g = SubjectCode(torch::zeros({2, 4, 1, 3}));
  EXPECT_EQ(g.sizes(), (std::vector<int64_t>{2, 4, 3}));
  EXPECT_THROW(SubjectCode(torch::zeros({1, 1, 1, 3})), UserError);
}

// Appendix H: a monolithic baseline whose decoder attends to the code gets the two halves of
// the token grid, each weighted by that attention map; one whose decoder adds the code to every
// token, the plain halves; GDLAM with groups, its own gates.
TEST(CausalLayout, MonolithicGatesAreHalvesOfTheDecodersAttentionToTheCode) {
  torch::manual_seed(14);
  const std::string smoke = std::string(GDLAM_SOURCE_DIR) + "/configs/smoke.pbtxt";
  auto lapa = model::BuildModel(config::Load(smoke, {"model.family=LAPA", "model.lapa.width=32",
      "model.lapa.spatial_depth=1", "model.lapa.temporal_depth=1", "model.lapa.decoder_depth=1",
      "model.lapa.num_heads=2", "model.lapa.patch_size=8", "model.lapa.codebook_size=4", "model.lapa.code_dim=8"}));
  lapa->eval();
  torch::NoGradGuard g;
  const auto p = lapa->EncodePair(torch::rand({2, 3, 64, 64}), torch::rand({2, 3, 64, 64}));
  const auto subject = ModelSubject(*lapa, p.frame);
  EXPECT_EQ(GateKind(*lapa), "half split of the decoder's attention to the code");
  const auto gates = subject.gates(SubjectCode(p.code));  // [B, 2, P]
  const auto mass = lapa->CodeAttention(p.frame, p.code);   // [B, P]
  ASSERT_EQ(gates.sizes(), (std::vector<int64_t>{2, 2, 64}));
  for (int64_t t = 0; t < 64; ++t) {
    const bool left = t % 8 < 4;  // row-major 8 x 8 grid: columns 0-3 are the left half
    EXPECT_EQ(gates[1][left ? 0 : 1][t].item<float>(), mass[1][t].item<float>()) << t;
    EXPECT_EQ(gates[1][left ? 1 : 0][t].item<float>(), 0.f) << t;
  }
  auto moto = model::BuildModel(config::Load(smoke, {"model.family=MOTO", "model.moto.width=32",
      "model.moto.encoder_depth=1", "model.moto.decoder_width=32", "model.moto.decoder_depth=1", "model.moto.num_heads=2",
      "model.moto.patch_size=16", "model.moto.vq.codebook_size=8", "model.moto.vq.code_dim=4"}));
  EXPECT_EQ(GateKind(*moto), "fixed half split");
  auto gdlam = model::BuildModel(config::Load(smoke));
  EXPECT_EQ(GateKind(*gdlam), "model");
}

TEST(CausalLayout, GroupStdIsTheRootMeanUnitVariance) {
  // Group 0 units: {0, 2} and {0, 4} -> variances 1 and 4 -> sqrt(2.5).
  auto codes = torch::tensor({0.f, 0.f, 2.f, 4.f}).view({2, 1, 2});
  EXPECT_NEAR(GroupStd(codes)[0], std::sqrt(2.5), 1e-9);
}

TEST(GateLeakage, FractionOfDynamicMassOnBackground) {
  // 2x2 token grid over a 4x4 mask; background bit 3 set on the left half.
  auto masks = torch::zeros({1, 4, 4}, torch::kUInt8);
  masks.index_put_({0, torch::indexing::Slice(), torch::indexing::Slice(0, 2)}, 8);
  const auto bg = BackgroundPerToken(masks, 3, 2);
  ASSERT_TRUE(torch::allclose(bg, torch::tensor({1.f, 0.f, 1.f, 0.f}).view({1, 4})));
  // Static group 0 all on background (ignored); group 1: mass 1 on token 0 (bg), 3 on token 1.
  auto gates = torch::tensor({1.f, 0.f, 1.f, 0.f, 1.f, 3.f, 0.f, 0.f}).view({1, 2, 4});
  EXPECT_NEAR(GateLeakage(gates, bg, 0).item<float>(), 0.25, 1e-6);
  // Without a static group both count: (2 + 1) / (2 + 4) = 0.5.
  EXPECT_NEAR(GateLeakage(gates, bg, -1).item<float>(), 0.5, 1e-6);
  EXPECT_EQ(GateLeakage(torch::zeros({1, 2, 4}), bg, 0).item<float>(), 0.0f);
}

TEST(GateMaps, MeanCoverageAndShapeDistanceByHand) {
  // Three groups over 4 tokens: uniform; all on token 0; half on tokens 2 and 3.
  auto gates = torch::tensor({1.f, 1.f, 1.f, 1.f, 2.f, 0.f, 0.f, 0.f, 0.f, 0.f, 1.f, 1.f}).view({1, 3, 4});
  const auto s = GateMapShapes(gates);
  EXPECT_TRUE(torch::allclose(s.mean, torch::tensor({1.f, 0.5f, 0.5f}).view({1, 3})));
  // exp(entropy) / P: 4 / 4, 1 / 4, 2 / 4.
  EXPECT_TRUE(torch::allclose(s.coverage, torch::tensor({1.f, 0.25f, 0.5f}).view({1, 3})));
  // TV(0,1) = 0.75, TV(0,2) = 0.5, TV(1,2) = 1: mean 0.75.
  EXPECT_NEAR(s.distance.item<float>(), 0.75, 1e-6);
  // Same shape at another scale, and an all-zero map (read as uniform): distance 0.
  auto same = torch::tensor({0.1f, 0.2f, 0.3f, 0.4f, 1.f, 2.f, 3.f, 4.f}).view({1, 2, 4});
  EXPECT_NEAR(GateMapShapes(same).distance.item<float>(), 0.0, 1e-6);
  auto shut = torch::tensor({0.f, 0.f, 0.f, 0.f, 1.f, 1.f, 1.f, 1.f}).view({1, 2, 4});
  EXPECT_NEAR(GateMapShapes(shut).distance.item<float>(), 0.0, 1e-6);
  EXPECT_NEAR(GateMapShapes(shut).coverage[0][0].item<float>(), 1.0, 1e-6);
  EXPECT_THROW(GateMapShapes(torch::ones({1, 1, 4})), UserError);
}

TEST(Fidelity, TokenMseAndCosineByHand) {
  auto pred = torch::tensor({1.f, 0.f, 0.f, 1.f}).view({1, 2, 2});
  auto target = torch::tensor({1.f, 0.f, 1.f, 0.f}).view({1, 2, 2});
  auto [mse, cos] = TokenMseCos(pred, target);
  EXPECT_NEAR(mse.item<float>(), 0.5, 1e-6);  // (0 + 0 + 1 + 1) / 4
  EXPECT_NEAR(cos.item<float>(), 0.5, 1e-6);  // tokens: cos 1 and cos 0
}

// The copy row: the current frame's tokens as the prediction. Equal frames: error 0, cosine 1.
TEST(Fidelity, CopyingTheCurrentFrameIsScoredAgainstTheNextFramesTokens) {
  torch::manual_seed(4);
  auto m = model::BuildModel(config::Load(std::string(GDLAM_SOURCE_DIR) + "/configs/smoke.pbtxt"));
  m->eval();
  const auto x = torch::randn({2, 3, 64, 64}), x1 = torch::randn({2, 3, 64, 64});
  FidelitySums same, other;
  DeviceReads reads;
  AccumulateFidelity(*m, x, x, m->EncodePair(x, x), &same, &reads);
  reads.Wait();
  EXPECT_NEAR(same.copy_mse, 0.0, 1e-12);
  EXPECT_NEAR(same.copy_cos, 2.0, 1e-5);  // a sum over the 2 samples
  AccumulateFidelity(*m, x, x1, m->EncodePair(x, x1), &other, &reads);
  reads.Wait();
  torch::NoGradGuard g;
  const auto [mse, cos] = TokenMseCos(m->Tokenize(x), m->Tokenize(x1));
  EXPECT_NEAR(other.copy_mse, mse.sum().item<double>(), 1e-9);
  EXPECT_NEAR(other.copy_cos, cos.sum().item<double>(), 1e-9);
  EXPECT_GT(other.copy_mse, 0);
  EXPECT_EQ(other.count, 2);
}

TEST(Report, SeedStatAndFormatting) {
  const auto s = SeedStat({1.0, 3.0});
  EXPECT_DOUBLE_EQ(s["mean"].get<double>(), 2.0);
  EXPECT_DOUBLE_EQ(s["std"].get<double>(), 1.0);
  EXPECT_EQ(FormatStat(s), "2.00 ± 1.00");
  EXPECT_EQ(FormatStat(SeedStat({0.5})), "0.50");
  EXPECT_EQ(FormatStat(nlohmann::json()), "-");
  EXPECT_EQ(FormatStat(SeedStat({5.5e-5})), "5.5e-05");  // small, not "0.00"
  EXPECT_EQ(FormatStat(SeedStat({0.0})), "0.00");
  nlohmann::json r = {{"model_name", "m"}, {"causal", {{"noise", {{"diag", SeedStat({0.9})}, {"leakage", SeedStat({0.05})}}},
                                                       {"cross_r2", SeedStat({0.1})}}}};
  const auto md = RenderMarkdown(r);
  EXPECT_NE(md.find("| m | 0.90 | 0.05 | 0.10 |"), std::string::npos) << md;
}

// Host sums filled from tensors (eval/device_reads.h). On the CPU the values land at once; the
// GPU's deferred landing is tests/test_cuda.cpp's.
TEST(DeviceReads, AddsWidenedValuesAtAStrideAndAppendsRowMajor) {
  DeviceReads reads;
  std::vector<double> to{1, 2, 3, 4, 5, 6};
  reads.AddTo(to.data() + 1, torch::tensor({10.f, 20.f, 30.f}), 2);  // a column of a [3, 2] row-major matrix
  EXPECT_EQ(reads.pending(), 0u);
  EXPECT_EQ(to, (std::vector<double>{1, 12, 3, 24, 5, 36}));
  double x = 0;
  reads.AddTo(&x, torch::tensor({0.1f}));
  EXPECT_EQ(x, double(0.1f));  // the float's value widened, as a host `item<double>()` gives
  EXPECT_NE(x, 0.1);
  std::vector<float> rows{-1.f};
  reads.AppendTo(&rows, torch::arange(4, torch::kDouble).view({2, 2}).t());  // not contiguous: [[0, 2], [1, 3]]
  EXPECT_EQ(rows, (std::vector<float>{-1, 0, 2, 1, 3}));
  reads.Wait();  // nothing left to land
  EXPECT_EQ(to[1], 12);
}

}  // namespace
}  // namespace gdlam::eval
