// The supervised ceiling (eval/inverse_dynamics.h) on a toy world whose answer is known: a square
// moves by (dx, dy) between the frames, and a third action dimension is noise the frames never
// show. The network must read the first two and not the third.
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <spdlog/spdlog.h>  // spdlog::set_level

#include <torch/torch.h>

#include <cmath>
#include <filesystem>

#include "eval/inverse_dynamics.h"  // FitInverseDynamics
#include "eval/mlp_regressor.h"     // TrainWithEarlyStopping

namespace gdlam::eval {
namespace {

// Warnings only: a fit logs its training and validation MSE at every validation, which is a
// user's progress, not a test's result.
class QuietFits : public ::testing::Environment {
 public:
  void SetUp() override { spdlog::set_level(spdlog::level::warn); }
};
const auto* const kQuietFits = ::testing::AddGlobalTestEnvironment(new QuietFits);

struct Toy {
  torch::Tensor x_t, x_t1, a;  // [n, 3, 16, 16] x2, [n, 3]
};

// A 4x4 square at a random place in x_t, moved by dx, dy in {-2..2} in x_t1; a = (dx, dy, noise).
Toy MakeToy(int64_t n, uint64_t seed) {
  auto gen = at::make_generator<at::CPUGeneratorImpl>(seed);
  Toy t{torch::zeros({n, 3, 16, 16}), torch::zeros({n, 3, 16, 16}), torch::zeros({n, 3})};
  const auto pos = torch::randint(2, 10, {n, 2}, gen, torch::kLong);
  const auto move = torch::randint(-2, 3, {n, 2}, gen, torch::kLong);
  const auto noise = torch::randn({n}, gen);
  for (int64_t i = 0; i < n; ++i) {
    const int64_t x = pos[i][0].item<int64_t>(), y = pos[i][1].item<int64_t>();
    const int64_t dx = move[i][0].item<int64_t>(), dy = move[i][1].item<int64_t>();
    t.x_t[i].narrow(1, y, 4).narrow(2, x, 4).fill_(1.0);
    t.x_t1[i].narrow(1, y + dy, 4).narrow(2, x + dx, 4).fill_(1.0);
    t.a[i][0] = double(dx), t.a[i][1] = double(dy), t.a[i][2] = noise[i].item<double>();
  }
  return t;
}

pb::InverseDynamicsConfig Small() {
  pb::InverseDynamicsConfig c;
  c.set_width(8), c.set_hidden(32), c.set_steps(600), c.set_batch_size(32), c.set_lr(2e-3);
  c.set_eval_every(50), c.set_patience(4);
  return c;
}

TEST(InverseDynamics, ReadsTheVisibleMotionAndNotTheHiddenNoise) {
  torch::set_num_threads(1);
  const Toy train = MakeToy(600, 1), test = MakeToy(200, 2);
  const auto fit = FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, Small(), 7);
  ASSERT_EQ(fit.nmse_per_dim.size(), 3u);
  std::printf("NMSE dx %.3f dy %.3f noise %.3f (all %.3f) after %d steps (best %d)\n", fit.nmse_per_dim[0],
              fit.nmse_per_dim[1], fit.nmse_per_dim[2], fit.nmse, fit.stats.steps, fit.stats.best_step);
  EXPECT_LT(fit.nmse_per_dim[0], 0.25);
  EXPECT_LT(fit.nmse_per_dim[1], 0.25);
  EXPECT_GT(fit.nmse_per_dim[2], 0.8);  // the frames carry nothing of it: the best guess is its mean
  // The overall NMSE is the variance-weighted mean of the three.
  const auto var = test.a.to(torch::kDouble).var(0, false);
  double num = 0, den = 0;
  for (int k = 0; k < 3; ++k) num += fit.nmse_per_dim[size_t(k)] * var[k].item<double>(), den += var[k].item<double>();
  EXPECT_NEAR(fit.nmse, num / den, 1e-12);
  // Training pairs, as many as validate (a tenth of 600), scored the same way: the motion is read
  // there too.
  EXPECT_EQ(fit.train_scored, 60);
  ASSERT_EQ(fit.train_nmse_per_dim.size(), 3u);
  std::printf("training pairs: NMSE dx %.3f dy %.3f noise %.3f (all %.3f)\n", fit.train_nmse_per_dim[0],
              fit.train_nmse_per_dim[1], fit.train_nmse_per_dim[2], fit.train_nmse);
  EXPECT_LT(fit.train_nmse_per_dim[0], 0.25);
  EXPECT_LT(fit.train_nmse_per_dim[1], 0.25);
  EXPECT_GT(fit.train_nmse, 0.0);
  // The validation pairs (the tenth that stops the fit, never trained on): the motion is read, the
  // noise is not (a fit that memorised its training pairs' noise cannot read it on these).
  EXPECT_EQ(fit.val_scored, 60);
  ASSERT_EQ(fit.val_nmse_per_dim.size(), 3u);
  EXPECT_LT(fit.val_nmse_per_dim[0], 0.25);
  EXPECT_LT(fit.val_nmse_per_dim[1], 0.25);
  EXPECT_GT(fit.val_nmse_per_dim[2], 0.8);
}

// Deeper networks (more stride-2 stages), with GroupNorm and with keypoints, read the same
// motion; frames too small for their stages are refused by the field's name, before training.
TEST(InverseDynamics, EveryNetworkReadsTheMotionAndTooSmallFramesAreRefused) {
  torch::set_num_threads(1);
  const Toy train = MakeToy(600, 1), test = MakeToy(200, 2);
  auto c = Small();
  struct Variant {
    int stages;
    bool norm, keypoints, motion;
  };
  for (const Variant v : {Variant{3, false, false, false}, Variant{3, true, false, false},
                          Variant{2, true, true, false}, Variant{2, true, false, true}}) {
    c.set_stages(v.stages), c.set_group_norm(v.norm), c.set_keypoints(v.keypoints);  // 3 stages: a 2x2 map
    c.set_keypoint_motion(v.motion);
    const auto fit = FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, c, 7);
    const std::string what = fmt::format("{} stages, group norm {}, keypoints {}, keypoint motion {}", v.stages,
                                         v.norm, v.keypoints, v.motion);
    std::printf("%s: NMSE dx %.3f dy %.3f noise %.3f\n", what.c_str(), fit.nmse_per_dim[0], fit.nmse_per_dim[1],
                fit.nmse_per_dim[2]);
    EXPECT_LT(fit.nmse_per_dim[0], 0.25) << what;
    EXPECT_LT(fit.nmse_per_dim[1], 0.25) << what;
    EXPECT_GT(fit.nmse_per_dim[2], 0.8) << what;
  }
  c.set_stages(5);  // would need 32 px
  try {
    FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, c, 7);
    FAIL() << "5 stride-2 stages accepted on 16 px frames";
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find("eval.inverse_dynamics.stages 5"), std::string::npos) << e.what();
  }
}

