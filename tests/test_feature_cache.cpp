// The frozen-feature cache (issue 11): float16 decoding by hand, tokens equal to the tokenizer's,
// the training loss from the cache equal to the loss from pixels (within the storage rounding),
// every foreign or stale cache refused with the field named, an interrupted precompute
// resuming to the same bytes, and the raw inputs a GPU worker receives (frames as uint8, tokens
// as float16 bits) normalised to the loader's floats.
#include <gtest/gtest.h>

#include <torch/torch.h>

#include <filesystem>
#include <fstream>
#include <iterator>

#include <unistd.h>  // getpid

#include "common/error.h"         // UserError
#include "config/config.h"        // config::Load
#include "data/feature_cache.h"   // FeatureCache
#include "data/mixture.h"         // Mixture
#include "data/pair_loader.h"     // FillPairs
#include "data/synth_world.h"     // WriteSynthDataset
#include "model/gdlam_model.h"     // GdlamModel
#include "worker/device_inputs.h" // NormalizeFrames, SendBatch
#include "worker/precompute.h"    // Precompute

namespace gdlam {
namespace {

namespace fs = std::filesystem;
const std::string kSrc = GDLAM_SOURCE_DIR;

TEST(FeatureCache, HalfToFloatByHand) {
  EXPECT_EQ(data::HalfToFloat(0x3c00), 1.0f);
  EXPECT_EQ(data::HalfToFloat(0xc000), -2.0f);
  EXPECT_EQ(data::HalfToFloat(0x7bff), 65504.0f);          // largest normal
  EXPECT_EQ(data::HalfToFloat(0x0400), 6.103515625e-05f);  // smallest normal, 2^-14
  EXPECT_EQ(data::HalfToFloat(0x0001), 5.9604644775390625e-08f);  // smallest subnormal, 2^-24
  EXPECT_EQ(data::HalfToFloat(0x3555), 0.333251953125f);
  EXPECT_TRUE(std::isinf(data::HalfToFloat(0x7c00)));
  EXPECT_TRUE(std::isnan(data::HalfToFloat(0x7e00)));
  EXPECT_TRUE(std::signbit(data::HalfToFloat(0x8000)));
  // Every half value agrees with LibTorch's conversion.
  auto bits = torch::arange(0, 65536, torch::kInt32).to(torch::kInt16);
  auto ref = bits.view(torch::kHalf).to(torch::kFloat);
  const int16_t* b = bits.data_ptr<int16_t>();
  const float* r = ref.data_ptr<float>();
  for (int i = 0; i < 65536; ++i) {
    const float v = data::HalfToFloat(uint16_t(b[i]));
    if (std::isnan(r[i])) EXPECT_TRUE(std::isnan(v)) << i;
    else ASSERT_EQ(v, r[i]) << "bits " << i;
  }
}

class CacheTest : public ::testing::Test {
 protected:
  void SetUp() override {
    cfg_ = config::Load(kSrc + "/configs/smoke.pbtxt",
                        {"synth.num_episodes=5", "synth.episode_length=7", "data.episodes_per_file=2", "data.stride=2"});
    root_ = fs::temp_directory_path() / ("gdlam_cache_" + std::to_string(::getpid()));
    fs::remove_all(root_);
    data_ = (root_ / "data").string();
    data::WriteSynthDataset(cfg_, data_, data::SynthSplit::kId);
    store_ = data::EpisodeStore::Open(data_);
    model_ = Model(cfg_);
  }
  void TearDown() override { fs::remove_all(root_); }
  static model::GdlamModel Model(const pb::Config& cfg) {
    torch::manual_seed(int64_t(cfg.train().seed()));  // as the trainer and gdlam precompute build it
    return model::GdlamModel(cfg);
  }
  std::string Precompute(const std::string& name, bool float32, worker::PrecomputeSummary* s = nullptr) {
    const std::string out = (root_ / name).string();
    auto r = worker::Precompute(*model_, cfg_, *store_, {out, float32, 3, 0, 1});
    if (s) *s = r;
    return out;
  }
  std::vector<float> AllTokens(const data::FeatureCache& c) const {
    std::vector<float> all;
    std::vector<float> one(size_t(c.tokens() * c.dim()));
    for (size_t e = 0; e < store_->episodes().size(); ++e)
      for (int64_t t = 0; t < store_->episodes()[e].num_frames; ++t) {
        c.ReadTokens(int(e), t, one.data());
        all.insert(all.end(), one.begin(), one.end());
      }
    return all;
  }
  pb::Config cfg_;
  fs::path root_;
  std::string data_;
  std::unique_ptr<data::EpisodeStore> store_;
  model::GdlamModel model_{nullptr};
};

TEST_F(CacheTest, TokensAreTheTokenizersWithinTheStorageRounding) {
  const auto id = worker::FeatureIdentityOf(*model_, cfg_);
  EXPECT_EQ(data::StoreFiles(*store_).size(), 3u);  // 5 episodes, 2 per file
  for (bool float32 : {false, true}) {
    SCOPED_TRACE(float32 ? "float32" : "float16");
    auto cache = data::FeatureCache::Open(Precompute(float32 ? "f32" : "f16", float32), *store_, id);
    EXPECT_EQ(cache->float16(), !float32);
    const data::PairIndex pairs(*store_, 2);
    data::Batch b;
    data::FillPairs(*store_, pairs, cfg_.data(), {0, 6, 11, 20}, &b, cache.get());
    const int64_t B = b.size, S = b.height, P = cache->tokens(), D = cache->dim();
    torch::NoGradGuard no_grad;
    model_->eval();
    auto x = torch::from_blob(b.x_t.data(), {B, 3, S, S}, torch::kFloat);
    const auto want = model_->Tokenize(x);
    const auto got = torch::from_blob(b.u_t.data(), {B, P, D}, torch::kFloat);
    // float16 keeps 11 significant bits: rounding at most 2^-11 of each value. Both ways also
    // differ by float32 rounding (the tokenizer ran on other batches): 1e-5 of the largest value.
    const auto err = (got - want).abs() - (float32 ? 0.0 : std::ldexp(1.0, -11)) * want.abs();
    EXPECT_LE(err.max().item<double>(), 1e-5 * want.abs().max().item<double>());
  }
}

TEST_F(CacheTest, TrainingLossFromTheCacheIsTheLossFromPixels) {
  const auto id = worker::FeatureIdentityOf(*model_, cfg_);
  for (bool float32 : {false, true}) {
    SCOPED_TRACE(float32 ? "float32" : "float16");
    auto cache = data::FeatureCache::Open(Precompute(float32 ? "f32" : "f16", float32), *store_, id);
    const data::PairIndex pairs(*store_, 2);
    data::Batch b;
    data::FillPairs(*store_, pairs, cfg_.data(), {1, 4, 9, 13, 17, 22}, &b, cache.get());
    const int64_t B = b.size, S = b.height, P = cache->tokens(), D = cache->dim();
    auto x_t = torch::from_blob(b.x_t.data(), {B, 3, S, S}, torch::kFloat);
    auto x_t1 = torch::from_blob(b.x_t1.data(), {B, 3, S, S}, torch::kFloat);
    auto u_t = torch::from_blob(b.u_t.data(), {B, P, D}, torch::kFloat);
    auto u_t1 = torch::from_blob(b.u_t1.data(), {B, P, D}, torch::kFloat);
    model::LossWeights w;
    w.beta_kl = 1e-3, w.lambda_mx = 0.1, w.lambda_gs = 0.05, w.lambda_ge = 0.05, w.lambda_orth = 0.1;
    torch::manual_seed(4);
    const auto& mc = cfg_.model();
    model::StepNoise noise{torch::randn({B, mc.num_groups(), mc.tokens_per_group(), mc.latent_dim()}), torch::rand({B}), {}};
    model_->train();
    const auto pixels = model_->Forward(x_t, x_t1, w, 0.1, noise);
    const auto cached = model_->Forward(x_t, x_t1, w, 0.1, noise, u_t, u_t1);
    const double a = pixels.loss.total.item<double>(), c = cached.loss.total.item<double>();
    // The tokens differ by at most 2^-11 relative (float16), and the loss by less than that share
    // (measured: 1e-7 relative; the l2 normalisation and LayerNorm after the tokenizer absorb most).
    const double tol = float32 ? 1e-6 : std::ldexp(1.0, -11);
    EXPECT_NEAR(c, a, std::abs(a) * tol);
    EXPECT_NEAR(cached.loss.pixel_mse.item<double>(), pixels.loss.pixel_mse.item<double>(),
                std::abs(pixels.loss.pixel_mse.item<double>()) * tol);
  }
}

// What a CUDA worker's loader sends (worker/device_inputs.h): uint8 frames and float16 token bits
// become, on the device, exactly the floats the loader makes for a CPU worker.
TEST(DeviceInputs, NormalizeFramesIsNormalizeFrameBitForBit) {
  torch::manual_seed(7);
  const int64_t N = 3, H = 5, W = 7;
  const auto rgb = torch::randint(0, 256, {N, H, W, 3}, torch::kInt32).to(torch::kByte);
  rgb[0][0][0][0] = 0, rgb[0][0][0][1] = 255;  // both ends
  for (auto normalize : {pb::DataConfig::IMAGENET, pb::DataConfig::UNIT}) {
    std::vector<float> want(size_t(N * 3 * H * W));
    for (int64_t n = 0; n < N; ++n)
      data::NormalizeFrame(rgb[n].contiguous().data_ptr<uint8_t>(), int(H), int(W), normalize,
                           want.data() + size_t(n * 3 * H * W));
    const auto got = worker::NormalizeFrames(rgb, normalize);
    ASSERT_EQ(got.sizes(), (std::vector<int64_t>{N, 3, H, W}));
    EXPECT_TRUE(torch::equal(got, torch::from_blob(want.data(), {N, 3, H, W}, torch::kFloat)))
        << pb::DataConfig::Normalize_Name(normalize);
  }
}

TEST_F(CacheTest, RawBatchesSentToTheDeviceAreTheLoadersFloats) {
  const auto id = worker::FeatureIdentityOf(*model_, cfg_);
  auto cfg = cfg_;
  cfg.mutable_data()->set_path(data_);
  const auto sources = data::Mixture::Open(cfg.data());
  for (bool float32 : {false, true}) {
    SCOPED_TRACE(float32 ? "float32" : "float16");
    auto cache = data::FeatureCache::Open(Precompute(float32 ? "f32" : "f16", float32), *store_, id);
    data::LoaderOptions lo;
    lo.per_worker_batch = 4;
    lo.cache = cache.get();
    data::Batch floats, raw;
    data::BuildBatch(*sources, cfg.data(), lo, 1, &floats);
    lo.raw_inputs = true;
    data::BuildBatch(*sources, cfg.data(), lo, 1, &raw);
    const int64_t P = cache->tokens(), D = cache->dim();
    EXPECT_TRUE(raw.x_t.empty() && raw.x_t1.empty());
    EXPECT_EQ(raw.rgb_t.size(), size_t(4 * raw.height * raw.width * 3));
    EXPECT_EQ(raw.h_t.size(), float32 ? 0u : size_t(4 * P * D)) << "float16 tokens go as their bits";
    EXPECT_EQ(raw.u_t.empty(), !float32);
    EXPECT_EQ(raw.pair, floats.pair);
    const auto a = worker::SendBatch(floats, P, D, cfg.data().normalize(), torch::kCPU);
    const auto b = worker::SendBatch(raw, P, D, cfg.data().normalize(), torch::kCPU);
    EXPECT_TRUE(torch::equal(a.x_t, b.x_t));
    EXPECT_TRUE(torch::equal(a.x_t1, b.x_t1));
    EXPECT_TRUE(torch::equal(a.u_t, b.u_t));
    EXPECT_TRUE(torch::equal(a.u_t1, b.u_t1));
    EXPECT_EQ(b.u_t.scalar_type(), torch::kFloat);
  }
}

TEST_F(CacheTest, ForeignStaleOrIncompleteCachesAreRefused) {
  const auto id = worker::FeatureIdentityOf(*model_, cfg_);
  const std::string dir = Precompute("f16", false);
  auto refused = [&](const data::FeatureIdentity& other, const std::string& says) {
    try {
      data::FeatureCache::Open(dir, *store_, other);
      ADD_FAILURE() << "accepted; expected a refusal naming " << says;
    } catch (const UserError& e) {
      EXPECT_NE(std::string(e.what()).find(says), std::string::npos) << e.what();
    }
  };
  // Another tokenizer: the random weights of another train.seed.
  auto other_cfg = cfg_;
  other_cfg.mutable_train()->set_seed(cfg_.train().seed() + 1);
  auto other_model = Model(other_cfg);
  refused(worker::FeatureIdentityOf(*other_model, other_cfg), "tokenizer_hash");
  auto id2 = id;
  id2.image_size = 32;
  refused(id2, "image_size");
  id2 = id;
  id2.normalize = "UNIT";
  refused(id2, "normalize");
  id2 = id;
  id2.tokenizer_kind = id.tokenizer_kind == "PATCH" ? "DINOV2" : "PATCH";
  refused(id2, "tokenizer_kind");
  // Another dataset of the same file names: one more frame per episode.
  {
    auto c2 = cfg_;
    c2.mutable_synth()->set_episode_length(8);
    const std::string other = (root_ / "other").string();
    data::WriteSynthDataset(c2, other, data::SynthSplit::kId);
    auto store2 = data::EpisodeStore::Open(other);
    try {
      data::FeatureCache::Open(dir, *store2, id);
      ADD_FAILURE() << "a cache of another dataset was accepted";
    } catch (const UserError& e) {
      const std::string m = e.what();
      EXPECT_TRUE(m.find("source_bytes") != std::string::npos || m.find("frame counts") != std::string::npos) << m;
    }
    // precompute never overwrites a shard made for other frames
    EXPECT_THROW(worker::Precompute(*model_, c2, *store2, {dir, false, 3, 0, 1}), UserError);
  }
  // A missing shard.
  fs::remove(data::FeatureShardPath(dir, data::StoreFiles(*store_)[1].path));
  refused(id, "no shard");
  EXPECT_THROW(data::FeatureCache::Open((root_ / "none").string(), *store_, id), UserError);
}

TEST_F(CacheTest, InterruptedPrecomputeResumesToTheSameBytes) {
  worker::PrecomputeSummary s;
  const std::string dir = Precompute("f16", false, &s);
  EXPECT_EQ(s.written, 3);
  EXPECT_EQ(s.frames, 5 * 7);
  const auto files = data::StoreFiles(*store_);
  const std::string shard = data::FeatureShardPath(dir, files[2].path);
  auto bytes = [](const std::string& p) {
    std::ifstream f(p, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(f), {});
  };
  const std::string whole = bytes(shard);
  const auto id = worker::FeatureIdentityOf(*model_, cfg_);
  const auto before = AllTokens(*data::FeatureCache::Open(dir, *store_, id));
  // An interruption: the last shard never committed, a temporary left behind.
  fs::remove(shard);
  std::ofstream(shard + ".tmp-crashed") << "partial";
  Precompute("f16", false, &s);
  EXPECT_EQ(s.written, 1);
  EXPECT_EQ(s.skipped, 2);
  EXPECT_EQ(s.frames, 7);  // only the missing shard's episode
  EXPECT_EQ(bytes(shard), whole);
  EXPECT_EQ(AllTokens(*data::FeatureCache::Open(dir, *store_, id)), before);
  // A rerun with nothing to do.
  Precompute("f16", false, &s);
  EXPECT_EQ(s.written, 0);
  EXPECT_EQ(s.skipped, 3);
  // Two ranks split the shards: rank 1 of 2 takes files 1 (and not 0, 2).
  const std::string split = (root_ / "split").string();
  auto r1 = worker::Precompute(*model_, cfg_, *store_, {split, false, 3, 1, 2});
  EXPECT_EQ(r1.shards, 1);
  EXPECT_TRUE(fs::exists(data::FeatureShardPath(split, files[1].path)));
  EXPECT_FALSE(fs::exists(data::FeatureShardPath(split, files[0].path)));
  EXPECT_EQ(bytes(data::FeatureShardPath(split, files[1].path)), bytes(data::FeatureShardPath(dir, files[1].path)));
}

}  // namespace
}  // namespace gdlam
