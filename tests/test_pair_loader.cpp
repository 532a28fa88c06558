// Pairs, Appendix B's net relative action on hand-computed values, and the prefetching loader:
// deterministic per step whatever the thread timing, exact resume from its state.
#include <fmt/format.h>
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>

#include "config/config.h"         // config::LoadFromString
#include "data/dataset_writer.h"   // DatasetWriter
#include "data/net_action.h"       // NetRelativeAction, NetFactors
#include "data/mixture.h"          // Mixture
#include "data/pair_loader.h"      // PairIndex, PairLoader, BuildBatch
#include "data/synth_world.h"      // WriteSynthDataset
#include "sharding/sample_order.h"  // SampleAt, MixtureOrder

#include <map>
#include <set>

namespace gdlam::data {
namespace {

namespace fs = std::filesystem;

// CTest runs the cases of one file in parallel: each writes its own data folder.
std::string TestName() { return ::testing::UnitTest::GetInstance()->current_test_info()->name(); }

TEST(NetAction, AppendixBHandComputed) {
  // H = 2 rows of raw actions; mu, sigma as dataset statistics; eps = 0.
  const float raw[14] = {1, 2, 3, 4, 5, 6, 1, /**/ 3, 2, 1, 0, -1, -2, 0};
  const std::vector<double> mu = {1, 0, 0, 0, 0, 0, 0.5}, sigma = {2, 1, 1, 1, 1, 1, 0.5};
  float out[7];
  NetRelativeAction(raw, 2, 7, mu, sigma, 0.0, out);
  // a_net[0] = 1 + 3 = 4, mu_hat = 2 * 1, sigma_hat = sqrt(2) * 2 -> 2 / 2.8284 = 0.70711
  EXPECT_NEAR(out[0], 0.70710678, 1e-6);
  EXPECT_NEAR(out[1], 4 / std::sqrt(2.0), 1e-6);  // (2 + 2 - 0) / sqrt(2)
  EXPECT_NEAR(out[2], 4 / std::sqrt(2.0), 1e-6);
  EXPECT_NEAR(out[3], 4 / std::sqrt(2.0), 1e-6);
  EXPECT_NEAR(out[4], 4 / std::sqrt(2.0), 1e-6);
  EXPECT_NEAR(out[5], 4 / std::sqrt(2.0), 1e-6);
  EXPECT_NEAR(out[6], -1.0, 1e-6);  // terminal gripper 0: (0 - 0.5) / 0.5, not summed
  // eps guards sigma = 0.
  const std::vector<double> zero(7, 0.0);
  NetRelativeAction(raw, 1, 7, zero, zero, 0.5, out);
  EXPECT_NEAR(out[0], 2.0, 1e-6);  // 1 / (0 + 0.5)
}

TEST(NetAction, FactorsSumOrTakeLast) {
  const float rows[6] = {1, 10, 2, 20, 3, 30};  // [H = 3, K = 2]
  float out[2];
  NetFactors(rows, 3, {"sum", "last"}, out);
  EXPECT_EQ(out[0], 6);
  EXPECT_EQ(out[1], 30);
}

class LoaderTest : public ::testing::Test {
 protected:
  void SetUp() override {
    cfg_ = config::LoadFromString(
        "synth { num_episodes: 6 episode_length: 9 seed: 2 }\n"
        "data { stride: 2 image_size: 16 episodes_per_file: 4 loader_threads: 3 prefetch_batches: 2 }\n"
        "model { tokenizer { patch_size: 8 } }",
        "loader.pbtxt");
    dir_ = (fs::temp_directory_path() / ("gdlam_loader_" + TestName())).string();
    WriteSynthDataset(cfg_, dir_, SynthSplit::kId);
    store_ = EpisodeStore::Open(dir_);
    mix_ = Mixture::Single(*store_, 2);
  }
  pb::Config cfg_;
  std::string dir_;
  std::unique_ptr<EpisodeStore> store_;
  std::unique_ptr<Mixture> mix_;
};

TEST_F(LoaderTest, PairIndexCoversEveryEpisode) {
  PairIndex pairs(*store_, 2);
  EXPECT_EQ(pairs.size(), 6u * 7u);  // 9 frames, stride 2 -> 7 pairs each
  EXPECT_EQ(pairs.At(0).episode, 0);
  EXPECT_EQ(pairs.At(7).episode, 1);
  EXPECT_EQ(pairs.At(7).t, 0);
  EXPECT_EQ(pairs.At(41).t, 6);
}

TEST_F(LoaderTest, BatchesHoldTheRightFramesNormalised) {
  LoaderOptions opt;
  opt.per_worker_batch = 3;
  opt.state.seed = 5;
  PairIndex pairs(*store_, 2);
  Batch b;
  BuildBatch(*mix_, cfg_.data(), opt, 0, &b);
  ASSERT_EQ(b.size, 3);
  const size_t plane = 16 * 16;
  std::vector<uint8_t> frame(plane * 3);
  for (int i = 0; i < 3; ++i) {
    store_->ReadFrame(b.episode[size_t(i)], b.t[size_t(i)] + 2, frame.data());
    // Pixel 5, green channel: (x / 255 - 0.456) / 0.224 (ImageNet normalisation).
    const float want = (frame[5 * 3 + 1] / 255.0f - 0.456f) / 0.224f;
    EXPECT_NEAR(b.x_t1[size_t(i) * 3 * plane + plane + 5], want, 1e-5);
    const auto& acts = store_->actions(b.episode[size_t(i)]);
    float net[7];
    NetRelativeAction(acts.data() + size_t(b.t[size_t(i)]) * 7, 2, 7, store_->action_stats().mean,
                      store_->action_stats().std, cfg_.data().action_eps(), net);
    for (int a = 0; a < 7; ++a) EXPECT_EQ(b.net_action[size_t(i) * 7 + size_t(a)], net[a]);
  }
}

TEST_F(LoaderTest, ThreadedLoaderIsDeterministicAndResumesExactly) {
  LoaderOptions opt;
  opt.world = 2;
  opt.rank = 1;
  opt.per_worker_batch = 4;
  opt.state.seed = 11;
  std::vector<Batch> straight;
  {
    PairLoader loader(*mix_, cfg_.data(), opt);
    for (int i = 0; i < 12; ++i) straight.push_back(loader.Next());
  }
  PairIndex pairs(*store_, 2);
  for (uint64_t k = 0; k < 12; ++k) {
    Batch ref;
    BuildBatch(*mix_, cfg_.data(), opt, k, &ref);
    EXPECT_EQ(straight[k].x_t, ref.x_t) << "step " << k;
    EXPECT_EQ(straight[k].pair, ref.pair) << "step " << k;
  }
  LoaderState saved;
  {
    PairLoader loader(*mix_, cfg_.data(), opt);
    for (int i = 0; i < 5; ++i) loader.Next();
    saved = loader.state();
  }
  EXPECT_EQ(saved.next_step, 5u);
  EXPECT_EQ(saved.position, 5u * 2 * 4);
  opt.state = saved;
  PairLoader resumed(*mix_, cfg_.data(), opt);
  for (int i = 5; i < 12; ++i) {
    const Batch b = resumed.Next();
    EXPECT_EQ(b.step, uint64_t(i));
    EXPECT_EQ(b.pair, straight[size_t(i)].pair);
    EXPECT_EQ(b.x_t1, straight[size_t(i)].x_t1);
  }
}

TEST_F(LoaderTest, ResumeWithAnotherWorkerCountContinuesTheStream) {
  // 3 steps on 2 workers x 4 pairs, then resume on 4 workers x 2 pairs: no pair skipped or repeated.
  PairIndex pairs(*store_, 2);
  LoaderOptions a;
  a.world = 2;
  a.per_worker_batch = 4;
  a.state.seed = 4;
  std::vector<uint64_t> got;
  LoaderState saved;
  {
    std::vector<std::unique_ptr<PairLoader>> ranks;
    for (int r = 0; r < 2; ++r) {
      a.rank = r;
      ranks.push_back(std::make_unique<PairLoader>(*mix_, cfg_.data(), a));
    }
    for (int step = 0; step < 3; ++step)
      for (auto& l : ranks) {
        auto b = l->Next();
        got.insert(got.end(), b.pair.begin(), b.pair.end());
      }
    saved = ranks[0]->state();
  }
  EXPECT_EQ(saved.position, 24u);
  LoaderOptions b;
  b.world = 4;
  b.per_worker_batch = 2;
  b.state = saved;
  for (int step = 0; step < 4; ++step)
    for (int r = 0; r < 4; ++r) {
      b.rank = r;
      Batch batch;
      BuildBatch(*mix_, cfg_.data(), b, saved.next_step + uint64_t(step), &batch);
      got.insert(got.end(), batch.pair.begin(), batch.pair.end());
    }
  for (size_t p = 0; p < got.size(); ++p) ASSERT_EQ(got[p], sharding::SampleAt(pairs.size(), 4, p)) << "position " << p;
}

// Three synthetic worlds of different sizes as a mixture (issue 12).
class MixtureTest : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = fs::temp_directory_path() / ("gdlam_mixture_" + TestName());
    fs::remove_all(root_);
    const int episodes[3] = {3, 5, 2};
    std::string sources;
    for (int k = 0; k < 3; ++k) {
      auto c = config::LoadFromString(fmt::format("synth {{ num_episodes: {} episode_length: 12 seed: {} }}\n"
                                                  "data {{ image_size: 16 }} model {{ tokenizer {{ patch_size: 8 }} }}",
                                                  episodes[k], 10 + k), "w.pbtxt");
      const auto dir = (root_ / std::to_string(k)).string();
      WriteSynthDataset(c, dir, SynthSplit::kId);
      paths_.push_back(dir);
    }
    // Weights 6 : 3 : 1; the last source looks 0.3 s ahead at the synthetic world's 10 fps.
    cfg_ = config::LoadFromString(fmt::format(
        "data {{ stride: 2 image_size: 16 loader_threads: 2 prefetch_batches: 2\n"
        "  sources {{ path: '{}' weight: 6 }}\n"
        "  sources {{ path: '{}' weight: 3 stride: 1 action_mean: [0, 0, 0, 0, 0, 0, 0] action_std: [2, 2, 2, 2, 2, 2, 2] }}\n"
        "  sources {{ path: '{}' weight: 1 stride_seconds: 0.3 }} }}\n"
        "model {{ tokenizer {{ patch_size: 8 }} }}", paths_[0], paths_[1], paths_[2]), "mix.pbtxt");
    mix_ = Mixture::Open(cfg_.data());
  }
  fs::path root_;
  std::vector<std::string> paths_;
  pb::Config cfg_;
  std::unique_ptr<Mixture> mix_;
};

