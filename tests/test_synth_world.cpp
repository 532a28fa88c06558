// Synthetic world (DESIGN 6): bit-exact determinism per seed, independent causes, sane masks.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <tuple>

#include "common/crc32c.h"       // Crc32c
#include "common/error.h"        // UserError
#include "config/config.h"       // config::LoadFromString
#include "data/episode_store.h"  // EpisodeStore
#include "data/synth_world.h"    // GenerateSynthEpisode, WriteSynthDataset

namespace gdlam::data {
namespace {

namespace fs = std::filesystem;

pb::SynthConfig Synth(uint64_t seed, int length, int version = 1, bool fixed_regions = false) {
  pb::SynthConfig c;
  c.set_seed(seed);
  c.set_episode_length(length);
  c.set_world_version(version);
  c.set_fixed_regions(fixed_regions);
  return c;
}

TEST(SynthWorld, SameSeedSameBits) {
  const auto a = GenerateSynthEpisode(Synth(7, 40), 64, SynthSplit::kId, 3);
  const auto b = GenerateSynthEpisode(Synth(7, 40), 64, SynthSplit::kId, 3);
  EXPECT_EQ(a.frames, b.frames);
  EXPECT_EQ(a.actions, b.actions);
  EXPECT_EQ(a.factors, b.factors);
  EXPECT_EQ(a.masks, b.masks);
  const auto c = GenerateSynthEpisode(Synth(8, 40), 64, SynthSplit::kId, 3);
  EXPECT_NE(a.frames, c.frames);
  EXPECT_NE(a.actions, c.actions);
  const auto d = GenerateSynthEpisode(Synth(7, 40), 64, SynthSplit::kId, 4);
  EXPECT_NE(a.frames, d.frames);
}

// CRC-32C over frames, actions, factors and masks of a few episodes (both splits, two sizes).
uint32_t EpisodesCrc(const pb::SynthConfig& cfg) {
  uint32_t crc = 0;
  for (const auto& [size, split, index] : {std::tuple{64, SynthSplit::kId, 0}, std::tuple{64, SynthSplit::kId, 5},
                                           std::tuple{64, SynthSplit::kOod, 1}, std::tuple{32, SynthSplit::kOod, 2}}) {
    const auto ep = GenerateSynthEpisode(cfg, size, split, index);
    crc = Crc32c(ep.frames.data(), ep.frames.size(), crc);
    crc = Crc32c(ep.actions.data(), ep.actions.size() * sizeof(float), crc);
    crc = Crc32c(ep.factors.data(), ep.factors.size() * sizeof(float), crc);
    crc = Crc32c(ep.masks.data(), ep.masks.size(), crc);
  }
  return crc;
}

// Pins world version 1 against unintended changes: the value was computed by the code before
// world_version existed, so version 1 (the default) must keep producing today's bytes. The
// bits depend on libm and OpenCV's rasteriser; a new platform may need the value re-derived
// from a build of that older code, never from the current one.
TEST(SynthWorld, Version1IsPinned) {
  const uint32_t crc = EpisodesCrc(Synth(1, 24));
  std::printf("version 1 episodes crc32c: 0x%08x\n", crc);
  EXPECT_EQ(crc, 0x21fcce2bu);
}

TEST(SynthWorld, WrittenDatasetIsDeterministic) {
  const auto cfg = config::LoadFromString("synth { num_episodes: 5 episode_length: 12 seed: 3 } data { episodes_per_file: 2 }",
                                          "t.pbtxt");
  const auto root = fs::temp_directory_path() / "gdlam_synth_det";
  fs::remove_all(root);
  WriteSynthDataset(cfg, (root / "a").string(), SynthSplit::kId);
  WriteSynthDataset(cfg, (root / "b").string(), SynthSplit::kId);
  auto a = EpisodeStore::Open((root / "a").string()), b = EpisodeStore::Open((root / "b").string());
  ASSERT_EQ(a->episodes().size(), 5u);
  for (int e = 0; e < 5; ++e) {
    const auto ea = a->ReadEpisode(e), eb = b->ReadEpisode(e);
    EXPECT_EQ(ea.frames, eb.frames);
    EXPECT_EQ(ea.factors, eb.factors);
    EXPECT_EQ(ea.actions, eb.actions);
  }
  EXPECT_EQ(a->factor_names(), SynthFactorNames());
  EXPECT_EQ(a->action_dim(), 7);
}

// Also with fixed regions: contact judged in carried positions must not tie the object to the arm.
TEST(SynthWorld, FactorsArePairwiseUncorrelated) {
  for (const bool fixed : {false, true}) {
    const auto ep = GenerateSynthEpisode(Synth(11, 20000, 1, fixed), 32, SynthSplit::kId, 0);
    const size_t K = ep.factor_names.size(), T = size_t(ep.num_frames);
    std::vector<double> mean(K, 0), sd(K, 0);
    for (size_t t = 0; t < T; ++t)
      for (size_t k = 0; k < K; ++k) mean[k] += ep.factors[t * K + k] / double(T);
    for (size_t t = 0; t < T; ++t)
      for (size_t k = 0; k < K; ++k) sd[k] += std::pow(ep.factors[t * K + k] - mean[k], 2) / double(T);
    double worst = 0;
    std::string worst_pair;
    for (size_t i = 0; i < K; ++i) {
      ASSERT_GT(sd[i], 0) << ep.factor_names[i] << " never changes";
      for (size_t j = i + 1; j < K; ++j) {
        double c = 0;
        for (size_t t = 0; t < T; ++t) c += (ep.factors[t * K + i] - mean[i]) * (ep.factors[t * K + j] - mean[j]);
        const double r = c / double(T) / std::sqrt(sd[i] * sd[j]);
        if (std::abs(r) > worst) worst = std::abs(r), worst_pair = ep.factor_names[i] + " vs " + ep.factor_names[j];
      }
    }
    // The object moves only on contact: it must move sometimes, and rest most of the time.
    size_t moving = 0;
    for (size_t t = 0; t < T; ++t) moving += ep.factors[t * K + 7] != 0.f;
    std::printf("fixed_regions %d: largest |correlation| between factors over %zu steps: %.4f (%s); object moves in %zu\n",
                int(fixed), T, worst, worst_pair.c_str(), moving);
    EXPECT_LT(worst, 0.1) << worst_pair;
    EXPECT_GT(moving, T / 200);
    EXPECT_LT(moving, T / 2);
  }
}

TEST(SynthWorld, ActionsAreTheEndEffectorFactors) {
  const auto ep = GenerateSynthEpisode(Synth(2, 30), 64, SynthSplit::kId, 0);
  const size_t K = ep.factor_names.size();
  for (int64_t t = 0; t < ep.num_frames; ++t)
    for (int a = 0; a < 7; ++a) EXPECT_EQ(ep.actions[size_t(t) * 7 + size_t(a)], ep.factors[size_t(t) * K + size_t(a)]);
}

TEST(SynthWorld, MasksPartitionEveryFrame) {
  for (const int version : {1, 2}) {
    const auto ep = GenerateSynthEpisode(Synth(5, 20, version), 64, SynthSplit::kOod, 1);
    const size_t plane = 64 * 64;
    for (int64_t t = 0; t < ep.num_frames; ++t) {
      size_t ee = 0, bg = 0;
      for (size_t i = 0; i < plane; ++i) {
        const uint8_t m = ep.masks[size_t(t) * plane + i];
        ASSERT_TRUE(m == 1 || m == 2 || m == 4 || m == 8)
            << "pixel " << i << " of frame " << t << " has mask " << int(m);
        ee += m == 1;
        bg += m == 8;
      }
      EXPECT_GT(ee, 10u);
      EXPECT_GT(bg, plane / 2);
    }
  }
}

TEST(SynthWorld, OodChangesLookNotCauses) {
  const auto id = GenerateSynthEpisode(Synth(4, 200), 64, SynthSplit::kId, 0);
  const auto ood = GenerateSynthEpisode(Synth(4, 200), 64, SynthSplit::kOod, 0);
  EXPECT_EQ(id.factor_names, ood.factor_names);
  double mid = 0, mood = 0;
  for (size_t i = 0; i < id.frames.size(); i += 3) mid += id.frames[i + 1], mood += ood.frames[i + 1];
  EXPECT_GT(mood / mid, 1.1);  // the OOD table is green
}

TEST(SynthWorld, WorldVersionIsChecked) {
  try {
    config::LoadFromString("synth { world_version: 3 }", "bad.pbtxt");
    FAIL() << "world_version 3 accepted";
  } catch (const UserError& e) {
    EXPECT_NE(std::string(e.what()).find("synth.world_version"), std::string::npos) << e.what();
  }
}

// Version 2 draws differently but keeps the causes: same streams, same actions and factors.
TEST(SynthWorld, Version2ChangesOnlyTheDrawing) {
  for (const auto split : {SynthSplit::kId, SynthSplit::kOod}) {
    const auto v1 = GenerateSynthEpisode(Synth(7, 40), 64, split, 2);
    const auto v2 = GenerateSynthEpisode(Synth(7, 40, 2), 64, split, 2);
    EXPECT_EQ(v1.actions, v2.actions);
    EXPECT_EQ(v1.factors, v2.factors);
    EXPECT_NE(v1.frames, v2.frames);
    EXPECT_NE(v1.masks, v2.masks);
    const auto again = GenerateSynthEpisode(Synth(7, 40, 2), 64, split, 2);
    EXPECT_EQ(v2.frames, again.frames);
    EXPECT_EQ(v2.masks, again.masks);
  }
}

// The study's finding (docs/results.md): version 1 draws roll and pitch through cos, so at 0 a
// step of +r and one of -r give the same frame. Version 2 must show each rotation and its sign:
// frames at -r, 0 and +r (r = 0.06 rad, one std of a step) differ pairwise by at least 20
// pixels (more than 8 levels), at 64 px.
TEST(SynthWorld, Version2ShowsEveryRotationWithItsSign) {
  const double r = 0.06;
  for (const int version : {1, 2}) {
    const auto cfg = Synth(3, 2, version);
    for (const int k : {0, 1, 2}) {  // roll, pitch, yaw
      auto at = [&](double angle) {
        SynthPose p;
        p.yaw = 0.7;
        (k == 0 ? p.roll : k == 1 ? p.pitch : p.yaw) += angle;
        return RenderSynthPose(cfg, 64, SynthSplit::kId, 0, p);
      };
      const auto minus = at(-r), zero = at(0), plus = at(r);
      const int pm = ChangedPixels(plus, minus, 8), p0 = ChangedPixels(plus, zero, 8);
      const int m0 = ChangedPixels(minus, zero, 8);
      const char* name[] = {"roll", "pitch", "yaw"};
      std::printf("version %d %-5s: pixels changed +r/-r %3d, +r/0 %3d, -r/0 %3d\n", version, name[k], pm, p0, m0);
      if (version == 1 && k < 2) {
        EXPECT_EQ(plus.rgb, minus.rgb) << "version 1 is even in roll and pitch";
      }
      if (version == 2) {
        EXPECT_GE(pm, 20);
        EXPECT_GE(p0, 20);
        EXPECT_GE(m0, 20);
      }
    }
  }
}

// Depth is seen as size: a one-std depth step (0.04, the stationary std of its velocity at the
// default ee_speed 0.02) widens the gripper by at least a pixel at 64 px in version 2. The
// gripper lies along x (yaw = pi/2), the arm stands vertical inside its extent, so the end
// effector mask's bounding-box width is the gripper's length.
TEST(SynthWorld, Version2DepthStepChangesTheSize) {
  auto width = [](int version, double z) {
    SynthPose p;
    p.x = 0.4, p.z = z, p.yaw = 1.5707963267948966;
    const auto f = RenderSynthPose(Synth(3, 2, version), 64, SynthSplit::kId, 0, p);
    int lo = 64, hi = -1;
    for (int i = 0; i < 64 * 64; ++i)
      if (f.mask[size_t(i)] & 1) lo = std::min(lo, i % 64), hi = std::max(hi, i % 64);
    return hi - lo + 1;
  };
  for (const double z : {0.2, 0.35, 0.5, 0.65, 0.8}) {
    const int w1 = width(1, z), w1s = width(1, z + 0.04), w2 = width(2, z), w2s = width(2, z + 0.04);
    std::printf("z %.2f -> %.2f: gripper length v1 %d -> %d px, v2 %d -> %d px\n", z, z + 0.04, w1, w1s, w2, w2s);
    EXPECT_GE(w2s - w2, 1) << "z = " << z;
  }
  EXPECT_LE(width(2, 1.0), 64 * 3 / 4) << "the nearest gripper spans at most three quarters of the frame";
}

// fixed_regions: every cause's mask stays in its own region in every frame (end effector: the
// left half; object: the top-right quadrant; distractor: the bottom-right one), and each still
// moves (the object by contact, judged in its region).
TEST(SynthWorld, FixedRegionsKeepEachCauseInItsRegion) {
  const int size = 64, half = size / 2;
  for (const int version : {1, 2})
    for (const auto split : {SynthSplit::kId, SynthSplit::kOod}) {
      const auto ep = GenerateSynthEpisode(Synth(9, 400, version, true), size, split, 0);
      for (int64_t t = 0; t < ep.num_frames; ++t) {
        int count[3] = {0, 0, 0}, outside[3] = {0, 0, 0};
        for (int y = 0; y < size; ++y)
          for (int x = 0; x < size; ++x) {
            const uint8_t m = ep.masks[size_t(t) * size * size + size_t(y * size + x)];
            const bool in[3] = {x < half, x >= half && y < half, x >= half && y >= half};
            for (int c = 0; c < 3; ++c)
              if (m & (1 << c)) ++count[c], outside[c] += !in[c];
          }
        for (int c = 0; c < 3; ++c) {
          ASSERT_EQ(outside[c], 0) << SynthMaskNames()[size_t(c)] << " outside its region in frame " << t
                                   << ", version " << version;
          ASSERT_GT(count[c], 0) << SynthMaskNames()[size_t(c)] << " not drawn in frame " << t;
        }
      }
      const size_t K = ep.factor_names.size();
      int moved[3] = {0, 0, 0};  // ee_dx, object_dx, distractor_dx
      for (int64_t t = 0; t < ep.num_frames; ++t) {
        const float* f = ep.factors.data() + size_t(t) * K;
        moved[0] += f[0] != 0, moved[1] += f[7] != 0, moved[2] += f[11] != 0;
      }
      std::printf("version %d %s: steps moving the end effector %d, the object %d, the distractor %d of %lld\n",
                  version, split == SynthSplit::kId ? "id " : "ood", moved[0], moved[1], moved[2],
                  (long long)ep.num_frames);
      EXPECT_GT(moved[0], 300);
      EXPECT_GT(moved[1], 4) << "the object is never pushed";
      EXPECT_GT(moved[2], 300);
    }
}

// synth.yaw_limit: the turn stays within the limit (it starts within half of it), the other
// causes draw from their streams as before, and only yaw's steps differ (from its first reflection on).
TEST(SynthWorld, YawLimitKeepsTheTurnInItsRange) {
  for (const int version : {1, 2}) {
    pb::SynthConfig limited = Synth(5, 400, version);
    limited.set_yaw_limit(0.8);
    const auto free = GenerateSynthEpisode(Synth(5, 400, version), 64, SynthSplit::kId, 1);
    const auto ep = GenerateSynthEpisode(limited, 64, SynthSplit::kId, 1);
    const size_t K = ep.factor_names.size();
    // The turn relative to the start: within [-0.8 - yaw0, 0.8 - yaw0] with |yaw0| <= 0.4.
    double turn = 0, lo = 0, hi = 0, free_turn = 0, free_lo = 0, free_hi = 0;
    int reflected = 0;
    for (int64_t t = 0; t < ep.num_frames; ++t) {
      for (int a = 0; a < kSynthActionDim; ++a)
        if (a != 5) ASSERT_EQ(ep.actions[size_t(t) * kSynthActionDim + a], free.actions[size_t(t) * kSynthActionDim + a]);
      for (size_t k = 0; k < K; ++k)
        if (k != 5) ASSERT_EQ(ep.factors[size_t(t) * K + k], free.factors[size_t(t) * K + k]);
      const float dyaw = ep.actions[size_t(t) * kSynthActionDim + 5];
      const float free_dyaw = free.actions[size_t(t) * kSynthActionDim + 5];
      ASSERT_EQ(ep.factors[size_t(t) * K + 5], dyaw);
      reflected += dyaw != free_dyaw;
      turn += dyaw, lo = std::min(lo, turn), hi = std::max(hi, turn);
      free_turn += free_dyaw, free_lo = std::min(free_lo, free_turn), free_hi = std::max(free_hi, free_turn);
    }
    std::printf("version %d: turn range %.3f rad limited, %.3f free; %d of 400 steps differ\n", version, hi - lo,
                free_hi - free_lo, reflected);
    EXPECT_LE(hi, 0.8 + 0.4 + 1e-5);
    EXPECT_GE(lo, -0.8 - 0.4 - 1e-5);
    EXPECT_LE(hi - lo, 1.6 + 1e-5);
    EXPECT_GT(free_hi - free_lo, 1.6) << "the free turn never left the range: the test shows nothing";
    EXPECT_GT(reflected, 0);
    EXPECT_NE(ep.frames, free.frames);
  }
}

}  // namespace
}  // namespace gdlam::data
