// Known-answer tests of the label-free metrics (Appendix A: Modularity, MIG, DCI on histogram MI
// and boosted-tree importances) and of the Appendix B pieces without a network (KSG, the linear
// probe, the quantised-code entropy), plus the readers of their inputs.
#include <gtest/gtest.h>

#include <Eigen/QR>  // HouseholderQR (random rotations)
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "common/error.h"       // UserError
#include "common/npy.h"         // WriteNpy
#include "common/hdf5_util.h"     // h5::Handle, h5::WriteDataset
#include "eval/codes_io.h"      // ReadMatrix, ParseGroups, WriteMatrixNpy
#include "eval/dci.h"           // Dci, DisentanglementCompleteness
#include "eval/distributed.h"   // Ranks
#include "eval/histogram_mi.h"  // Discretize, Entropy, MutualInformation, CodeEntropy
#include "eval/ksg.h"           // Ksg, KsgMutualInformation, KsgPrepare, Digamma
#include "eval/linear_probe.h"  // LinearProbe, Nmse
#include "eval/mig.h"           // Mig
#include "eval/modularity.h"    // Modularity, PoolRows

namespace gdlam::eval {
namespace {

namespace fs = std::filesystem;

// ---- helpers ------------------------------------------------------------------------------------

std::string Tmp(const std::string& name) {
  const fs::path dir = fs::temp_directory_path() / "gdlam_eval_metrics";
  fs::create_directories(dir);
  return (dir / name).string();
}

void WriteText(const std::string& path, const std::string& text) { std::ofstream(path, std::ios::binary) << text; }

// The message of the UserError f throws, or a marker when it throws none.
std::string ErrorOf(const std::function<void()>& f) {
  try {
    f();
  } catch (const UserError& e) {
    return e.what();
  }
  return "<no UserError>";
}

void ExpectErrorHas(const std::function<void()>& f, const std::vector<std::string>& parts) {
  const std::string msg = ErrorOf(f);
  for (const auto& p : parts) EXPECT_NE(msg.find(p), std::string::npos) << "missing '" << p << "' in: " << msg;
}

double H(const std::vector<double>& p) {  // entropy in nats of a hand-written distribution
  double h = 0;
  for (double v : p)
    if (v > 0) h -= v * std::log(v);
  return h;
}

Matrix Uniform(int n, int k, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  Matrix m(n, k);
  for (Eigen::Index i = 0; i < m.size(); ++i) m.data()[i] = u(rng);
  return m;
}

Matrix Gaussian(int n, int k, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> g(0, 1);
  Matrix m(n, k);
  for (Eigen::Index i = 0; i < m.size(); ++i) m.data()[i] = g(rng);
  return m;
}

Matrix RandomRotation(int k, uint64_t seed) {
  Eigen::HouseholderQR<Matrix> qr(Gaussian(k, k, seed));
  return qr.householderQ() * Matrix::Identity(k, k);
}

// Unit i = factor i + N(0, 0.01^2): the ideal disentangled code.
struct Synthetic {
  Matrix factors, disentangled, rotated;
};
Synthetic MakeSynthetic(int n, int k, uint64_t seed) {
  Synthetic s;
  s.factors = Uniform(n, k, seed);
  s.disentangled = s.factors + 0.01 * Gaussian(n, k, seed + 1);
  // Every unit a rotation of all (centred) factors: information smeared over units.
  s.rotated = (s.factors.rowwise() - s.factors.colwise().mean()) * RandomRotation(k, seed + 2).transpose();
  return s;
}

const Synthetic& Shared() {  // N = 2000 uniform factors, K = C = 5
  static const Synthetic s = MakeSynthetic(2000, 5, 7);
  return s;
}

// ---- histogram MI -------------------------------------------------------------------------------

TEST(HistogramMi, FewDistinctValuesAreCategorical) {
  Eigen::VectorXd x(4);
  x << 2.5, -1, 2.5, 7;
  EXPECT_EQ(Discretize(x, 20), (std::vector<int>{1, 0, 1, 2}));
  EXPECT_EQ(Discretize(x, 3), (std::vector<int>{1, 0, 1, 2}));  // 3 distinct <= 3 bins
}

TEST(HistogramMi, EqualFrequencyBinsByRank) {
  Eigen::VectorXd x(6);
  x << 0.5, 0.1, 0.3, 0.2, 0.9, 0.7;                                  // ranks 3 0 2 1 5 4
  EXPECT_EQ(Discretize(x, 2), (std::vector<int>{1, 0, 0, 0, 1, 1}));  // floor(rank * 2 / 6)
  EXPECT_EQ(Discretize(x, 3), (std::vector<int>{1, 0, 1, 0, 2, 2}));  // floor(rank * 3 / 6)
  Eigen::VectorXd y(40);
  for (int i = 0; i < 40; ++i) y[i] = 39 - i;  // 40 distinct values, 20 bins of 2
  const auto labels = Discretize(y, 20);
  for (int i = 0; i < 40; ++i) EXPECT_EQ(labels[size_t(i)], (39 - i) / 2) << "sample " << i;
}

TEST(HistogramMi, TiedValuesShareTheBinOfTheirFirstRank) {
  // Sorted 0 1 1 1 2 3; without the tie rule ranks 1..3 would straddle the bin edge at rank 3.
  Eigen::VectorXd x(6);
  x << 3, 1, 2, 1, 0, 1;
  EXPECT_EQ(Discretize(x, 2), (std::vector<int>{1, 0, 1, 0, 0, 0}));
}

TEST(HistogramMi, EntropyAndMutualInformationInNats) {
  EXPECT_NEAR(Entropy({0, 0, 0, 1}), 0.5623351446188083, 1e-15);  // -(3/4 ln 3/4 + 1/4 ln 1/4)
  EXPECT_NEAR(Entropy({5, 7, 9, 11}), std::log(4.0), 1e-15);      // labels need not be 0..n-1
  EXPECT_NEAR(MutualInformation({0, 0, 1, 1}, {0, 0, 1, 1}), std::log(2.0), 1e-15);
  EXPECT_EQ(MutualInformation({0, 0, 1, 1}, {0, 1, 0, 1}), 0.0);  // exactly independent
  // a = 0000 1111, b = 0001 1111: I = H(a) + H(b) - H(a, b) = ln2/8 - 5/8 ln 5/8 = 0.38039566...
  const std::vector<int> a = {0, 0, 0, 0, 1, 1, 1, 1}, b = {0, 0, 0, 1, 1, 1, 1, 1};
  EXPECT_NEAR(MutualInformation(a, b), 0.3803956658485779, 1e-15);
  EXPECT_NEAR(MutualInformation(a, b), H({.5, .5}) + H({3. / 8, 5. / 8}) - H({3. / 8, 1. / 8, 4. / 8}), 1e-15);
  EXPECT_NEAR(MutualInformation(a, b), MutualInformation(b, a), 1e-15);
}

TEST(HistogramMi, MatrixAndFactorEntropies) {
  Matrix codes(8, 2), factors(8, 1);
  const double a[8] = {0, 0, 0, 0, 1, 1, 1, 1}, b[8] = {0, 0, 0, 1, 1, 1, 1, 1};
  for (int s = 0; s < 8; ++s) {
    codes(s, 0) = 10 * a[s];  // categorical path: values are relabelled, so scale is irrelevant
    codes(s, 1) = b[s] - 3;
    factors(s, 0) = a[s];
  }
  const Matrix m = MutualInformationMatrix(codes, factors, 20);
  ASSERT_EQ(m.rows(), 2);
  ASSERT_EQ(m.cols(), 1);
  EXPECT_NEAR(m(0, 0), std::log(2.0), 1e-15);
  EXPECT_NEAR(m(1, 0), 0.3803956658485779, 1e-15);
  EXPECT_NEAR(FactorEntropies(factors, 20)[0], std::log(2.0), 1e-15);
  // A continuous uniform factor in 20 equal-frequency bins has exactly ln 20 nats when N % 20 == 0.
  EXPECT_NEAR(FactorEntropies(Shared().factors, 20)[0], std::log(20.0), 1e-12);
}

TEST(CodeEntropy, HandExample) {
  Matrix z(4, 3);
  z << 0, 0, 0.00,  //
      1, 0, 0.49,   //
      0, 0, 0.51,   //
      1, 10, 1.00;
  // Two equal-width bins per unit: unit 0 -> 0 1 0 1; unit 1 -> 0 0 0 1; unit 2 -> 0 0 1 1 (the
  // maximum falls in the last bin).
  const CodeEntropyResult e = CodeEntropy(z, 2);
  EXPECT_NEAR(e.per_unit_bits[0], 1.0, 1e-15);
  EXPECT_NEAR(e.per_unit_bits[1], 0.8112781244591328, 1e-15);  // H(3/4, 1/4) in bits
  EXPECT_NEAR(e.per_unit_bits[2], 1.0, 1e-15);
  EXPECT_NEAR(e.mean_unit_bits, (2 + 0.8112781244591328) / 3, 1e-15);
  // Vectors (0,0,0) (1,0,0) (0,0,1) (1,1,1): four distinct, 2 bits = log2 N, the cap.
  EXPECT_EQ(e.distinct_codes, 4);
  EXPECT_NEAR(e.joint_bits, 2.0, 1e-15);
  EXPECT_NEAR(e.joint_cap_bits, 2.0, 1e-15);
  // Units 0 and 1 only: (0,0) (1,0) (0,0) (1,1) -> counts 2 1 1 -> 1.5 bits; a constant unit adds 0.
  Matrix z2(4, 3);
  z2 << z.leftCols(2), Matrix::Constant(4, 1, 3.0);
  const CodeEntropyResult e2 = CodeEntropy(z2, 2);
  EXPECT_EQ(e2.distinct_codes, 3);
  EXPECT_NEAR(e2.joint_bits, 1.5, 1e-15);
  EXPECT_EQ(e2.per_unit_bits[2], 0.0);
}

// ---- Modularity and MIG on hand-written MI matrices ---------------------------------------------

TEST(Modularity, HandMatrix) {
  Matrix m(4, 3);
  m << 1, 0, 0,  // one factor only: 1
      1, 1, 1,   // all equal: 1 - 2 / (2 * 1) = 0
      2, 1, 0,   // 1 - (1 + 0) / (2 * 4) = 0.875
      0, 0, 0;   // no information: 0 by convention
  const ModularityResult r = Modularity(m, {2, 2});
  EXPECT_NEAR(r.per_unit[0], 1.0, 1e-9);
  EXPECT_NEAR(r.per_unit[1], 0.0, 1e-9);
  EXPECT_NEAR(r.per_unit[2], 0.875, 1e-9);
  EXPECT_EQ(r.per_unit[3], 0.0);
  EXPECT_NEAR(r.unit_score, (1 + 0 + 0.875 + 0) / 4, 1e-9);
  // Pooled (summed) profiles: group 0 = (2, 1, 1) -> 1 - 2 / 8; group 1 = (2, 1, 0) -> 0.875.
  ASSERT_EQ(r.per_group.size(), 2);
  EXPECT_NEAR(r.per_group[0], 0.75, 1e-9);
  EXPECT_NEAR(r.per_group[1], 0.875, 1e-9);
  EXPECT_NEAR(r.group_score, 0.8125, 1e-9);
  // One group of everything = the summed profile (4, 2, 1): 1 - (4 + 1) / (2 * 16).
  EXPECT_NEAR(Modularity(m, {}).group_score, 1 - 5.0 / 32, 1e-9);
}

TEST(Modularity, OneFactorConvention) {
  Matrix m(2, 1);
  m << 0.5, 0;
  const ModularityResult r = Modularity(m, {});
  EXPECT_EQ(r.per_unit[0], 1.0);
  EXPECT_EQ(r.per_unit[1], 0.0);
  ExpectErrorHas([&] { Modularity(m, {1, 2}); }, {"sum to 3", "C = 2"});
}

TEST(Mig, HandMatrix) {
  Matrix m(3, 3);
  m << 2.0, 0.3, 5,  //
      0.5, 0.3, 1,   //
      0.1, 0.1, 2;
  Eigen::VectorXd h(3);
  h << 4, 1, 0;  // factor 2 is constant: skipped
  const MigResult r = Mig(m, h);
  EXPECT_NEAR(r.per_factor[0], (2.0 - 0.5) / 4, 1e-15);
  EXPECT_EQ(r.per_factor[1], 0.0);  // tied top two
  EXPECT_TRUE(std::isnan(r.per_factor[2]));
  EXPECT_EQ(r.skipped, (std::vector<int>{2}));
  EXPECT_NEAR(r.score, 0.1875, 1e-15);  // mean over the two scored factors
  // One unit: the runner-up is 0.
  Matrix one(1, 2);
  one << 0.6, 0.2;
  Eigen::VectorXd h1(2);
  h1 << 1.2, 0.4;
  const MigResult r1 = Mig(one, h1);
  EXPECT_NEAR(r1.per_factor[0], 0.5, 1e-15);
  EXPECT_NEAR(r1.per_factor[1], 0.5, 1e-15);
  ExpectErrorHas([&] { Mig(one, Eigen::VectorXd::Zero(2)); }, {"all 2 factors are constant"});
}

// ---- DCI formulas on hand-written importance matrices -------------------------------------------

TEST(Dci, FormulasOnHandImportances) {
  const DciScores ident = DisentanglementCompleteness(Matrix::Identity(3, 3));
  EXPECT_NEAR(ident.disentanglement, 1.0, 1e-15);
  EXPECT_NEAR(ident.completeness, 1.0, 1e-15);
  const DciScores flat = DisentanglementCompleteness(Matrix::Constant(2, 2, 0.5));
  EXPECT_NEAR(flat.disentanglement, 0.0, 1e-15);
  EXPECT_NEAR(flat.completeness, 0.0, 1e-15);

  Matrix r(2, 2);
  r << 0.75, 0.0,  //
      0.25, 1.0;
  const DciScores s = DisentanglementCompleteness(r);
  // D_0 = 1 (row (1, 0)); D_1 = 1 - H(0.2, 0.8) / ln 2; weights 0.75 / 2 and 1.25 / 2.
  const double d1 = 1 - H({0.2, 0.8}) / std::log(2.0);
  EXPECT_NEAR(d1, 0.2780719051126377, 1e-15);
  EXPECT_NEAR(s.per_unit[0], 1.0, 1e-15);
  EXPECT_NEAR(s.per_unit[1], d1, 1e-15);
  EXPECT_NEAR(s.disentanglement, (0.75 * 1 + 1.25 * d1) / 2, 1e-15);
  // C_0 = 1 - H(0.75, 0.25) / ln 2; C_1 = 1; equal weights (each column sums to 1).
  const double c0 = 1 - 0.8112781244591328;
  EXPECT_NEAR(s.per_factor[0], c0, 1e-15);
  EXPECT_NEAR(s.per_factor[1], 1.0, 1e-15);
  EXPECT_NEAR(s.completeness, (c0 + 1) / 2, 1e-15);

  // Conventions: K = 1 gives D = 0; one unit gives C = 1; a zero column has weight 0.
  EXPECT_EQ(DisentanglementCompleteness(Matrix::Constant(3, 1, 1.0 / 3)).disentanglement, 0.0);
  Matrix one_unit(1, 2);
  one_unit << 1, 1;
  EXPECT_EQ(DisentanglementCompleteness(one_unit).completeness, 1.0);
  Matrix with_zero(2, 2);
  with_zero << 1, 0,  //
      0, 0;
  const DciScores z = DisentanglementCompleteness(with_zero);
  EXPECT_NEAR(z.disentanglement, 1.0, 1e-15);
  EXPECT_NEAR(z.completeness, 1.0, 1e-15);
  EXPECT_EQ(z.per_factor[1], 0.0);
}

TEST(Dci, GroupLevelPoolsImportanceRows) {
  Matrix r(4, 2);
  r << 0.4, 0.0,  //
      0.1, 0.0,   //
      0.0, 0.5,   //
      0.5, 0.5;
  // Groups {0,1} and {2,3}: pooled rows (0.5, 0) -> D = 1 and (0.5, 1) -> 1 - H(1/3, 2/3) / ln 2,
  // weighted 0.5 / 2 and 1.5 / 2.
  const DciScores g = DisentanglementCompleteness(PoolRows(r, {2, 2}));
  const double d1 = 1 - H({1. / 3, 2. / 3}) / std::log(2.0);
  EXPECT_NEAR(g.per_unit[0], 1.0, 1e-15);
  EXPECT_NEAR(g.per_unit[1], d1, 1e-15);
  EXPECT_NEAR(g.disentanglement, 0.25 + 0.75 * d1, 1e-15);
}

// ---- the three Appendix A metrics end to end on synthetic codes ---------------------------------

// A rotation of 4 factors with every |Q_ik| = 1/2 (normalised Hadamard): each unit carries every
// factor equally, the most entangled rotation there is.
Matrix DenseRotationCode(const Matrix& factors4) {
  Matrix q(4, 4);
  q << 1, 1, 1, 1,   //
      1, -1, 1, -1,  //
      1, 1, -1, -1,  //
      1, -1, -1, 1;
  return (factors4.rowwise() - factors4.colwise().mean()) * (q / 2).transpose();
}

// Disentangled code, noise sigma = 0.01 against bins 0.05 wide: the matching MI is ~2.47 of
// ln 20 = 3.0 nats (some samples leave their factor's bin) and the off-factor MI is the plug-in
// bias ~(20 - 1)^2 / (2 N) = 0.09 nats (measured 0.08-0.10). So Mod_i ~ 1 - 4 (0.09)^2 /
// (4 (2.47)^2) ~ 0.9987 and MIG ~ (2.47 - 0.10) / 3.0 ~ 0.79. A generic random rotation keeps
// MIG low (several units share each factor) but NOT Modularity: it squares MI, so a unit whose
// largest loading dominates still scores ~0.9 (measured 0.91); the dense rotation and the
// "two factors per unit" code are the Modularity checks.
TEST(LabelFree, DisentangledVersusEntangledCodes) {
  const Synthetic& s = Shared();
  const Eigen::VectorXd h = FactorEntropies(s.factors, 20);
  const Matrix m_dis = MutualInformationMatrix(s.disentangled, s.factors, 20);
  const Matrix m_rot = MutualInformationMatrix(s.rotated, s.factors, 20);
  const ModularityResult mod_dis = Modularity(m_dis, {}), mod_rot = Modularity(m_rot, {});
  const MigResult mig_dis = Mig(m_dis, h), mig_rot = Mig(m_rot, h);
  std::printf("disentangled: Modularity %.4f MIG %.4f; random rotation: Modularity %.4f MIG %.4f\n", mod_dis.unit_score,
              mig_dis.score, mod_rot.unit_score, mig_rot.score);
  EXPECT_GT(mod_dis.unit_score, 0.99);
  EXPECT_GT(mig_dis.score, 0.75);
  EXPECT_LT(mig_rot.score, 0.3);
  for (int k = 0; k < 5; ++k) {  // the matching unit is the top one for every factor
    Eigen::Index top = 0;
    m_dis.col(k).maxCoeff(&top);
    EXPECT_EQ(top, k);
  }

  // Dense rotation: all MI ~equal, so Mod ~0 (+ plug-in noise) and MIG ~0.
  const Matrix f4 = s.factors.leftCols(4);
  const Matrix m_dense = MutualInformationMatrix(DenseRotationCode(f4), f4, 20);
  const double mod_dense = Modularity(m_dense, {}).unit_score;
  const double mig_dense = Mig(m_dense, FactorEntropies(f4, 20)).score;
  // Unit i = f_i + f_(i+1): two equal MI values m per profile, so Mod_i = 1 - m^2 / (4 m^2) = 0.75
  // less the bias terms (measured 0.73); each factor is shared by two units, so MIG ~0.
  Matrix pairs(s.factors.rows(), 5);
  for (int i = 0; i < 5; ++i) pairs.col(i) = s.factors.col(i) + s.factors.col((i + 1) % 5);
  const Matrix m_pairs = MutualInformationMatrix(pairs, s.factors, 20);
  const double mod_pairs = Modularity(m_pairs, {}).unit_score;
  const double mig_pairs = Mig(m_pairs, h).score;
  std::printf("dense rotation: Modularity %.4f MIG %.4f; two factors per unit: Modularity %.4f MIG %.4f\n", mod_dense,
              mig_dense, mod_pairs, mig_pairs);
  EXPECT_LT(mod_dense, 0.3);
  EXPECT_LT(mig_dense, 0.05);
  EXPECT_NEAR(mod_pairs, 0.75, 0.05);
  EXPECT_LT(mig_pairs, 0.05);
}

// threads = 1 in the tests: on a shared 2-core machine XGBoost's OpenMP team is 5-20x slower.
TEST(Dci, BoostedTreesOnDisentangledAndEntangledCodes) {
  const Synthetic& s = Shared();
  DciOptions o;  // 500 trees, depth 6, 80/20, as Appendix A
  o.seed = 3;
  o.threads = 1;
  const auto t0 = std::chrono::steady_clock::now();
  const DciResult dis = Dci(s.disentangled, s.factors, {3, 2}, o);
  const DciResult rot = Dci(s.rotated, s.factors, {}, o);
  const Matrix f4 = s.factors.leftCols(4);
  const DciResult dense = Dci(DenseRotationCode(f4), f4, {}, o);
  std::printf(
      "DCI disentangled: D %.4f C %.4f R2 %.4f; random rotation: D %.4f C %.4f R2 %.4f; dense rotation: "
      "D %.4f C %.4f R2 %.4f (%.1f s)\n",
      dis.disentanglement, dis.completeness, dis.informativeness_r2, rot.disentanglement, rot.completeness,
      rot.informativeness_r2, dense.disentanglement, dense.completeness, dense.informativeness_r2,
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  EXPECT_GT(dis.disentanglement, 0.9);
  EXPECT_GT(dis.completeness, 0.9);
  EXPECT_GT(dis.informativeness_r2, 0.99);
  EXPECT_LT(dis.informativeness_nmse, 0.01);
  for (int k = 0; k < 5; ++k) {
    EXPECT_NEAR(dis.importance.col(k).sum(), 1.0, 1e-12);
    EXPECT_GT(dis.importance(k, k), 0.9) << "factor " << k;
    EXPECT_NEAR(dis.per_factor_nmse[k], 1 - dis.per_factor_r2[k], 1e-12);
  }
  EXPECT_TRUE(dis.factors_without_splits.empty());
  // Groups {0,1,2} and {3,4} of a diagonal R pool to rows (1,1,1,0,0) and (0,0,0,1,1):
  // D_g = 1 - ln 3 / ln 5 and 1 - ln 2 / ln 5, weighted 3/5 and 2/5, = 0.4182.
  const double want_group = 0.6 * (1 - std::log(3.0) / std::log(5.0)) + 0.4 * (1 - std::log(2.0) / std::log(5.0));
  EXPECT_NEAR(dis.group_disentanglement, want_group, 0.03);
  ASSERT_EQ(dis.per_group_d.size(), 2);
  // A generic random rotation of 5 factors leaves each unit dominated by one or two factors (the
  // squared entries of a random unit vector in 5-D have entropy ~1.07 of ln 5 = 1.61 nats, so
  // D ~ 0.34 even for importances proportional to Q^2, and greedy trees sharpen it: measured
  // 0.49). The dense rotation spreads every unit evenly: D ~ 0.
  EXPECT_LT(rot.disentanglement, dis.disentanglement - 0.3);
  EXPECT_LT(dense.disentanglement, 0.3);
  EXPECT_LT(dense.completeness, 0.3);
  EXPECT_GT(dense.informativeness_r2, 0.9);  // still informative: just not disentangled
}

TEST(Dci, IndependentCodeAndConstantFactor) {
  const int n = 1500;
  Matrix factors(n, 3);
  factors << Uniform(n, 2, 11), Matrix::Constant(n, 1, 0.25);  // factor 2 constant: no splits
  const Matrix code = Gaussian(n, 4, 12);
  DciOptions o;
  o.trees = 200;
  o.threads = 1;
  const DciResult r = Dci(code, factors, {}, o);
  std::printf("DCI independent code: R2 %.4f NMSE %.4f\n", r.informativeness_r2, r.informativeness_nmse);
  EXPECT_LT(r.informativeness_r2, 0.05);
  EXPECT_GT(r.informativeness_nmse, 0.95);
  EXPECT_EQ(r.factors_without_splits, (std::vector<int>{2}));
  EXPECT_EQ(r.importance.col(2).sum(), 0.0);
  EXPECT_TRUE(std::isnan(r.per_factor_r2[2]));  // zero test variance: excluded from the mean
  EXPECT_NEAR(r.informativeness_r2, (r.per_factor_r2[0] + r.per_factor_r2[1]) / 2, 1e-12);
}

// ---- KSG ----------------------------------------------------------------------------------------

TEST(Ksg, Digamma) {
  const double euler = 0.57721566490153286061;
  EXPECT_NEAR(Digamma(1), -euler, 1e-14);
  EXPECT_NEAR(Digamma(0.5), -euler - 2 * std::log(2.0), 1e-14);
  EXPECT_NEAR(Digamma(0.25), -euler - M_PI / 2 - 3 * std::log(2.0), 1e-13);
  EXPECT_NEAR(Digamma(10), 2.251752589066721, 1e-14);
  // psi(n) = -gamma + sum_{j < n} 1 / j, across the recurrence / series switch and far beyond it.
  double harmonic = 0;
  for (int n = 1; n <= 5000; ++n) {
    if (n == 2 || n == 9 || n == 10 || n == 11 || n == 100 || n == 5000) {
      EXPECT_NEAR(Digamma(n), -euler + harmonic, 1e-13) << "n = " << n;
    }
    harmonic += 1.0 / n;
  }
}

// Algorithm 1 by hand, k = 1, x = (0, 1, 3, 6), y = (0, 2, 3, 7). Joint max-norm distances:
// d01 = 2, d02 = 3, d03 = 7, d12 = 2, d13 = 5, d23 = 4, so eps = (2, 2, 2, 4). Strictly inside
// eps_i: n_x = (1, 1, 0, 1), n_y = (0, 1, 1, 0) (the tied y-distance 2 of points 0 and 1 is not
// counted). I = psi(1) + psi(4) - (5 psi(2) + 3 psi(1)) / 4 = 11/6 - 5/4 = 7/12 nats.
TEST(Ksg, HandExampleAlgorithm1) {
  Matrix x(4, 1), y(4, 1);
  x << 0, 1, 3, 6;
  y << 0, 2, 3, 7;
  const double want = 7.0 / 12 / std::log(2.0);
  EXPECT_NEAR(KsgMutualInformation(x, y, 1, KsgSearch::kKdTree), want, 1e-12);
  EXPECT_NEAR(KsgMutualInformation(x, y, 1, KsgSearch::kBruteForce), want, 1e-12);
  ExpectErrorHas([&] { KsgMutualInformation(x, y, 4); }, {"k = 4", "more than k samples"});
}

// z and a with `dims` independent pairs of correlation rho (analytic MI = -dims/2 log2(1 - rho^2)).
void CorrelatedPairs(int n, int dims, double rho, uint64_t seed, Matrix* z, Matrix* a) {
  const Matrix u = Gaussian(n, dims, seed), v = Gaussian(n, dims, seed + 1);
  *z = u;
  *a = rho * u + std::sqrt(1 - rho * rho) * v;
}

TEST(Ksg, IndependentGaussiansGiveNearZero) {
  const Matrix z = Gaussian(4000, 3, 21), a = Gaussian(4000, 3, 22);
  const double mi = Ksg(z, a).mi_bits;
  std::printf("KSG independent: %.4f bits\n", mi);
  EXPECT_LT(std::fabs(mi), 0.05);
}

// KSG is nearly unbiased for a bivariate Gaussian (Kraskov et al. Fig. 3: errors of ~0.01 nats at
// N = 5000), so each pair alone must land within 5%. Jointly, three pairs put the estimate in a
// 6-D space where KSG is known to underestimate strong dependence: measured 0.85 / 0.92-0.94 /
// 0.975 of the analytic value at N = 1000 / 5000 / 20000 (converging), hence 10% for the joint value.
TEST(Ksg, CorrelatedGaussiansMatchAnalytic) {
  Matrix z, a;
  CorrelatedPairs(5000, 3, 0.9, 31, &z, &a);
  const double per_pair = -0.5 * std::log2(1 - 0.81);  // 1.1980 bits
  for (int d = 0; d < 3; ++d) {
    const double mi = Ksg(z.col(d), a.col(d)).mi_bits;
    std::printf("KSG rho = 0.9, pair %d: %.4f bits, analytic %.4f\n", d, mi, per_pair);
    EXPECT_NEAR(mi, per_pair, 0.05 * per_pair) << "pair " << d;
  }
  const KsgResult r = Ksg(z, a);
  std::printf("KSG rho = 0.9 x 3 jointly: %.4f bits, analytic %.4f\n", r.mi_bits, 3 * per_pair);
  EXPECT_FALSE(r.inputs.projected);  // C = 3 <= 256
  EXPECT_EQ(r.inputs.projection.size(), 0);
  EXPECT_NEAR(r.mi_bits, 3 * per_pair, 0.10 * 3 * per_pair);
}

TEST(Ksg, KdTreeEqualsBruteForce) {
  // Low-dimensional (where k-d trees are used) and a wider x, each with both searches.
  for (int dx : {2, 20}) {
    Matrix z, a;
    CorrelatedPairs(1500, 2, 0.6, 41 + uint64_t(dx), &z, &a);
    Matrix wide = Gaussian(1500, dx, 43);
    wide.leftCols(2) = z;
    const KsgInputs in = KsgPrepare(wide, a);
    const double kd = KsgMutualInformation(in.z, in.a, 5, KsgSearch::kKdTree);
    const double brute = KsgMutualInformation(in.z, in.a, 5, KsgSearch::kBruteForce);
    std::printf("KSG dx = %d: k-d tree %.12f, brute force %.12f, difference %.3g\n", dx, kd, brute, kd - brute);
    EXPECT_EQ(kd, brute) << "dx = " << dx;
  }
  // Duplicated rows: eps_i = 0 for the copies; both searches must still agree.
  Matrix z = Gaussian(200, 2, 45), a = Gaussian(200, 2, 46);
  z.bottomRows(50) = z.topRows(50);
  a.bottomRows(50) = a.topRows(50);
  EXPECT_EQ(KsgMutualInformation(z, a, 5, KsgSearch::kKdTree), KsgMutualInformation(z, a, 5, KsgSearch::kBruteForce));
}

// The 3-D x embedded linearly in an 8-unit code (plus 1e-3 noise). D = 256 >= 8: no projection,
// and the estimate is the 3-D one (measured 0.94 of analytic over 3 seeds). D = 6 < 8: projected;
// an injective map of the 3-D signal, but the re-standardised 6 columns are strongly correlated,
// which costs KSG a few more percent (measured 0.89-0.94 over 3 seeds), hence 15%.
TEST(Ksg, ProjectionSkippedOrApplied) {
  Matrix x, a;
  CorrelatedPairs(5000, 3, 0.8, 51, &x, &a);
  const double analytic = -1.5 * std::log2(1 - 0.64);  // 2.2109 bits
  const Matrix z = x * Gaussian(3, 8, 52) + 1e-3 * Gaussian(5000, 8, 53);
  KsgOptions skip;
  KsgOptions project;
  project.projection_dim = 6;
  project.seed = 9;
  const KsgResult rs = Ksg(z, a, skip), rp = Ksg(z, a, project);
  std::printf("KSG embedded code: unprojected %.4f, projected to 6 %.4f, analytic %.4f bits\n", rs.mi_bits, rp.mi_bits,
              analytic);
  EXPECT_FALSE(rs.inputs.projected);
  EXPECT_EQ(rs.inputs.projection.size(), 0);
  EXPECT_TRUE(rp.inputs.projected);
  ASSERT_EQ(rp.inputs.projection.rows(), 8);
  ASSERT_EQ(rp.inputs.projection.cols(), 6);
  ASSERT_EQ(rp.inputs.z.cols(), 6);
  EXPECT_NEAR(rs.mi_bits, analytic, 0.10 * analytic);
  EXPECT_NEAR(rp.mi_bits, analytic, 0.15 * analytic);
  // The estimator sees standardised a and re-standardised projected z.
  for (int c = 0; c < 6; ++c) {
    EXPECT_NEAR(rp.inputs.z.col(c).mean(), 0, 1e-12);
    EXPECT_NEAR(rp.inputs.z.col(c).squaredNorm() / 5000, 1, 1e-12);
  }
  EXPECT_NEAR(rp.inputs.a.col(0).squaredNorm() / 5000, 1, 1e-12);
  // Same seed, same W; another seed, another W.
  EXPECT_EQ(KsgPrepare(z, a, project).projection, rp.inputs.projection);
  project.seed = 10;
  EXPECT_NE(KsgPrepare(z, a, project).projection, rp.inputs.projection);
  // W_ij ~ N(0, 1/D): the scale on a large draw (262144 entries: 1% relative is ~3.6 sigma).
  KsgOptions big;
  const Matrix w = KsgPrepare(Gaussian(10, 1024, 54), Gaussian(10, 1, 55), big).projection;
  ASSERT_EQ(w.cols(), 256);
  EXPECT_NEAR(w.squaredNorm() / double(w.size()), 1.0 / 256, 0.01 / 256);
  EXPECT_NEAR(w.mean(), 0, 0.01 / 16);
}

// Appendix B's setting: N = 5000, a 256-unit code, 7-D actions. The 7-D signal x (rho = 0.5 with
// a) is spread over all 256 units plus noise, so the estimate is a (loose) lower bound.
TEST(Ksg, PaperSizeRunsFast) {
  Matrix x, a;
  CorrelatedPairs(5000, 7, 0.5, 61, &x, &a);
  const Matrix z = x * Gaussian(7, 256, 62) + 0.1 * Gaussian(5000, 256, 63);
  const auto t0 = std::chrono::steady_clock::now();
  const KsgResult r = Ksg(z, a);
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const double analytic = -3.5 * std::log2(0.75);
  std::printf("KSG N = 5000, C = 256, A = 7: %.4f bits (analytic %.4f) in %.2f s\n", r.mi_bits, analytic, secs);
  EXPECT_FALSE(r.inputs.projected);
  EXPECT_LT(secs, 120.0);  // a guard against a hang, not a benchmark: about 8 s here, beside other tests
  EXPECT_GT(r.mi_bits, 0.3 * analytic);
  EXPECT_LT(r.mi_bits, 1.05 * analytic);
}

// ---- linear probe -------------------------------------------------------------------------------

TEST(LinearProbe, LinearCodeAndIndependentCode) {
  const int n = 2000, n_train = 1600;
  const Matrix a = Gaussian(n, 7, 71);
  const Matrix z_lin = a * Gaussian(7, 20, 72) + 0.01 * Gaussian(n, 20, 73);
  const Matrix z_ind = Gaussian(n, 20, 74);
  const Matrix a_tr = a.topRows(n_train), a_te = a.bottomRows(n - n_train);
  const LinearProbe lin = LinearProbe::Fit(z_lin.topRows(n_train), a_tr, 128);
  const LinearProbe ind = LinearProbe::Fit(z_ind.topRows(n_train), a_tr, 128);
  const double nmse_lin = Nmse(lin, z_lin.bottomRows(n - n_train), a_te);
  const double nmse_ind = Nmse(ind, z_ind.bottomRows(n - n_train), a_te);
  std::printf("probe NMSE: linear code %.5f, independent code %.4f\n", nmse_lin, nmse_ind);
  EXPECT_LT(nmse_lin, 0.01);
  EXPECT_NEAR(nmse_ind, 1.0, 0.05);  // ~1 + 21 / 1600 from fitting noise
  EXPECT_EQ(lin.num_components(), 20);
  // The same probe scores a second ("OOD") dataset: same map, new samples.
  const Matrix a2 = Gaussian(500, 7, 75);
  EXPECT_LT(Nmse(lin, a2 * Gaussian(7, 20, 72) + 0.01 * Gaussian(500, 20, 76), a2), 0.01);
  // A probe that predicts this split's mean everywhere has NMSE exactly 1 (the convention).
  LinearProbe mean_only = ind;
  mean_only.weight.setZero();
  mean_only.bias = a_te.colwise().mean();
  EXPECT_NEAR(Nmse(mean_only, z_ind.bottomRows(n - n_train), a_te), 1.0, 1e-12);
  ExpectErrorHas([&] { Nmse(lin, Gaussian(10, 19, 1), Gaussian(10, 7, 2)); }, {"20 units", "19"});
}

// Appendix B's 128 components when the train split has at least 4 x 128 pairs; else a quarter of
// the train pairs (issue 9: fewer samples per coefficient made the held-out NMSE amplify rounding).
TEST(LinearProbe, PcaKeepsMinOf128CodeWidthAndAQuarterOfTheTrainPairs) {
  const Matrix a = Gaussian(600, 2, 81);
  EXPECT_EQ(LinearProbe::Fit(Gaussian(600, 200, 82), a, 128).num_components(), 128);
  EXPECT_EQ(LinearProbe::Fit(Gaussian(512, 200, 82), a.topRows(512), 128).num_components(), 128);
  EXPECT_EQ(LinearProbe::Fit(Gaussian(511, 200, 82), a.topRows(511), 128).num_components(), 127);
  EXPECT_EQ(LinearProbe::Fit(Gaussian(300, 200, 82), a.topRows(300), 128).num_components(), 75);
  EXPECT_EQ(LinearProbe::Fit(Gaussian(300, 20, 83), a.topRows(300), 128).num_components(), 20);
  EXPECT_EQ(LinearProbe::Fit(Gaussian(10, 50, 84), a.topRows(10), 128).num_components(), 2);
  EXPECT_EQ(LinearProbe::Fit(Gaussian(3, 50, 84), a.topRows(3), 128).num_components(), 1);
  // Components are orthonormal and ordered by decreasing train variance.
  Matrix z = Gaussian(300, 5, 85);
  z.col(3) *= 10;
  z.col(1) *= 3;
  const LinearProbe p = LinearProbe::Fit(z, a.topRows(300), 128);
  EXPECT_LT((p.components.transpose() * p.components - Matrix::Identity(5, 5)).norm(), 1e-10);
  EXPECT_GT(std::fabs(p.components(3, 0)), 0.99);
  EXPECT_GT(std::fabs(p.components(1, 1)), 0.99);
}

// ---- MPI slices -----------------------------------------------------------------------------------

// Issue 9: ranks take whole batches, so batch k holds items [k b, min(n, (k + 1) b)) on any number
// of ranks and computes the bits one process computes.
TEST(Ranks, BatchSliceCutsAtBatchBoundaries) {
  auto slice = [](int rank, int size, int64_t n, int64_t batch) {
    Ranks r;
    r.rank = rank, r.size = size;
    return r.BatchSlice(n, batch);
  };
  using P = std::pair<int64_t, int64_t>;
  EXPECT_EQ(slice(0, 1, 136, 32), (P{0, 136}));
  EXPECT_EQ(slice(0, 2, 136, 32), (P{0, 64}));  // 5 batches: 2 and 3 (not 68 and 68)
  EXPECT_EQ(slice(1, 2, 136, 32), (P{64, 136}));
  EXPECT_EQ(slice(0, 3, 20, 7), (P{0, 7}));
  EXPECT_EQ(slice(1, 3, 20, 7), (P{7, 14}));
  EXPECT_EQ(slice(2, 3, 20, 7), (P{14, 20}));
  EXPECT_EQ(slice(0, 2, 16, 32), (P{0, 0}));  // one batch: one rank has it whole
  EXPECT_EQ(slice(1, 2, 16, 32), (P{0, 16}));
  EXPECT_EQ(slice(1, 4, 0, 8), (P{0, 0}));
}

// ---- reading inputs -----------------------------------------------------------------------------

TEST(CodesIo, NpyRoundTripAndOneDimensional) {
  Matrix m(3, 2);
  m << 1, 2.5, -3, 4, 5, 6.25;
  WriteMatrixNpy(Tmp("m.npy"), m);
  EXPECT_EQ(ReadMatrix(Tmp("m.npy"), "", "codes"), m);  // all exactly representable in float32
  const float v[3] = {1, 2, 3};
  WriteNpy(Tmp("v.npy"), {3}, v);
  const Matrix col = ReadMatrix(Tmp("v.npy"), "", "actions");
  EXPECT_EQ(col.rows(), 3);
  EXPECT_EQ(col.cols(), 1);
  EXPECT_EQ(col(2, 0), 3);
  const float bad[4] = {1, 2, std::nanf(""), 4};
  WriteNpy(Tmp("nan.npy"), {2, 2}, bad);
  ExpectErrorHas([&] { ReadMatrix(Tmp("nan.npy"), "", "codes"); }, {"codes", "nan.npy", "row 1, column 0"});
  ExpectErrorHas([&] { ReadMatrix(Tmp("m.npy"), "z", "codes"); }, {"m.npy", "dataset key 'z'"});
}

TEST(CodesIo, CsvRoundTripAndErrors) {
  WriteText(Tmp("m.csv"), "1, 2.5,3\r\n-4,5e-1,6\n\n");
  Matrix want(2, 3);
  want << 1, 2.5, 3, -4, 0.5, 6;
  EXPECT_EQ(ReadMatrix(Tmp("m.csv"), "", "codes"), want);
  WriteText(Tmp("ragged.csv"), "1,2\n3,4\n5\n");
  ExpectErrorHas([&] { ReadMatrix(Tmp("ragged.csv"), "", "codes"); },
                 {"ragged.csv", "line 3 has 1 columns", "line 1 has 2"});
  WriteText(Tmp("cell.csv"), "1,2\n3,x4\n");
  ExpectErrorHas([&] { ReadMatrix(Tmp("cell.csv"), "", "factors"); }, {"factors", "line 2, column 2", "'x4'"});
  WriteText(Tmp("empty_cell.csv"), "1,,2\n");
  ExpectErrorHas([&] { ReadMatrix(Tmp("empty_cell.csv"), "", "codes"); }, {"line 1, column 2"});
  WriteText(Tmp("nan.csv"), "1,2\nnan,4\n");
  ExpectErrorHas([&] { ReadMatrix(Tmp("nan.csv"), "", "codes"); }, {"nan.csv", "line 2, column 1", "finite"});
  WriteText(Tmp("none.csv"), "\n\n");
  ExpectErrorHas([&] { ReadMatrix(Tmp("none.csv"), "", "codes"); }, {"no rows"});
  ExpectErrorHas([&] { ReadMatrix(Tmp("missing.csv"), "", "codes"); }, {"missing.csv", "no such file"});
}

void WriteH5(const std::string& path, const std::function<void(hid_t)>& fill) {
  h5::Quiet();
  h5::Handle f(H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT));
  ASSERT_TRUE(f.valid());
  fill(f.get());
}

TEST(CodesIo, Hdf5KeysAndErrors) {
  const double codes[6] = {1, 2, 3, 4, 5, 6};
  const float actions[4] = {0.5f, 1.5f, 2.5f, 3.5f};
  const int32_t ids[3] = {7, 8, 9};
  WriteH5(Tmp("two.h5"), [&](hid_t f) {
    h5::WriteDataset(f, "codes", H5T_NATIVE_DOUBLE, {3, 2}, codes, {}, 0, "test");
    h5::WriteDataset(f, "actions", H5T_NATIVE_FLOAT, {2, 2}, actions, {}, 0, "test");
    h5::Handle g(H5Gcreate2(f, "meta", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT));
    h5::WriteDataset(g.get(), "ids", H5T_NATIVE_INT32, {3}, ids, {}, 0, "test");
  });
  const Matrix c = ReadMatrix(Tmp("two.h5"), "codes", "codes");
  ASSERT_EQ(c.rows(), 3);
  ASSERT_EQ(c.cols(), 2);
  EXPECT_EQ(c(2, 1), 6);
  EXPECT_EQ(c(1, 0), 3);
  EXPECT_EQ(ReadMatrix(Tmp("two.h5"), "/actions", "actions")(1, 1), 3.5);
  const Matrix ids_m = ReadMatrix(Tmp("two.h5"), "meta/ids", "ids");  // integer, 1-D -> [3, 1]
  EXPECT_EQ(ids_m.cols(), 1);
  EXPECT_EQ(ids_m(2, 0), 9);
  ExpectErrorHas([&] { ReadMatrix(Tmp("two.h5"), "z", "codes"); },
                 {"codes", "two.h5", "no dataset 'z'", "actions [2, 2]", "codes [3, 2]", "meta/ids [3]"});
  ExpectErrorHas([&] { ReadMatrix(Tmp("two.h5"), "", "codes"); }, {"2 2-D datasets", "actions [2, 2]", "codes [3, 2]"});

  WriteH5(Tmp("one.hdf5"), [&](hid_t f) {
    h5::WriteDataset(f, "z", H5T_NATIVE_DOUBLE, {2, 3}, codes, {}, 0, "test");
    h5::WriteDataset(f, "n", H5T_NATIVE_INT32, {3}, ids, {}, 0, "test");  // 1-D: not a candidate
  });
  EXPECT_EQ(ReadMatrix(Tmp("one.hdf5"), "", "codes")(1, 2), 6);

  const double with_inf[4] = {1, 2, 3, INFINITY};
  WriteH5(Tmp("inf.h5"), [&](hid_t f) {
    h5::WriteDataset(f, "z", H5T_NATIVE_DOUBLE, {2, 2}, with_inf, {}, 0, "t");
  });
  ExpectErrorHas([&] { ReadMatrix(Tmp("inf.h5"), "z", "codes"); }, {"dataset 'z'", "row 1, column 1", "inf"});
  WriteText(Tmp("not.h5"), "plain text");
  ExpectErrorHas([&] { ReadMatrix(Tmp("not.h5"), "z", "codes"); }, {"not.h5", "cannot open as an HDF5 file"});
}

TEST(CodesIo, ParseGroups) {
  EXPECT_EQ(ParseGroups("32,32,32,32", 128), (std::vector<int>{32, 32, 32, 32}));
  EXPECT_EQ(ParseGroups(" 64 , 64 ", 128), (std::vector<int>{64, 64}));
  EXPECT_EQ(ParseGroups("", 96), (std::vector<int>{96}));
  ExpectErrorHas([] { ParseGroups("32,32", 128); }, {"'32,32'", "sum to 64", "C = 128"});
  ExpectErrorHas([] { ParseGroups("32,x", 64); }, {"group 1", "'x'", "positive integer"});
  ExpectErrorHas([] { ParseGroups("0,64", 64); }, {"group 0", "'0'"});
  ExpectErrorHas([] { ParseGroups("32,,32", 64); }, {"group 1", "''"});
}

}  // namespace
}  // namespace gdlam::eval
