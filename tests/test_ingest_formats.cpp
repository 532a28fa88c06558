// Real dataset formats (issue 12): TFRecord framing, robomimic/LIBERO HDF5, RLDS TFRecord shards
// and LeRobot v2 folders, each written here with the project's own writers in the published
// layout, read back frame for frame and action for action, and every damage case named and
// skipped (or thrown when strict).
#include <gtest/gtest.h>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include <filesystem>
#include <fstream>
#include <map>

#include "common/error.h"            // UserError
#include "common/npy.h"              // WriteNpy
#include "common/tfrecord.h"         // TfRecordReader, WriteTfRecord, MaskedCrc32c
#include "config/config.h"           // config::LoadFromString
#include "data/episode_store.h"      // EpisodeStore
#include "data/ingest_lerobot.h"     // IngestLerobot, WriteLerobot
#include "data/ingest_rlds.h"        // IngestRlds, WriteRlds
#include "data/ingest_robomimic.h"   // IngestRobomimic, WriteRobomimic
#include "proto/tf_example.pb.h"     // tfex::Example

namespace gdlam::data {
namespace {

namespace fs = std::filesystem;

class FormatTest : public ::testing::Test {
 public:
  // A 16x16 RGB frame that differs per (episode, t) in every pixel.
  static std::vector<uint8_t> Rgb(int e, int t) {
    std::vector<uint8_t> f(16 * 16 * 3);
    for (size_t i = 0; i < f.size(); ++i) f[i] = uint8_t((i * 7 + size_t(e) * 31 + size_t(t) * 13) % 251);
    return f;
  }