TEST_F(MixtureTest, StridesSharesAndStatisticsPerSource) {
  ASSERT_EQ(mix_->size(), 3);
  EXPECT_EQ(mix_->source(0).pairs.stride(), 2);  // data.stride
  EXPECT_EQ(mix_->source(1).pairs.stride(), 1);
  EXPECT_EQ(mix_->source(2).pairs.stride(), 3);  // round(0.3 s * 10 fps)
  EXPECT_EQ(mix_->source(0).pairs.size(), 3u * 10u);
  EXPECT_DOUBLE_EQ(mix_->source(0).share, 0.6);
  EXPECT_EQ(mix_->source(1).action_std, std::vector<double>(7, 2.0));
  EXPECT_EQ(mix_->source(2).action_mean, mix_->source(2).store->action_stats().mean);

  // Over 10,000 positions each source's share is within 4 standard errors of its weight, and a
  // source repeats no pair within its own n_s positions.
  const auto order = mix_->Order(7);
  const int N = 10000;
  std::vector<int> count(3, 0);
  std::vector<std::set<uint64_t>> seen(3);
  for (uint64_t p = 0; p < uint64_t(N); ++p) {
    const auto pick = order.At(p);
    ASSERT_LT(pick.pair, mix_->source(pick.source).pairs.size());
    ++count[size_t(pick.source)];
    if (p < mix_->source(pick.source).pairs.size()) {
      EXPECT_TRUE(seen[size_t(pick.source)].insert(pick.pair).second) << "source " << pick.source << " position " << p;
    }
  }
  for (int s = 0; s < 3; ++s) {
    const double w = mix_->source(s).share, se = std::sqrt(w * (1 - w) / N);
    EXPECT_NEAR(double(count[size_t(s)]) / N, w, 4 * se) << "source " << s;
  }

  // A batch reads each sample from its source at that source's stride, with its statistics.
  LoaderOptions opt;
  opt.per_worker_batch = 24;
  opt.state.seed = 7;
  Batch b;
  BuildBatch(*mix_, cfg_.data(), opt, 0, &b);
  std::vector<uint8_t> frame(16 * 16 * 3);
  std::set<int> sources_seen;
  for (int i = 0; i < b.size; ++i) {
    const auto& src = mix_->source(b.source[size_t(i)]);
    sources_seen.insert(b.source[size_t(i)]);
    EXPECT_EQ(b.pair[size_t(i)], order.At(uint64_t(i)).pair);
    src.store->ReadFrame(b.episode[size_t(i)], b.t[size_t(i)] + src.pairs.stride(), frame.data());
    EXPECT_NEAR(b.x_t1[size_t(i) * 3 * 256 + 256 + 7], (frame[7 * 3 + 1] / 255.0f - 0.456f) / 0.224f, 1e-5);
    float net[7];
    NetRelativeAction(src.store->actions(b.episode[size_t(i)]).data() + size_t(b.t[size_t(i)]) * 7, src.pairs.stride(), 7,
                      src.action_mean, src.action_std, cfg_.data().action_eps(), net);
    for (int a = 0; a < 7; ++a) EXPECT_EQ(b.net_action[size_t(i) * 7 + size_t(a)], net[a]);
  }
  EXPECT_EQ(sources_seen.size(), 3u);
}

