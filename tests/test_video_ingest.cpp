// Video ingest: videos written here with cv::VideoWriter, an empty file, a text file named .mp4,
// a file truncated mid-stream, image folders with a broken frame, and action sidecars.
#include <gtest/gtest.h>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include <filesystem>
#include <fstream>

#include "common/error.h"        // UserError
#include "common/npy.h"          // WriteNpy
#include "config/config.h"       // config::LoadFromString
#include "data/episode_store.h"  // EpisodeStore
#include "data/video_ingest.h"   // Ingest

namespace gdlam::data {
namespace {

namespace fs = std::filesystem;

class IngestTest : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = fs::temp_directory_path() / ("gdlam_ingest_" + std::string(
        ::testing::UnitTest::GetInstance()->current_test_info()->name()));
    fs::remove_all(root_);
    fs::create_directories(root_);
    cfg_ = config::LoadFromString("data { image_size: 32 stride: 2 } model { tokenizer { patch_size: 8 } }", "i.pbtxt");
  }
  // A moving square, 80x60 (landscape: letterboxing pads top and bottom).
  static cv::Mat Frame(int i) {
    cv::Mat f(60, 80, CV_8UC3, cv::Scalar(40, 120, 200));
    cv::rectangle(f, cv::Rect(5 + i, 20, 16, 16), cv::Scalar(255, 255, 255), cv::FILLED);
    return f;
  }
  std::string WriteVideo(const std::string& name, int frames, const char* fourcc = "MJPG") {
    const std::string path = (root_ / name).string();
    cv::VideoWriter w(path, cv::CAP_FFMPEG, cv::VideoWriter::fourcc(fourcc[0], fourcc[1], fourcc[2], fourcc[3]), 10,
                      cv::Size(80, 60));
    EXPECT_TRUE(w.isOpened()) << path;
    for (int i = 0; i < frames; ++i) w.write(Frame(i));
    w.release();
    return path;
  }
  std::string Out() const { return (root_ / "out").string(); }
  fs::path root_;
  pb::Config cfg_;
};

TEST_F(IngestTest, Mp4AndAviBecomeLetterboxedEpisodes) {
  const auto mp4 = WriteVideo("a.mp4", 30, "mp4v");
  const auto avi = WriteVideo("b.avi", 20);
  const auto r = Ingest({mp4, avi}, Out(), cfg_, {});
  EXPECT_EQ(r.episodes, 2);
  EXPECT_EQ(r.frames, 50);
  EXPECT_EQ(r.sources_skipped, 0);
  auto store = EpisodeStore::Open(Out());
  EXPECT_EQ(store->height(), 32);
  EXPECT_EQ(store->action_dim(), 0);
  std::vector<uint8_t> f(32 * 32 * 3);
  store->ReadFrame(1, 0, f.data());
  EXPECT_EQ(f[0], 0);                      // top padding is black
  EXPECT_GT(f[(16 * 32 + 30) * 3 + 0], 150);  // BGR (40,120,200) stored as RGB: red first
}