 protected:
  void SetUp() override {
    root_ = fs::temp_directory_path() / ("gdlam_formats_" + std::string(
        ::testing::UnitTest::GetInstance()->current_test_info()->name()));
    fs::remove_all(root_);
    fs::create_directories(root_);
    cfg_ = config::LoadFromString("data { image_size: 16 stride: 1 episodes_per_file: 3 } "
                                  "model { tokenizer { patch_size: 8 } }", "f.pbtxt");
  }
  std::string Path(const std::string& name) const { return (root_ / name).string(); }
  static std::vector<uint8_t> Frame(const EpisodeStore& s, int e, int64_t t) {
    std::vector<uint8_t> f(size_t(s.height()) * size_t(s.width()) * 3);
    s.ReadFrame(e, t, f.data());
    return f;
  }
  static std::string Attr(const EpisodeInfo& info, const std::string& key) {
    for (const auto& [k, v] : info.attributes)
      if (k == key) return v;
    return "(none)";
  }
  static void Flip(const std::string& path, uint64_t offset) {
    std::fstream f(path, std::ios::in | std::ios::out | std::ios::binary);
    f.seekg(std::streamoff(offset));
    char c;
    f.get(c);
    f.seekp(std::streamoff(offset));
    f.put(char(c ^ 0x5a));
  }
  fs::path root_;
  pb::Config cfg_;
};

// ---------------------------------------------------------------------------------------------
// TFRecord

TEST_F(FormatTest, TfRecordMaskedCrcAndDamage) {
  // CRC-32C("123456789") = 0xE3069283; masked: rotate right by 15, add 0xa282ead8.
  EXPECT_EQ(MaskedCrc32c("123456789", 9), 0xC78AB0E5u);
  const auto path = Path("r.tfrecord");
  {
    std::ofstream out(path, std::ios::binary);
    for (const char* r : {"first", "second record", "third"}) WriteTfRecord(out, r);
  }
  auto read_all = [&](std::vector<TfRecordReader::Status>* st) {
    TfRecordReader r(path);
    std::vector<std::string> got;
    std::string rec;
    for (TfRecordReader::Status s; (s = r.Next(&rec)) != TfRecordReader::Status::kEnd;) {
      st->push_back(s);
      if (s == TfRecordReader::Status::kOk) got.push_back(rec);
      if (s == TfRecordReader::Status::kBadLength || s == TfRecordReader::Status::kTruncated) break;
    }
    return got;
  };
  std::vector<TfRecordReader::Status> st;
  EXPECT_EQ(read_all(&st), (std::vector<std::string>{"first", "second record", "third"}));
  // Record 1 starts at 16 + 5 = 21; its data at 33. A flipped data byte loses that record only.
  const std::string clean = path + ".clean";
  fs::copy_file(path, clean);
  Flip(path, 33 + 3);
  st.clear();
  EXPECT_EQ(read_all(&st), (std::vector<std::string>{"first", "third"}));
  EXPECT_EQ(st[1], TfRecordReader::Status::kBadData);
  // A flipped length byte loses the framing.
  fs::copy_file(clean, path, fs::copy_options::overwrite_existing);
  Flip(path, 21 + 2);
  st.clear();
  EXPECT_EQ(read_all(&st), (std::vector<std::string>{"first"}));
  EXPECT_EQ(st.back(), TfRecordReader::Status::kBadLength);
  // Cut inside record 2.
  fs::copy_file(clean, path, fs::copy_options::overwrite_existing);
  fs::resize_file(path, fs::file_size(path) - 6);
  st.clear();
  EXPECT_EQ(read_all(&st), (std::vector<std::string>{"first", "second record"}));
  EXPECT_EQ(st.back(), TfRecordReader::Status::kTruncated);
}

// ---------------------------------------------------------------------------------------------
// robomimic / LIBERO

RobomimicDemo Demo(int k, int frames) {
  RobomimicDemo d;
  d.name = "demo_" + std::to_string(k);
  d.num_frames = frames;
  d.height = d.width = 16;
  d.action_dim = 7;
  for (const char* cam : {"agentview_image", "robot0_eye_in_hand_image"}) {
    auto& v = d.cameras[cam];
    for (int t = 0; t < frames; ++t) {
      auto f = FormatTest::Rgb(k + (cam[0] == 'r' ? 100 : 0), t);
      v.insert(v.end(), f.begin(), f.end());
    }
  }
  for (int t = 0; t < frames; ++t)
    for (int a = 0; a < 7; ++a) d.actions.push_back(0.1 * k + 0.01 * t - 0.001 * a + 1e-9);
  return d;
}

TEST_F(FormatTest, RobomimicRoundTripInDemoOrder) {
  std::vector<RobomimicDemo> demos;
  for (int k = 0; k <= 10; ++k) demos.push_back(Demo(k, 3 + k % 4));
  std::map<std::string, std::vector<std::string>> masks = {{"train", {}}, {"valid", {"demo_10", "demo_2"}}};
  for (int k = 0; k <= 10; ++k)
    if (k != 2 && k != 10) masks["train"].push_back("demo_" + std::to_string(k));
  const auto file = Path("lift.hdf5");
  WriteRobomimic(file, demos, R"({"env_name": "Lift", "type": 1})", masks);

  const auto r = IngestRobomimic({file}, Path("out"), cfg_, {}, {});
  EXPECT_EQ(r.episodes, 11);
  EXPECT_EQ(r.items_skipped, 0);
  auto store = EpisodeStore::Open(Path("out"));
  ASSERT_EQ(store->episodes().size(), 11u);
  EXPECT_EQ(store->action_dim(), 7);
  for (int k = 0; k <= 10; ++k) {  // numeric order: demo_10 last, not after demo_1
    const auto& info = store->episodes()[size_t(k)];
    EXPECT_EQ(Attr(info, "demo"), "demo_" + std::to_string(k));
    EXPECT_EQ(Attr(info, "camera"), "agentview_image");  // the first camera listed
    EXPECT_EQ(Attr(info, "env_args"), R"({"env_name": "Lift", "type": 1})");
    EXPECT_EQ(Attr(info, "total"), std::to_string(3 * 11 + 0 + 1 + 2 + 3 + 0 + 1 + 2 + 3 + 0 + 1 + 2));
    ASSERT_EQ(info.num_frames, 3 + k % 4);
    for (int t = 0; t < info.num_frames; ++t) {
      EXPECT_EQ(Frame(*store, k, t), Rgb(k, t)) << "demo " << k << " frame " << t;
      for (int a = 0; a < 7; ++a)
        EXPECT_EQ(store->actions(k)[size_t(t) * 7 + size_t(a)], float(demos[size_t(k)].actions[size_t(t) * 7 + size_t(a)]));
    }
  }
  // --split valid reads the mask's demos, in the file's order; --camera picks the wrist camera.
  RobomimicOptions valid;
  valid.split = "valid";
  valid.camera = "robot0_eye_in_hand_image";
  IngestRobomimic({file}, Path("valid"), cfg_, valid, {});
  auto v = EpisodeStore::Open(Path("valid"));
  ASSERT_EQ(v->episodes().size(), 2u);
  EXPECT_EQ(Attr(v->episodes()[0], "demo"), "demo_2");
  EXPECT_EQ(Attr(v->episodes()[1], "demo"), "demo_10");
  EXPECT_EQ(Frame(*v, 1, 2), Rgb(110, 2));
}

TEST_F(FormatTest, RobomimicDamageIsNamedAndSkipped) {
  std::vector<RobomimicDemo> demos;
  for (int k = 0; k < 6; ++k) demos.push_back(Demo(k, 5));
  demos[3].action_dim = 0;  // no actions dataset
  demos[3].actions.clear();
  demos[4].actions.resize(4 * 7);  // 4 action rows for 5 frames
  demos[5].cameras.erase("agentview_image");
  const auto good = Path("good.hdf5");
  WriteRobomimic(good, demos, "{}", {});
  // A truncated copy, a text file, a file that is HDF5 but not robomimic.
  const auto cut = Path("cut.hdf5");
  fs::copy_file(good, cut);
  fs::resize_file(cut, fs::file_size(cut) / 2);
  std::ofstream(Path("notes.hdf5")) << "not hdf5\n";
  const auto r = IngestRobomimic({good, cut, Path("notes.hdf5"), Path("missing.hdf5")}, Path("out"), cfg_, {}, {});
  EXPECT_EQ(r.sources, 4);
  EXPECT_EQ(r.sources_skipped, 3);            // cut, notes, missing
  EXPECT_EQ(r.episodes, 3);                   // demos 0, 1, 2
  EXPECT_EQ(r.skipped.at("missing key"), 2);  // demo_3 actions, demo_5 camera
  EXPECT_EQ(r.skipped.at("bad shape"), 1);    // demo_4
  EXPECT_EQ(r.skipped.at("not HDF5"), 1);
  EXPECT_EQ(r.skipped.at("missing file"), 1);
  EXPECT_EQ(r.skipped.count("truncated file") + r.skipped.count("damaged file"), 1u);
  bool named = false;
  for (const auto& w : r.warnings) named = named || w.find("data/demo_3: no 'actions'") != std::string::npos;
  EXPECT_TRUE(named);
  IngestOptions strict;
  strict.strict = true;
  EXPECT_THROW(IngestRobomimic({good}, Path("strict"), cfg_, {}, strict), UserError);
  EXPECT_FALSE(fs::exists(Path("strict")));
}

// ---------------------------------------------------------------------------------------------
// RLDS

std::vector<RldsEpisode> RldsEpisodes(int n) {
  std::vector<RldsEpisode> eps;
  for (int e = 0; e < n; ++e) {
    RldsEpisode ep;
    ep.action_dim = 7;
    for (int t = 0; t < 5 + e; ++t) {
      const auto rgb = FormatTest::Rgb(e, t);
      cv::Mat bgr;
      cv::cvtColor(cv::Mat(16, 16, CV_8UC3, const_cast<uint8_t*>(rgb.data())), bgr, cv::COLOR_RGB2BGR);
      std::vector<uint8_t> png;
      cv::imencode(".png", bgr, png);
      ep.images.emplace_back(png.begin(), png.end());
      for (int a = 0; a < 7; ++a) ep.actions.push_back(float(e) - 0.5f * float(t) + 0.25f * float(a));
    }
    ep.file_path = "/data/raw/traj" + std::to_string(e) + ".pkl";
    eps.push_back(ep);
  }
  return eps;
}

TEST_F(FormatTest, RldsRoundTripAcrossShards) {
  const auto eps = RldsEpisodes(5);
  const auto dir = Path("bridge/1.0.0");
  WriteRlds(dir, "bridge", eps, 2, "image_0", "png", 16, 16);
  EXPECT_TRUE(fs::exists(dir + "/bridge-train.tfrecord-00001-of-00002"));
  const auto r = IngestRlds({dir}, Path("out"), cfg_, {}, {});
  EXPECT_EQ(r.episodes, 5);
  EXPECT_EQ(r.sources, 2);
  EXPECT_TRUE(r.skipped.empty());
  auto store = EpisodeStore::Open(Path("out"));
  ASSERT_EQ(store->action_dim(), 7);
  // Shard 0 holds episodes 0, 2, 4; shard 1 holds 1, 3.
  const int order[5] = {0, 2, 4, 1, 3};
  for (int i = 0; i < 5; ++i) {
    const int e = order[i];
    const auto& info = store->episodes()[size_t(i)];
    EXPECT_EQ(Attr(info, "file_path"), eps[size_t(e)].file_path);
    EXPECT_EQ(Attr(info, "image_key"), "steps/observation/image_0");
    ASSERT_EQ(info.num_frames, 5 + e);
    for (int t = 0; t < 5 + e; ++t) EXPECT_EQ(Frame(*store, i, t), Rgb(e, t)) << "episode " << e << " step " << t;
    EXPECT_EQ(store->actions(i), eps[size_t(e)].actions);
  }
}

TEST_F(FormatTest, RldsDamageIsNamedAndSkipped) {
  auto eps = RldsEpisodes(6);
  eps[2].images[3] = "not an image";  // undecodable: episode split at step 3
  const auto dir = Path("ds");
  WriteRlds(dir, "ds", eps, 2, "image", "png", 16, 16);
  const auto shard0 = dir + "/ds-train.tfrecord-00000-of-00002", shard1 = dir + "/ds-train.tfrecord-00001-of-00002";
  // Shard 0 holds episodes 0, 2, 4. Damage the data of its first record; append a record that
  // lacks the image key.
  {
    TfRecordReader r(shard0);
    std::string rec;
    r.Next(&rec);
  }
  Flip(shard0, 12 + 40);
  {
    tfex::Example ex;
    (*ex.mutable_features()->mutable_feature())["steps/action"].mutable_float_list()->add_value(1.f);
    std::ofstream out(shard0, std::ios::binary | std::ios::app);
    WriteTfRecord(out, ex.SerializeAsString());
  }
  // Shard 1 (episodes 1, 3, 5) is cut inside its last record.
  fs::resize_file(shard1, fs::file_size(shard1) - 100);
  const auto r = IngestRlds({dir}, Path("out"), cfg_, {}, {});
  EXPECT_EQ(r.skipped.at("bad CRC"), 1);
  EXPECT_EQ(r.skipped.at("missing key"), 1);
  EXPECT_EQ(r.skipped.at("truncated shard"), 1);
  EXPECT_EQ(r.skipped.at("undecodable image"), 1);
  EXPECT_EQ(r.failed_frames, 1);
  // Read: episode 2 as two pieces (steps 0-2, 4-6), 4, 1, 3.
  EXPECT_EQ(r.episodes, 5);
  auto store = EpisodeStore::Open(Path("out"));
  EXPECT_EQ(store->episodes()[0].source, shard0 + ": record 1 frames 0..2");
  EXPECT_EQ(store->episodes()[1].source, shard0 + ": record 1 frames 4..6");
  EXPECT_EQ(Frame(*store, 1, 0), Rgb(2, 4));
  EXPECT_EQ(store->actions(1)[0], eps[2].actions[4 * 7]);
  bool named = false;
  for (const auto& w : r.warnings) named = named || w.find(shard0 + ": record 3 at byte") != std::string::npos ||
                                            w.find(shard0 + ": record 3: no") != std::string::npos;
  EXPECT_TRUE(named);
  IngestOptions strict;
  strict.strict = true;
  EXPECT_THROW(IngestRlds({dir}, Path("strict"), cfg_, {}, strict), UserError);
  // A directory without its metadata is skipped by name beside a good one, and fails when strict.
  fs::create_directories(Path("empty"));
  const auto both = IngestRlds({Path("empty"), dir}, Path("both"), cfg_, {}, {});
  EXPECT_EQ(both.skipped.at("damaged dataset"), 1);
  EXPECT_EQ(both.episodes, r.episodes);
  EXPECT_THROW(IngestRlds({Path("empty")}, Path("x"), cfg_, {}, strict), UserError);
  // Malformed metadata (a name that is a number, a shape that is not) is a UserError too.
  fs::create_directories(Path("odd"));
  std::ofstream(Path("odd/dataset_info.json")) << R"({"name": 3})";
  std::ofstream(Path("odd/features.json")) << "{}";
  EXPECT_THROW(IngestRlds({Path("odd")}, Path("x"), cfg_, {}, strict), UserError);
  std::ofstream(Path("odd/dataset_info.json")) << R"({"name": "odd"})";
  std::ofstream(Path("odd/features.json"))
      << R"({"featuresDict": {"features": {"steps": {"sequence": {"feature": {"featuresDict": {"features": {)"
      << R"("image": {"image": {"shape": {"dimensions": ["x", "16", "3"]}}}}}}}}}}})";
  EXPECT_THROW(IngestRlds({Path("odd")}, Path("x"), cfg_, {}, strict), UserError);
}

// ---------------------------------------------------------------------------------------------
// LeRobot v2

TEST_F(FormatTest, LerobotRoundTripAndDamage) {
  std::vector<LerobotEpisode> eps;
  for (int e = 0; e < 4; ++e) {
    LerobotEpisode ep;
    ep.action_dim = 6;
    ep.task = "pick the cube";
    for (int t = 0; t < 8; ++t) {
      cv::Mat f(32, 32, CV_8UC3, cv::Scalar(40 * e, 100, 200));
      cv::rectangle(f, cv::Rect(2 + 2 * t, 8, 10, 10), cv::Scalar(255, 255, 255), cv::FILLED);
      ep.frames.emplace_back(f.data, f.data + f.total() * 3);
      for (int a = 0; a < 6; ++a) ep.actions.push_back(float(e * 10 + t) + 0.5f * float(a));
    }
    eps.push_back(ep);
  }
  const auto root = Path("aloha");
  WriteLerobot(root, eps, "observation.images.top", 32, 32, 50);
  auto cfg = cfg_;
  cfg.mutable_data()->set_image_size(32);
  {
    const auto r = IngestLerobot({root}, Path("out"), cfg, {}, {});
    EXPECT_EQ(r.episodes, 4);
    EXPECT_TRUE(r.skipped.empty());
    auto store = EpisodeStore::Open(Path("out"));
    ASSERT_EQ(store->action_dim(), 6);
    for (int e = 0; e < 4; ++e) {
      EXPECT_EQ(store->episodes()[size_t(e)].fps, 50);
      EXPECT_EQ(Attr(store->episodes()[size_t(e)], "tasks"), "pick the cube");
      EXPECT_EQ(store->actions(e), eps[size_t(e)].actions);
      // Frame for frame what OpenCV decodes from the same file.
      cv::VideoCapture cap(root + "/videos/chunk-000/observation.images.top/episode_00000" + std::to_string(e) + ".mp4",
                           cv::CAP_FFMPEG);
      cv::Mat f, rgb;
      for (int t = 0; t < 8; ++t) {
        ASSERT_TRUE(cap.read(f));
        cv::cvtColor(f, rgb, cv::COLOR_BGR2RGB);
        EXPECT_EQ(Frame(*store, e, t), std::vector<uint8_t>(rgb.data, rgb.data + rgb.total() * 3)) << e << " " << t;
      }
    }
  }
  // Damage: episode 1's video gone, episode 2's actions one row short, a garbage jsonl line.
  fs::remove(root + "/videos/chunk-000/observation.images.top/episode_000001.mp4");
  const std::vector<float> short_rows(7 * 6, 0.f);
  WriteNpy(root + "/actions/episode_000002.npy", {7, 6}, short_rows.data());
  std::ofstream(root + "/meta/episodes.jsonl", std::ios::app) << "{not json\n";
  const auto r = IngestLerobot({root}, Path("damaged"), cfg, {}, {});
  EXPECT_EQ(r.episodes, 2);
  EXPECT_EQ(r.skipped.at("missing video"), 1);
  EXPECT_EQ(r.skipped.at("bad actions"), 1);
  EXPECT_EQ(r.skipped.at("bad episode line"), 1);
  // Without the actions folder the same videos are ingested without actions.
  fs::remove_all(root + "/actions");
  const auto free = IngestLerobot({root}, Path("free"), cfg, {}, {});
  EXPECT_EQ(free.episodes, 3);
  EXPECT_EQ(EpisodeStore::Open(Path("free"))->action_dim(), 0);
}

}  // namespace
}  // namespace gdlam::data
