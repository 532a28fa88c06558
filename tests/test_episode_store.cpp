// Episode store (DESIGN 6): HDF5 round trip, atomic writes, and damaged or foreign files reported
// by name without crashing.
#include <gtest/gtest.h>

#include <hdf5.h>

#include <cmath>
#include <filesystem>
#include <fstream>

#include "common/error.h"          // UserError
#include "data/dataset_writer.h"   // DatasetWriter
#include "data/episode_store.h"    // EpisodeStore, EpisodeFileWriter

namespace gdlam::data {
namespace {

namespace fs = std::filesystem;

fs::path TmpDir(const std::string& name) {
  auto d = fs::temp_directory_path() / ("gdlam_store_" + name);
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

Episode MakeEpisode(int64_t T, int H, int W, int seed) {
  Episode ep;
  ep.num_frames = T;
  ep.height = H;
  ep.width = W;
  ep.frames.resize(size_t(T * H * W * 3));
  for (size_t i = 0; i < ep.frames.size(); ++i) ep.frames[i] = uint8_t((i * 7 + size_t(seed) * 13) % 251);
  ep.action_dim = 7;
  for (int64_t t = 0; t < T; ++t)
    for (int a = 0; a < 7; ++a) ep.actions.push_back(float(t + a + seed));
  ep.factor_names = {"f0", "f1"};
  ep.factor_reduce = {"sum", "last"};
  for (int64_t t = 0; t < T * 2; ++t) ep.factors.push_back(float(t) * 0.5f);
  ep.mask_names = {"a", "b"};
  ep.masks.resize(size_t(T * H * W));
  for (size_t i = 0; i < ep.masks.size(); ++i) ep.masks[i] = uint8_t(1 + i % 2);
  ep.fps = 15;
  ep.source = "test seed " + std::to_string(seed);
  ep.split = "id";
  return ep;
}

std::string ErrorOpening(const std::string& path) {
  try {
    EpisodeStore::Open(path);
  } catch (const UserError& e) {
    return e.what();
  }
  return "";
}

TEST(EpisodeStore, RoundTripWithStatistics) {
  for (int chunk : {1, 3}) {  // 1: raw-chunk fast path; 3: HDF5 hyperslab path
    for (int level : {0, 4}) {
      SCOPED_TRACE("chunk " + std::to_string(chunk) + " level " + std::to_string(level));
      const auto dir = TmpDir("rt");
      const auto path = (dir / "e.h5").string();
      const Episode a = MakeEpisode(5, 6, 4, 1), b = MakeEpisode(3, 6, 4, 2);
      EpisodeFileWriter w(path, {chunk, level});
      w.Add(a);
      w.Add(b);
      w.Commit();
      auto store = EpisodeStore::Open(path);
      ASSERT_EQ(store->episodes().size(), 2u);
      EXPECT_EQ(store->height(), 6);
      EXPECT_EQ(store->width(), 4);
      EXPECT_EQ(store->total_frames(), 8);
      const Episode ra = store->ReadEpisode(0), rb = store->ReadEpisode(1);
      EXPECT_EQ(ra.frames, a.frames);
      EXPECT_EQ(rb.frames, b.frames);
      EXPECT_EQ(ra.actions, a.actions);
      EXPECT_EQ(ra.factors, a.factors);
      EXPECT_EQ(ra.masks, a.masks);
      EXPECT_EQ(ra.factor_reduce, a.factor_reduce);
      EXPECT_EQ(store->mask_names(), a.mask_names);
      EXPECT_EQ(store->episodes()[1].source, "test seed 2");
      EXPECT_DOUBLE_EQ(store->episodes()[0].fps, 15);
      // Column 0 holds t + seed: {1,2,3,4,5} and {2,3,4}: mean 24/8 = 3, squared deviations
      // 4+1+0+1+4 + 1+0+1 = 12, population variance 12/8 = 1.5.
      const auto& st = store->action_stats();
      EXPECT_EQ(st.count, 8);
      EXPECT_NEAR(st.mean[0], 24.0 / 8, 1e-12);
      EXPECT_NEAR(st.std[0], std::sqrt(1.5), 1e-12);
    }
  }
}

TEST(EpisodeStore, UncommittedWriterLeavesNothing) {
  const auto dir = TmpDir("uncommitted");
  {
    EpisodeFileWriter w((dir / "e.h5").string(), {});
    w.Add(MakeEpisode(2, 4, 4, 0));
  }  // destroyed without Commit, as when an exception unwinds
  EXPECT_TRUE(fs::is_empty(dir));
}

TEST(EpisodeStore, TruncatedFileIsNamed) {
  const auto dir = TmpDir("trunc");
  const auto path = (dir / "e.h5").string();
  EpisodeFileWriter w(path, {1, 1});
  w.Add(MakeEpisode(40, 32, 32, 3));
  w.Commit();
  const auto full = fs::file_size(path);
  for (double frac : {0.9, 0.5, 0.1, 0.001}) {
    const auto cut = (dir / "cut.h5").string();
    fs::copy_file(path, cut, fs::copy_options::overwrite_existing);
    fs::resize_file(cut, uintmax_t(double(full) * frac));
    std::string e = ErrorOpening(cut);
    if (e.empty()) {  // metadata survived: the frames must still fail cleanly
      auto s = EpisodeStore::Open(cut);
      std::vector<uint8_t> buf(32 * 32 * 3);
      try {
        for (int64_t t = 0; t < 40; ++t) s->ReadFrame(0, t, buf.data());
      } catch (const UserError& err) {
        e = err.what();
      }
    }
    EXPECT_NE(e.find("cut.h5"), std::string::npos) << "fraction " << frac << ": " << e;
  }
}

TEST(EpisodeStore, ForeignAndDamagedFiles) {
  const auto dir = TmpDir("foreign");
  std::ofstream(dir / "text.h5") << "this is not HDF5";
  EXPECT_NE(ErrorOpening((dir / "text.h5").string()).find("not an HDF5 file"), std::string::npos);

  const auto foreign = (dir / "foreign.h5").string();
  H5Fclose(H5Fcreate(foreign.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT));
  EXPECT_NE(ErrorOpening(foreign).find("not a gdlam episode file"), std::string::npos);

  // A gdlam-looking file whose frames are float32 and one whose episode lacks frames.
  for (const std::string kind : {"dtype", "missing"}) {
    const auto path = (dir / (kind + ".h5")).string();
    {
      EpisodeFileWriter w(path, {});
      w.Add(MakeEpisode(2, 4, 4, 0));
      w.Commit();
    }
    hid_t f = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
    H5Ldelete(f, "episodes/000000/frames", H5P_DEFAULT);
    if (kind == "dtype") {
      hsize_t dims[4] = {2, 4, 4, 3};
      hid_t space = H5Screate_simple(4, dims, nullptr);
      std::vector<float> zeros(2 * 4 * 4 * 3, 0.f);
      hid_t d = H5Dcreate2(f, "episodes/000000/frames", H5T_NATIVE_FLOAT, space, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
      H5Dwrite(d, H5T_NATIVE_FLOAT, H5S_ALL, H5S_ALL, H5P_DEFAULT, zeros.data());
      H5Dclose(d);
      H5Sclose(space);
    }
    H5Fclose(f);
    const auto e = ErrorOpening(path);
    EXPECT_NE(e.find(kind + ".h5"), std::string::npos) << e;
    EXPECT_NE(e.find(kind == "dtype" ? "expected unsigned integer" : "missing dataset 'frames'"), std::string::npos) << e;
  }
  EXPECT_NE(ErrorOpening((dir / "nothing_here").string()).find("no such dataset"), std::string::npos);
}

TEST(EpisodeStore, DatasetWriterReplacesWholeDatasetsOnly) {
  const auto root = TmpDir("writer");
  const auto out = (root / "ds").string();
  {
    DatasetWriter w(out, 2, {});
    for (int i = 0; i < 5; ++i) w.Add(MakeEpisode(3, 4, 4, i));
    EXPECT_EQ(w.Commit(), 3);  // 2 + 2 + 1
  }
  EXPECT_EQ(EpisodeStore::Open(out)->episodes().size(), 5u);
  {
    DatasetWriter w(out, 2, {});
    w.Add(MakeEpisode(3, 4, 4, 9));
    w.Commit();
  }
  EXPECT_EQ(EpisodeStore::Open(out)->episodes().size(), 1u);  // no stale files from the first run
  {
    DatasetWriter w(out, 2, {});
    w.Add(MakeEpisode(3, 4, 4, 9));
  }  // abandoned: the previous dataset stays intact
  EXPECT_EQ(EpisodeStore::Open(out)->episodes().size(), 1u);
  EXPECT_EQ(std::distance(fs::directory_iterator(root), fs::directory_iterator()), 1);  // no staging left
  std::ofstream(root / "ds" / "notes.txt") << "mine";
  EXPECT_THROW(DatasetWriter(out, 2, {}), UserError);
}

}  // namespace
}  // namespace gdlam::data