TEST_F(MixtureTest, ResumesBitExactWithAnotherWorkerCount) {
  // 3 steps on 2 workers x 4, then 4 steps on 4 workers x 2 from the saved state: the same
  // stream, the same pixels, as one uninterrupted run.
  LoaderOptions a;
  a.world = 2;
  a.per_worker_batch = 4;
  a.state.seed = 3;
  std::vector<float> got;
  std::vector<int> got_source;
  LoaderState saved;
  {
    std::vector<std::unique_ptr<PairLoader>> ranks;
    for (int r = 0; r < 2; ++r) {
      a.rank = r;
      ranks.push_back(std::make_unique<PairLoader>(*mix_, cfg_.data(), a));
    }
    for (int step = 0; step < 3; ++step)
      for (auto& l : ranks) {
        const auto b = l->Next();
        got.insert(got.end(), b.x_t1.begin(), b.x_t1.end());
        got_source.insert(got_source.end(), b.source.begin(), b.source.end());
      }
    saved = ranks[0]->state();
  }
  EXPECT_EQ(saved.position, 24u);
  LoaderOptions b;
  b.world = 4;
  b.per_worker_batch = 2;
  b.state = saved;
  for (int step = 0; step < 4; ++step)
    for (int r = 0; r < 4; ++r) {
      b.rank = r;
      PairLoader resumed(*mix_, cfg_.data(), b);  // a fresh loader per rank, as after a restart
      for (int k = 0; k < step; ++k) resumed.Next();
      const auto batch = resumed.Next();
      got.insert(got.end(), batch.x_t1.begin(), batch.x_t1.end());
      got_source.insert(got_source.end(), batch.source.begin(), batch.source.end());
    }
  LoaderOptions one;
  one.per_worker_batch = 56;
  one.state.seed = 3;
  Batch straight;
  BuildBatch(*mix_, cfg_.data(), one, 0, &straight);
  EXPECT_EQ(got_source, straight.source);
  EXPECT_TRUE(got == straight.x_t1);
}

TEST_F(MixtureTest, OneSourceIsTheSingleDatasetStream) {
  const sharding::MixtureOrder order({42}, {1.0}, 9);
  for (uint64_t p = 0; p < 200; ++p) EXPECT_EQ(order.At(p).pair, sharding::SampleAt(42, 9, p));
}

}  // namespace
}  // namespace gdlam::data