TEST_F(IngestTest, BadFilesAreSkippedByNameAndOthersKept) {
  const auto good = WriteVideo("good.avi", 12);
  const auto empty = (root_ / "empty.mp4").string();
  std::ofstream(empty).close();
  const auto text = (root_ / "text.mp4").string();
  std::ofstream(text) << "this is a text file, not a video\n";
  const auto r = Ingest({empty, good, text, (root_ / "missing.mkv").string()}, Out(), cfg_, {});
  EXPECT_EQ(r.episodes, 1);
  EXPECT_EQ(r.sources_skipped, 3);
  std::string all;
  for (const auto& w : r.warnings) all += w + "\n";
  EXPECT_NE(all.find("empty.mp4"), std::string::npos) << all;
  EXPECT_NE(all.find("text.mp4"), std::string::npos) << all;
  EXPECT_NE(all.find("missing.mkv"), std::string::npos) << all;
  EXPECT_EQ(EpisodeStore::Open(Out())->total_frames(), 12);

  IngestOptions strict;
  strict.strict = true;
  try {
    Ingest({good, text}, (root_ / "strict").string(), cfg_, strict);
    FAIL() << "strict ingest accepted a text file";
  } catch (const UserError& e) {
    EXPECT_NE(std::string(e.what()).find("text.mp4"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(fs::exists(root_ / "strict"));  // nothing half-written
}

TEST_F(IngestTest, TruncatedVideoKeepsWhatDecodes) {
  const auto full = WriteVideo("long.avi", 60);
  const auto cut = (root_ / "cut.avi").string();
  fs::copy_file(full, cut);
  fs::resize_file(cut, fs::file_size(full) / 2);
  const auto r = Ingest({cut}, Out(), cfg_, {});
  EXPECT_GT(r.frames, 5);
  EXPECT_LT(r.frames, 60);
  std::string all;
  for (const auto& w : r.warnings) all += w + "\n";
  EXPECT_NE(all.find("cut.avi"), std::string::npos) << "a truncated file must be reported: " << all;
}

TEST_F(IngestTest, ImageFolderSplitsAtUndecodableFrame) {
  const auto dir = root_ / "frames";
  fs::create_directories(dir);
  for (int i = 0; i < 9; ++i) {
    const auto p = dir / cv::format("%03d.png", i);
    if (i == 4) std::ofstream(p) << "broken";
    else cv::imwrite(p.string(), Frame(i));
  }
  const auto r = Ingest({dir.string()}, Out(), cfg_, {});
  EXPECT_EQ(r.episodes, 2);  // frames 0-3 and 5-8, not stitched across the gap
  EXPECT_EQ(r.failed_frames, 1);
  auto store = EpisodeStore::Open(Out());
  EXPECT_EQ(store->episodes()[0].num_frames, 4);
  EXPECT_NE(store->episodes()[1].source.find("frames 5..8"), std::string::npos) << store->episodes()[1].source;
}

TEST_F(IngestTest, TooShortIsSkippedWithAMessage) {
  const auto two = WriteVideo("two.avi", 2);  // stride 2 needs 3 frames
  const auto ok = WriteVideo("ok.avi", 8);
  const auto r = Ingest({two, ok}, Out(), cfg_, {});
  EXPECT_EQ(r.episodes, 1);
  EXPECT_EQ(r.short_pieces, 1);
  EXPECT_THROW(Ingest({two}, (root_ / "none").string(), cfg_, {}), UserError);
}

TEST_F(IngestTest, ActionSidecarsCsvAndNpy) {
  const auto a = WriteVideo("a.avi", 6);
  {
    std::ofstream csv(root_ / "a.actions.csv");
    csv << "dx,dy,dz,droll,dpitch,dyaw,gripper\n";
    for (int t = 0; t < 6; ++t) csv << t << ",0,0,0,0,0,1\n";
  }
  const auto b = WriteVideo("b.avi", 5);
  std::vector<float> acts(5 * 7, 0.5f);
  WriteNpy((root_ / "b.actions.npy").string(), {5, 7}, acts.data());
  const auto r = Ingest({a, b}, Out(), cfg_, {});
  EXPECT_EQ(r.episodes, 2);
  EXPECT_TRUE(r.warnings.empty()) << r.warnings.front();  // one row per frame is the normal case
  IngestOptions strict;
  strict.strict = true;
  EXPECT_EQ(Ingest({a, b}, (root_ / "strict").string(), cfg_, strict).episodes, 2);
  auto store = EpisodeStore::Open(Out());
  ASSERT_EQ(store->action_dim(), 7);
  EXPECT_EQ(store->actions(0)[3 * 7], 3.0f);
  EXPECT_EQ(store->actions(1)[0], 0.5f);

  // A sidecar with too few rows names itself and its source is skipped.
  const auto c = WriteVideo("c.avi", 6);
  std::ofstream(root_ / "c.actions.csv") << "1,2,3,4,5,6,7\n";
  const auto r2 = Ingest({a, c}, (root_ / "out2").string(), cfg_, {});
  EXPECT_EQ(r2.episodes, 1);
  std::string all;
  for (const auto& w : r2.warnings) all += w + "\n";
  EXPECT_NE(all.find("c.actions.csv"), std::string::npos) << all;
}

TEST_F(IngestTest, LongVideosAreCutIntoEpisodesWithAlignedActions) {
  const auto v = WriteVideo("long.avi", 25);
  {
    std::ofstream csv(root_ / "long.actions.csv");
    for (int t = 0; t < 25; ++t) csv << t << ",0,0,0,0,0,1\n";
  }
  IngestOptions opt;
  opt.max_episode_frames = 10;
  const auto r = Ingest({v}, Out(), cfg_, opt);
  EXPECT_EQ(r.episodes, 3);  // 10 + 10 + 5, written as they are decoded
  auto store = EpisodeStore::Open(Out());
  ASSERT_EQ(store->episodes().size(), 3u);
  EXPECT_EQ(store->episodes()[2].num_frames, 5);
  EXPECT_EQ(store->actions(1)[0], 10.0f);  // row of source frame 10
  EXPECT_EQ(store->actions(2)[4 * 7], 24.0f);
}

}  // namespace
}  // namespace gdlam::data