// keypoint_motion's pair features on hand-computed points: three points turned by 0.3 rad,
// scaled by 1.5 and moved give every segment sin 0.3 and log 1.5; one segment (1, 0) -> (0, 2)
// gives sin 90 deg = 1 and log 2; a segment that does not move gives 0 and 0.
TEST(InverseDynamics, SegmentMotionIsEachSegmentsTurnAndChangeOfLength) {
  const double t = 0.3, r = 1.5;
  const auto k0 = torch::tensor({0.0, 0.0, 0.5, 0.0, 0.0, 0.25}, torch::kDouble).view({1, 3, 2});
  const auto turn = torch::tensor({std::cos(t), std::sin(t), -std::sin(t), std::cos(t)}, torch::kDouble).view({2, 2});
  const auto k1 = torch::matmul(k0, turn) * r + torch::tensor({0.2, -0.1}, torch::kDouble);  // row vectors: p R^T
  const auto m = SegmentMotion(k0, k1);
  ASSERT_EQ(m.sizes(), (std::vector<int64_t>{1, 6}));
  for (int p = 0; p < 3; ++p) {  // the eps (1e-3) moves these by less than 1e-5
    EXPECT_NEAR(m[0][p].item<double>(), std::sin(t), 1e-5) << "segment " << p;
    EXPECT_NEAR(m[0][3 + p].item<double>(), std::log(r), 1e-4) << "segment " << p;
  }
  const auto a0 = torch::tensor({0.0, 0.0, 1.0, 0.0}, torch::kDouble).view({1, 2, 2});
  const auto a1 = torch::tensor({0.3, 0.3, 0.3, 2.3}, torch::kDouble).view({1, 2, 2});
  const auto q = SegmentMotion(a0, a1);
  EXPECT_NEAR(q[0][0].item<double>(), 1.0, 1e-6);
  EXPECT_NEAR(q[0][1].item<double>(), std::log(2.0), 1e-6);
  const auto still = SegmentMotion(a0, a0 + 0.1);
  EXPECT_NEAR(still[0][0].item<double>(), 0.0, 1e-12);
  EXPECT_NEAR(still[0][1].item<double>(), 0.0, 1e-12);
}

