// The trainable estimators of eval/ on data with known answers: MINE and Barber-Agakov
// (Appendix B) on independent and on correlated Gaussian pairs with analytic MI, the shuffled-
// pairing control, Cross-R^2 (Appendix H (2)) on redundant and on independent groups, the clip at
// 0, determinism, and the user errors. Small widths and steps, one thread.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <random>

#include "common/error.h"        // UserError
#include "eval/barber_agakov.h"  // BarberAgakov, BarberAgakovShuffled
#include "eval/cross_r2.h"       // CrossR2, MeanUnitR2, CrossR2FromGroups
#include "eval/mine.h"           // Mine, MineShuffled

#include <torch/torch.h>  // torch::set_num_threads

namespace gdlam::eval {
namespace {

// One intra-op thread: the machine is shared, and the timings below are per thread.
class OneThread : public ::testing::Environment {
 public:
  void SetUp() override { torch::set_num_threads(1); }
};
const auto* const kOneThread = ::testing::AddGlobalTestEnvironment(new OneThread);

constexpr double kTrain = 0.6, kVal = 0.2;  // EvalConfig's MI splits (Appendix B)

Matrix Gaussian(int n, int d, std::mt19937_64& rng) {
  std::normal_distribution<double> g;
  Matrix m(n, d);
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < d; ++j) m(i, j) = g(rng);
  return m;
}

// a_k = rho z_k + sqrt(1 - rho^2) e_k for k < da; z's other dimensions are noise. Each pair
// (z_k, a_k) is a bivariate Gaussian with correlation rho, independent of the rest, so
// I(Z;A) = -(da / 2) log2(1 - rho^2) bits.
struct Pairs {
  Matrix z, a;
  double mi_bits;
};
Pairs Correlated(int n, int dz, int da, double rho, uint64_t seed) {
  std::mt19937_64 rng(seed);
  Pairs p{Gaussian(n, dz, rng), Gaussian(n, da, rng), -0.5 * da * std::log2(1 - rho * rho)};
  p.a = rho * p.z.leftCols(da) + std::sqrt(1 - rho * rho) * p.a;
  return p;
}

// Small critic / decoder so each fit takes seconds; a faster rate than the paper's 1e-4 / 5e-5
// makes up for the fewer steps.
pb::NeuralMiConfig SmallMi() {
  pb::NeuralMiConfig c;
  c.set_hidden(64), c.set_depth(3), c.set_batch_size(256), c.set_lr(1e-3), c.set_steps(1500);
  c.set_eval_every(100), c.set_patience(5), c.set_permutations(4);
  return c;
}

// Thresholds, from theory and from a sweep of 6 data/estimator seeds at these settings (4000
// pairs: 2400 train, 800 validation, 800 test). The test-split mean of a log-ratio has a
// standard error of about 0.05 bits here.
// - Independent or shuffled pairs: the true MI is 0; observed |I| <= 0.017 bits; bound 0.05.
// - Correlated pairs, I = 1.474 bits. BA: a Gaussian decoder with linear-capable mean and a global
//   scale contains the true conditional, and q(a) is the true marginal's family, so BA is exact
//   up to sampling and fitting error: observed 1.339-1.493 (-9%..+1%); band +-15%. MINE: the
//   DV bound is tight only at the optimal critic and its log-partition is estimated from finite
//   samples, so it sits below: observed 1.341-1.471 (91%..100%); floor 75%, ceiling 110% (the
//   bound is a lower bound, plus 2 standard errors of test noise).

pb::CrossR2Config SmallCross() {
  pb::CrossR2Config c;
  c.set_hidden(32), c.set_steps(600), c.set_eval_every(50);
  return c;
}

TEST(Mine, IndependentPairsGiveNearZero) {
  std::mt19937_64 rng(1);
  const Matrix z = Gaussian(4000, 4, rng), a = Gaussian(4000, 2, rng);
  const auto r = Mine(z, a, SmallMi(), kTrain, kVal, 7);
  std::printf("MINE independent: %.4f bits (val %.4f, %d steps, %.1f s)\n", r.value, r.best_val, r.steps, r.seconds);
  EXPECT_LT(std::abs(r.value), 0.05);
}

TEST(Mine, CorrelatedGaussianIsALowerBoundCloseToTheTruth) {
  const auto p = Correlated(4000, 4, 2, 0.8, 2);
  const auto r = Mine(p.z, p.a, SmallMi(), kTrain, kVal, 7);
  std::printf("MINE correlated: %.4f bits of %.4f (val %.4f, %d steps, %.1f s)\n", r.value, p.mi_bits, r.best_val,
              r.steps, r.seconds);
  EXPECT_GT(r.value, 0.75 * p.mi_bits);
  EXPECT_LT(r.value, 1.1 * p.mi_bits);
}

TEST(Mine, ShuffledPairingCollapses) {
  const auto p = Correlated(4000, 4, 2, 0.8, 2);
  const auto r = MineShuffled(p.z, p.a, SmallMi(), kTrain, kVal, 7);
  std::printf("MINE shuffled: %.4f bits\n", r.value);
  EXPECT_LT(std::abs(r.value), 0.05);
}

TEST(BarberAgakov, IndependentPairsGiveNearZero) {
  std::mt19937_64 rng(1);
  const Matrix z = Gaussian(4000, 4, rng), a = Gaussian(4000, 2, rng);
  const auto r = BarberAgakov(z, a, SmallMi(), kTrain, kVal, 7);
  std::printf("BA independent: %.4f bits (val %.4f, %d steps, %.1f s)\n", r.value, r.best_val, r.steps, r.seconds);
  EXPECT_LT(std::abs(r.value), 0.05);
}

TEST(BarberAgakov, CorrelatedGaussianIsNearlyExact) {
  const auto p = Correlated(4000, 4, 2, 0.8, 2);
  const auto r = BarberAgakov(p.z, p.a, SmallMi(), kTrain, kVal, 7);
  std::printf("BA correlated: %.4f bits of %.4f (val %.4f, %d steps, %.1f s)\n", r.value, p.mi_bits, r.best_val,
              r.steps, r.seconds);
  EXPECT_NEAR(r.value, p.mi_bits, 0.15 * p.mi_bits);
}

TEST(BarberAgakov, ShuffledPairingCollapses) {
  const auto p = Correlated(4000, 4, 2, 0.8, 2);
  const auto r = BarberAgakovShuffled(p.z, p.a, SmallMi(), kTrain, kVal, 7);
  std::printf("BA shuffled: %.4f bits\n", r.value);
  EXPECT_LT(std::abs(r.value), 0.05);
}

// Three groups of 2 units: g1 = x, g2 = a rotation of x, g3 = another invertible mix; each is a linear
// function of any other, so every regressor can recover its group almost exactly.
TEST(CrossR2, RedundantGroupsGiveNearOne) {
  std::mt19937_64 rng(3);
  const Matrix x = Gaussian(1000, 2, rng);
  Matrix codes(1000, 6);
  codes.leftCols(2) = x;
  codes.col(2) = 0.6 * x.col(0) + 0.8 * x.col(1), codes.col(3) = -0.8 * x.col(0) + 0.6 * x.col(1);
  codes.col(4) = x.col(0) + x.col(1), codes.col(5) = 2 * x.col(0) - x.col(1);
  const auto r = CrossR2(codes, {2, 2, 2}, SmallCross(), 5);
  std::printf("Cross-R^2 redundant: %.4f (groups %.4f %.4f %.4f; %d steps, %.1f s)\n", r.estimate.value, r.r2[0],
              r.r2[1], r.r2[2], r.estimate.steps, r.estimate.seconds);
  EXPECT_GT(r.estimate.value, 0.95);
}

TEST(CrossR2, IndependentGroupsGiveNearZeroAndTheClipApplies) {
  std::mt19937_64 rng(4);
  const auto r = CrossR2(Gaussian(1000, 8, rng), {2, 2, 4}, SmallCross(), 5);
  std::printf("Cross-R^2 independent: %.4f (raw %.4f %.4f %.4f)\n", r.estimate.value, r.r2_raw[0], r.r2_raw[1],
              r.r2_raw[2]);
  EXPECT_LT(r.estimate.value, 0.05);
  for (size_t k = 0; k < r.r2.size(); ++k) EXPECT_EQ(r.r2[k], std::max(0.0, r.r2_raw[k]));
  EXPECT_DOUBLE_EQ(r.estimate.value, CrossR2FromGroups(r.r2_raw));
}

TEST(CrossR2, AggregationClipsEachGroupAtZeroBeforeTheMean) {
  EXPECT_DOUBLE_EQ(CrossR2FromGroups({-0.5, 0.4}), 0.2);
  EXPECT_DOUBLE_EQ(CrossR2FromGroups({-0.3, -0.1}), 0.0);
  EXPECT_DOUBLE_EQ(CrossR2FromGroups({1.0, 0.5, 0.0}), 0.5);
}

TEST(CrossR2, MeanUnitR2MatchesItsDefinition) {
  Matrix y(4, 2), pred(4, 2);
  y << 1, 0, 2, 1, 3, 0, 4, 1;
  pred << 1, 1, 2, 1, 3, 1, 4, 1;  // unit 0 exact (R^2 1); unit 1: SSE 2, SST 1 (R^2 -1)
  EXPECT_DOUBLE_EQ(MeanUnitR2(y, pred), 0.0);
  y.col(1).setConstant(5);  // a constant unit has no R^2 and is left out
  EXPECT_DOUBLE_EQ(MeanUnitR2(y, pred), 1.0);
  y.col(0).setConstant(2);
  EXPECT_THROW(MeanUnitR2(y, pred), UserError);
}

TEST(Determinism, SameSeedSameNumbers) {
  const auto p = Correlated(600, 4, 2, 0.8, 2);
  auto c = SmallMi();
  c.set_steps(60), c.set_eval_every(20);
  const auto m1 = Mine(p.z, p.a, c, kTrain, kVal, 11), m2 = Mine(p.z, p.a, c, kTrain, kVal, 11);
  EXPECT_EQ(m1.value, m2.value);
  EXPECT_EQ(m1.best_val, m2.best_val);
  EXPECT_NE(m1.value, Mine(p.z, p.a, c, kTrain, kVal, 12).value);
  const auto b1 = BarberAgakov(p.z, p.a, c, kTrain, kVal, 11), b2 = BarberAgakov(p.z, p.a, c, kTrain, kVal, 11);
  EXPECT_EQ(b1.value, b2.value);
  auto x = SmallCross();
  x.set_steps(60);
  const auto x1 = CrossR2(p.z, {2, 2}, x, 11), x2 = CrossR2(p.z, {2, 2}, x, 11);
  EXPECT_EQ(x1.r2_raw, x2.r2_raw);
}

TEST(Determinism, TheGlobalTorchGeneratorIsUntouched) {
  torch::manual_seed(123);
  const auto expected = torch::rand({4});
  torch::manual_seed(123);
  const auto p = Correlated(200, 2, 1, 0.5, 2);
  auto c = SmallMi();
  c.set_steps(5);
  Mine(p.z, p.a, c, kTrain, kVal, 1);
  EXPECT_TRUE(torch::equal(torch::rand({4}), expected));
}

// The message names the estimator and the counts, so the user knows what to enlarge.
void ExpectUserError(const std::function<void()>& f, const std::string& part) {
  try {
    f();
    ADD_FAILURE() << "no UserError; expected one containing '" << part << "'";
  } catch (const UserError& e) {
    EXPECT_NE(std::string(e.what()).find(part), std::string::npos) << e.what();
  }
}

TEST(Errors, TooFewSamples) {
  const auto p = Correlated(6, 2, 1, 0.5, 2);
  ExpectUserError([&] { Mine(p.z, p.a, SmallMi(), kTrain, kVal, 1); }, "MINE: 6 samples are too few");
  ExpectUserError([&] { BarberAgakov(p.z, p.a, SmallMi(), kTrain, kVal, 1); }, "BA: 6 samples are too few");
  ExpectUserError([&] { CrossR2(p.z.leftCols(2), {1, 1}, SmallCross(), 1); }, "Cross-R^2: 6 samples are too few");
}

TEST(Errors, BadInputs) {
  auto p = Correlated(100, 4, 2, 0.5, 2);
  ExpectUserError([&] { CrossR2(p.z, {4}, SmallCross(), 1); }, "Cross-R^2 needs at least 2 groups");
  ExpectUserError([&] { CrossR2(p.z, {2, 1}, SmallCross(), 1); }, "group sizes sum to 3 but the codes have 4");
  ExpectUserError([&] { Mine(p.z, p.a.topRows(99), SmallMi(), kTrain, kVal, 1); }, "MINE: the codes z have 100 rows");
  Matrix constant = p.z;
  constant.col(3).setConstant(1);
  ExpectUserError([&] { CrossR2(constant, {3, 1}, SmallCross(), 1); }, "group 1 (code units 3..3) is constant");
  p.z(5, 1) = std::nan("");
  ExpectUserError([&] { BarberAgakov(p.z, p.a, SmallMi(), kTrain, kVal, 1); }, "BA: z[5, 1] = nan");
}

TEST(Errors, DivergingTrainingIsReportedNotReturned) {
  const auto p = Correlated(400, 4, 2, 0.99, 2);
  auto c = SmallMi();
  c.set_lr(1e6), c.set_grad_clip(0), c.set_steps(200);
  ExpectUserError([&] { BarberAgakov(p.z, p.a, c, kTrain, kVal, 1); }, "BA: the training loss is");
}

// Paper-default timing (Table "Optimization hyperparameters"): N = 5000 pairs, z 128-D, a 7-D,
// one thread; run with --gtest_also_run_disabled_tests. Each estimator runs 2K steps
// (GDLAM_TIMING_STEPS = K, default 10) with a validation every K; the clock runs between the two
// progress calls, so setup and the test evaluation are left out and one validation is in.
double SecondsPer1000Steps(const std::function<void(const ProgressFn&)>& run, int k) {
  std::chrono::steady_clock::time_point first;
  double per_step = 0;
  run([&](int step, double) {
    const auto now = std::chrono::steady_clock::now();
    if (step == k) first = now;
    if (step == 2 * k) per_step = std::chrono::duration<double>(now - first).count() / k;
  });
  return 1000 * per_step;
}

TEST(Timing, DISABLED_PaperDefaultsPer1000Steps) {
  const char* env = std::getenv("GDLAM_TIMING_STEPS");
  const int k = env ? std::max(1, std::atoi(env)) : 10;
  const auto p = Correlated(5000, 128, 7, 0.5, 9);
  for (const auto& [hidden, depth] : {std::pair{1024, 4}, std::pair{256, 3}}) {
    pb::NeuralMiConfig c;
    c.set_hidden(hidden), c.set_depth(depth), c.set_steps(2 * k), c.set_eval_every(k), c.set_patience(1000);
    const double mine = SecondsPer1000Steps([&](const ProgressFn& f) { Mine(p.z, p.a, c, kTrain, kVal, 1, f); }, k);
    c.set_lr(5e-5);
    const double ba =
        SecondsPer1000Steps([&](const ProgressFn& f) { BarberAgakov(p.z, p.a, c, kTrain, kVal, 1, f); }, k);
    std::printf("width %d depth %d: MINE %.1f s / 1000 steps, BA %.1f s / 1000 steps\n", hidden, depth, mine, ba);
  }
  pb::CrossR2Config x;  // paper defaults: hidden 128, batch 256
  x.set_steps(20 * k), x.set_eval_every(10 * k), x.set_patience(1000);
  // Only group 0's steps count: its two progress calls fall at steps 10k and 20k.
  const double cross = SecondsPer1000Steps(
      [&](const ProgressFn& f) { CrossR2(p.z, {32, 32, 32, 32}, x, 1, f); }, 10 * k);
  std::printf("Cross-R^2 (one regressor of 4 groups of 32 units, N 5000): %.1f s / 1000 steps\n", cross);
}

}  // namespace
}  // namespace gdlam::eval
