// Synthetic world (DESIGN 6): bit-exact determinism per seed, independent causes, sane masks.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <tuple>

#include "common/crc32c.h"       // Crc32c
#include "config/config.h"       // config::LoadFromString
#include "data/episode_store.h"  // EpisodeStore
#include "data/synth_world.h"    // GenerateSynthEpisode, WriteSynthDataset

namespace gdlam::data {
namespace {

namespace fs = std::filesystem;

pb::SynthConfig Synth(uint64_t seed, int length) {
  pb::SynthConfig c;
  c.set_seed(seed);
  c.set_episode_length(length);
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

TEST(SynthWorld, FactorsArePairwiseUncorrelated) {
  auto cfg = Synth(11, 20000);
  const auto ep = GenerateSynthEpisode(cfg, 32, SynthSplit::kId, 0);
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
  std::printf("largest |correlation| between factors over %zu steps: %.4f (%s)\n", T, worst, worst_pair.c_str());
  EXPECT_LT(worst, 0.1) << worst_pair;
  // The object moves only on contact: it must move sometimes, and rest most of the time.
  size_t moving = 0;
  for (size_t t = 0; t < T; ++t) moving += ep.factors[t * K + 7] != 0.f;
  EXPECT_GT(moving, T / 200);
  EXPECT_LT(moving, T / 2);
}

TEST(SynthWorld, ActionsAreTheEndEffectorFactors) {
  const auto ep = GenerateSynthEpisode(Synth(2, 30), 64, SynthSplit::kId, 0);
  const size_t K = ep.factor_names.size();
  for (int64_t t = 0; t < ep.num_frames; ++t)
    for (int a = 0; a < 7; ++a) EXPECT_EQ(ep.actions[size_t(t) * 7 + size_t(a)], ep.factors[size_t(t) * K + size_t(a)]);
}

TEST(SynthWorld, MasksPartitionEveryFrame) {
  const auto ep = GenerateSynthEpisode(Synth(5, 20), 64, SynthSplit::kOod, 1);
  const size_t plane = 64 * 64;
  for (int64_t t = 0; t < ep.num_frames; ++t) {
    size_t ee = 0, bg = 0;
    for (size_t i = 0; i < plane; ++i) {
      const uint8_t m = ep.masks[size_t(t) * plane + i];
      ASSERT_TRUE(m == 1 || m == 2 || m == 4 || m == 8) << "pixel " << i << " of frame " << t << " has mask " << int(m);
      ee += m == 1;
      bg += m == 8;
    }
    EXPECT_GT(ee, 10u);
    EXPECT_GT(bg, plane / 2);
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

}  // namespace
}  // namespace gdlam::data