// The test NMSE's spread over episodes, by hand: episode 7's truth {0, 2} read as {1, 2}, episode
// 3's {4, 6} read exactly. Drawing two episodes with replacement: 7 and 7 (1/4) give MSE 0.5 over
// variance 1, NMSE 0.5; 3 and 3 (1/4) give 0; one of each (1/2) gives MSE 1/4 over variance 5,
// 0.05. Mean 0.15, variance 0.06375 - 0.0225 = 0.04125: std 0.2031. The second dimension is
// constant and read exactly: NMSE 0 in every draw, and the overall NMSE is the first's.
TEST(InverseDynamics, TheBootstrapOverEpisodesHasTheHandComputedSpread) {
  const auto truth = torch::tensor({0.f, 5.f, 2.f, 5.f, 4.f, 5.f, 6.f, 5.f}).view({4, 2});
  const auto pred = torch::tensor({1.f, 5.f, 2.f, 5.f, 4.f, 5.f, 6.f, 5.f}).view({4, 2});
  const auto groups = torch::tensor({7, 7, 3, 3}, torch::kLong);
  const auto s = GroupBootstrapNmse(pred, truth, groups, 20000, 1);
  EXPECT_EQ(s.groups, 2);
  ASSERT_EQ(s.se_per_dim.size(), 2u);
  // 20,000 draws estimate a std to 0.4% (kurtosis 2.3); the tolerance is six times that.
  EXPECT_NEAR(s.se_per_dim[0], std::sqrt(0.04125), 0.005);
  EXPECT_EQ(s.se_per_dim[1], 0.0);
  EXPECT_NEAR(s.se, std::sqrt(0.04125), 0.005);
  // Every episode alike: every draw is the whole set's NMSE, no spread at all.
  const auto same_truth = torch::tensor({0.f, 5.f, 2.f, 5.f, 0.f, 5.f, 2.f, 5.f}).view({4, 2});
  const auto same_pred = torch::tensor({1.f, 5.f, 2.f, 5.f, 1.f, 5.f, 2.f, 5.f}).view({4, 2});
  const auto none = GroupBootstrapNmse(same_pred, same_truth, groups, 500, 2);
  EXPECT_NEAR(none.se_per_dim[0], 0.0, 1e-12);
  EXPECT_NEAR(none.se, 0.0, 1e-12);
  EXPECT_THROW(GroupBootstrapNmse(pred, truth, groups.slice(0, 0, 3), 100, 1), std::exception);
  EXPECT_THROW(GroupBootstrapNmse(pred, truth, groups, 1, 1), std::exception);
}

// Validation by whole episodes (what `gdlam inverse-dynamics` passes): the fit still reads the
// motion, and pairs of a single episode leave nothing to validate on.
TEST(InverseDynamics, ValidatesOnWholeEpisodesWhenGiven) {
  torch::set_num_threads(1);
  const Toy train = MakeToy(600, 1), test = MakeToy(200, 2);
  const auto episodes = torch::arange(600, torch::kLong).div(10, "floor");  // 60 episodes of 10 pairs
  const auto fit = FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, Small(), 7, {},
                                      episodes);
  std::printf("by episode: NMSE dx %.3f dy %.3f noise %.3f\n", fit.nmse_per_dim[0], fit.nmse_per_dim[1],
              fit.nmse_per_dim[2]);
  EXPECT_LT(fit.nmse_per_dim[0], 0.25);
  EXPECT_LT(fit.nmse_per_dim[1], 0.25);
  EXPECT_GT(fit.nmse_per_dim[2], 0.8);
  try {
    FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, Small(), 7, {},
                       torch::zeros({600}, torch::kLong));
    FAIL() << "one episode accepted";
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find("one episode"), std::string::npos) << e.what();
  }
}

TEST(InverseDynamics, TheSeedFixesTheFit) {
  torch::set_num_threads(1);
  const Toy train = MakeToy(100, 3), test = MakeToy(40, 4);
  auto c = Small();
  c.set_steps(60);
  const auto a = FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, c, 11);
  const auto b = FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, c, 11);
  EXPECT_EQ(a.nmse_per_dim, b.nmse_per_dim);
  const auto other = FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, c, 12);
  EXPECT_NE(a.nmse_per_dim, other.nmse_per_dim);
}

// Frames kept as 8-bit codes into a table give back the table's floats, by row and by slice,
// and a fit on them computes what the same fit on the floats does, bit for bit.
TEST(InverseDynamics, CodedFramesAreTheirFloats) {
  auto table = torch::zeros({3, 256});
  table[0][1] = 1.0, table[1][1] = 1.0, table[2][1] = 1.0;  // pixel 1 is 1.0 in every channel
  table[1][7] = -0.25;
  auto codes = torch::zeros({2, 3, 2, 2}, torch::kByte);
  codes[0][1][0][1] = 7, codes[1][2][1][0] = 1;
  const auto f = Frames::Coded(codes, table);
  ASSERT_TRUE(f.coded());
  auto want = torch::zeros({2, 3, 2, 2});
  want[0][1][0][1] = -0.25, want[1][2][1][0] = 1.0;
  EXPECT_TRUE(torch::equal(f.Slice(0, 2), want));
  EXPECT_TRUE(torch::equal(f.Rows(torch::tensor({1, 0}, torch::kLong)), want.index({torch::tensor({1, 0})})));
  EXPECT_TRUE(torch::equal(f.Select(torch::tensor({1}, torch::kLong)).Slice(0, 1), want.narrow(0, 1, 1)));

  torch::set_num_threads(1);
  const Toy train = MakeToy(100, 3), test = MakeToy(40, 4);  // frames of 0 and 1: pixels 0 and 1
  auto c = Small();
  c.set_steps(60);
  auto coded = [&](const torch::Tensor& x) { return Frames::Coded(x.to(torch::kByte), table); };
  const auto plain = FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, c, 11);
  const auto small = FitInverseDynamics(coded(train.x_t), coded(train.x_t1), train.a, coded(test.x_t),
                                        coded(test.x_t1), test.a, c, 11);
  EXPECT_EQ(plain.nmse_per_dim, small.nmse_per_dim);
  EXPECT_EQ(plain.train_nmse_per_dim, small.train_nmse_per_dim);
}

// Frames read chunk by chunk stay codes while every chunk is its pixels; from a chunk that is
// not, the column is floats, the rows before it decoded.
TEST(InverseDynamics, AColumnIsCodedUntilAChunkIsNotPixels) {
  const auto table = PixelTable(pb::DataConfig().normalize());
  const auto codes = torch::arange(5 * 3 * 2 * 2, torch::kLong).mul(37).remainder(256).to(torch::kByte).view({5, 3, 2, 2});
  const auto floats = Frames::Coded(codes, table).Slice(0, 5);
  auto odd = floats.clone();
  odd[3][1][0][1] += 1e-3;  // between two pixels' values, in the second chunk
  for (const auto& [x, pixels] : {std::pair{floats, true}, std::pair{odd, false}}) {
    FrameColumn column(5, table);
    column.Put(0, x.narrow(0, 0, 3)), column.Put(3, x.narrow(0, 3, 2));
    EXPECT_EQ(column.coded(), pixels);
    const auto f = column.Take();
    EXPECT_EQ(f.coded(), pixels);
    EXPECT_TRUE(torch::equal(f.Slice(0, 5), x));
  }
  EXPECT_THROW(FrameColumn(2, table).Put(1, floats.narrow(0, 0, 2)), std::exception);
}

// The ceiling trains for hours: a fit stopped part way (at a validation or between two) and run
// again with its state file ends with the uninterrupted fit's numbers, bit for bit, also where
// early stopping ends it (stopped one validation without improvement before the end: the
// counter must come back too); a state file of another fit is refused by name.
TEST(InverseDynamics, AStoppedFitGoesOnFromItsStateBitForBit) {
  torch::set_num_threads(1);
  const Toy train = MakeToy(100, 3), test = MakeToy(40, 4);
  const auto episodes = torch::arange(100, torch::kLong).div(10, "floor");
  const auto path = (std::filesystem::path(::testing::TempDir()) / "inverse_dynamics_state.pt").string();
  auto c = Small();
  c.set_steps(60), c.set_eval_every(10);
  for (const int patience : {100, 2}) {
    c.set_patience(patience);
    const auto straight = FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, c, 11, {},
                                             episodes);
    ASSERT_FALSE(straight.stats.stopped);
    std::vector<int> stops = {20, 35};  // a validation step, and one between two
    if (patience == 2) {
      ASSERT_LT(straight.stats.steps, 60) << "early stopping did not end the fit";
      ASSERT_LT(straight.stats.best_step + 10, straight.stats.steps);
      stops = {straight.stats.best_step + 10};  // one validation without improvement
    }
    for (const int stop : stops) {
      std::filesystem::remove(path);
      const auto part = FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, c, 11, {},
                                           episodes, FitResume{path, "key", stop});
      EXPECT_TRUE(part.stats.stopped);
      EXPECT_EQ(part.stats.steps, stop);
      EXPECT_TRUE(part.nmse_per_dim.empty());
      ASSERT_TRUE(std::filesystem::exists(path));
      const auto rest = FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, c, 11, {},
                                           episodes, FitResume{path, "key", 0});
      EXPECT_FALSE(rest.stats.stopped);
      EXPECT_EQ(rest.stats.resumed_at, stop);
      EXPECT_EQ(rest.nmse_per_dim, straight.nmse_per_dim) << "patience " << patience << ", stopped at " << stop;
      EXPECT_EQ(rest.nmse, straight.nmse);
      EXPECT_EQ(rest.stats.steps, straight.stats.steps);
      EXPECT_EQ(rest.stats.best_step, straight.stats.best_step);
      EXPECT_EQ(rest.stats.best_val, straight.stats.best_val);
    }
  }
  for (const auto& [resume, message] : {std::pair{FitResume{path, "another fit", 0}, std::string("another fit")},
                                        std::pair{FitResume{path, "key", 5}, std::string("past the stop")}}) {
    try {
      FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, c, 11, {}, episodes, resume);
      FAIL() << "accepted: " << message;
    } catch (const std::exception& e) {
      EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find(message), std::string::npos) << e.what();
    }
  }
}

// A fit's network written with SavedInverseDynamicsNet and read back predicts, for the fit's own
// test pairs, what the fit scored, bit for bit (the same weights through the same code). A file
// that is not one, or whose configuration describes another network, is refused by name.
TEST(InverseDynamics, ASavedNetworkPredictsWhatTheFitScored) {
  torch::set_num_threads(1);
  const Toy train = MakeToy(100, 3), test = MakeToy(40, 4);
  const auto dir = std::filesystem::path(::testing::TempDir());
  const auto path = (dir / "inverse_dynamics_net.pt").string(), state = (dir / "inverse_dynamics_net_state.pt").string();
  pb::Config cfg;
  auto& c = *cfg.mutable_eval()->mutable_inverse_dynamics();
  c = Small(), c.set_steps(60), c.set_keypoint_motion(true), c.set_group_norm(true);
  const auto fit = FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, c, 11);
  SavedInverseDynamicsNet::Save(path, cfg, "toy", 16, 16, fit);
  const auto saved = SavedInverseDynamicsNet::Load(path);
  EXPECT_EQ(saved.trained_on(), "toy");
  EXPECT_EQ(saved.actions(), 3);
  EXPECT_TRUE(saved.config().eval().inverse_dynamics().keypoint_motion());
  EXPECT_TRUE(torch::equal(saved.Predict(test.x_t, test.x_t1), fit.test_pred));

  auto refused = [](const std::string& file, const std::string& message) {
    try {
      SavedInverseDynamicsNet::Load(file);
      ADD_FAILURE() << "accepted: " << file;
    } catch (const std::exception& e) {
      EXPECT_NE(std::string(e.what()).find(file), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find(message), std::string::npos) << e.what();
    }
  };
  refused((dir / "no_such_net.pt").string(), "no such file");
  std::filesystem::remove(state);  // a fit's state is a torch archive too, but not a network
  FitInverseDynamics(train.x_t, train.x_t1, train.a, test.x_t, test.x_t1, test.a, c, 11, {}, {},
                     FitResume{state, "key", 10});
  refused(state, "not a network saved by gdlam inverse-dynamics --save-net");
  auto wider = cfg;
  wider.mutable_eval()->mutable_inverse_dynamics()->set_width(16);
  SavedInverseDynamicsNet::Save(path, wider, "toy", 16, 16, fit);
  refused(path, "has shape");
  const InverseDynamicsFit stopped;
  EXPECT_THROW(SavedInverseDynamicsNet::Save(path, cfg, "toy", 16, 16, stopped), std::exception);
}

// cosine_lr: a parameter whose loss is itself has gradient 1 at every step, so each of Adam's
// steps moves it by that step's rate (m_hat / sqrt(v_hat) = 1). Four steps at 0.1 along the half
// cosine: 0.1 * (1 + 0.853553 + 0.5 + 0.146447) = 0.25; at a constant rate, 0.4. The rate is the
// step's alone: stopped at step 2 and resumed, the fit ends in the same place.
TEST(InverseDynamics, CosineLearningRateFallsWithTheStepAndResumes) {
  const auto path = (std::filesystem::path(::testing::TempDir()) / "cosine_lr_state.pt").string();
  const auto fit = [&](bool cosine, FitResume resume) {
    auto p = torch::zeros({1}).requires_grad_(true);
    torch::Generator gen = at::make_generator<at::CPUGeneratorImpl>(1);
    TrainOptions o;
    o.what = "cosine test", o.steps = 4, o.batch_size = 1, o.eval_every = 1, o.patience = 10, o.lr = 0.1;
    o.cosine_lr = cosine, o.resume = std::move(resume);
    const auto st = TrainWithEarlyStopping(
        {p}, 1, o, gen, [&](const torch::Tensor&) { return p.sum(); }, [&] { return -p.item<double>(); });
    return std::pair{p.item<double>(), st};
  };
  EXPECT_NEAR(fit(false, {}).first, -0.4, 1e-6);
  EXPECT_NEAR(fit(true, {}).first, -0.25, 1e-6);
  std::filesystem::remove(path);
  const auto [part, part_stats] = fit(true, FitResume{path, "key", 2});
  EXPECT_TRUE(part_stats.stopped);
  EXPECT_NEAR(part, -0.1 * (1 + 0.5 * (1 + std::sqrt(0.5))), 1e-6);
  const auto [rest, rest_stats] = fit(true, FitResume{path, "key", 0});
  EXPECT_EQ(rest_stats.resumed_at, 2);
  EXPECT_EQ(rest, fit(true, {}).first);
}

}  // namespace
}  // namespace gdlam::eval
