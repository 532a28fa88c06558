#include "data/ingest_robomimic.h"

#include <opencv2/core.hpp>

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <cmath>
#include <set>

#include "common/error.h"     // GDLAM_CHECK, UserError
#include "common/progress.h"  // Progress
#include "common/hdf5_util.h"   // h5::*

namespace gdlam::data {

namespace {

constexpr size_t kMaxAttributeText = 16 << 10;  // longer values (a BDDL file) stay in the source file

// Camera keys of a demo's obs group: uint8 datasets [T, H, W, 3], in the order HDF5 lists them.
std::vector<std::string> Cameras(hid_t obs, const std::string& where) {
  std::vector<std::string> out;
  for (const auto& name : h5::LinkNames(obs, where)) {
    h5::Handle d(H5Dopen2(obs, name.c_str(), H5P_DEFAULT));
    if (!d.valid()) continue;
    h5::Handle type(H5Dget_type(d.get())), space(H5Dget_space(d.get()));
    if (!type.valid() || !space.valid()) continue;
    if (H5Tget_class(type.get()) != H5T_INTEGER || H5Tget_size(type.get()) != 1) continue;
    hsize_t dims[8];
    if (H5Sget_simple_extent_ndims(space.get()) != 4) continue;
    H5Sget_simple_extent_dims(space.get(), dims, nullptr);
    if (dims[3] == 3) out.push_back(name);
  }
  return out;
}

// One file: its data attributes, its demos in order, each read and handed to the sink.
class FileReader {
 public:
  FileReader(const std::string& path, const RobomimicOptions& format, IngestSink* sink, IngestReport* report,
             std::string* camera)
      : path_(path), format_(format), sink_(sink), report_(report), camera_(camera) {}

  // False when the file as a whole cannot be read (reported).
  bool Open() {
    std::error_code ec;
    if (!std::filesystem::is_regular_file(path_, ec)) return Fail("missing file", "no such file");
    if (H5Fis_hdf5(path_.c_str()) <= 0) return Fail("not HDF5", "not an HDF5 file (or its header is damaged)");
    fid_ = h5::Handle(H5Fopen(path_.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT));
    if (!fid_.valid()) return Fail("damaged file", "HDF5 cannot open it (damaged file?)");
    haddr_t eoa = 0;
    hsize_t size = 0;
    if (H5Fget_eoa(fid_.get(), &eoa) >= 0 && H5Fget_filesize(fid_.get(), &size) >= 0 && size < eoa)
      return Fail("truncated file", fmt::format("truncated: the file has {} bytes, its HDF5 metadata expects {}", size, eoa));
    if (H5Lexists(fid_.get(), "data", H5P_DEFAULT) <= 0)
      return Fail("missing key", "no group 'data' (not a robomimic/LIBERO file)");
    data_ = h5::Handle(H5Gopen2(fid_.get(), "data", H5P_DEFAULT));
    if (!data_.valid()) return Fail("damaged file", "cannot open group 'data'");
    try {
      for (const auto& a : h5::AttrNames(data_.get(), path_ + ": data")) {
        std::string v;
        try {
          v = h5::ReadAttrAsText(data_.get(), a, path_ + ": data");
        } catch (const UserError& e) {  // a boolean or compound attribute: metadata only, not kept
          spdlog::info("{}; not kept", e.what());
          continue;
        }
        if (v.size() > kMaxAttributeText) continue;
        attributes_.emplace_back(a, std::move(v));
      }
      for (const auto& name : h5::LinkNames(data_.get(), path_ + ": data"))
        if (name.rfind("demo", 0) == 0) demos_.push_back(name);
    } catch (const UserError& e) {
      return Fail("damaged file", e.what());
    }
    std::sort(demos_.begin(), demos_.end(), NaturalLess);
    if (!format_.split.empty() && !SelectSplit()) return false;
    if (demos_.empty()) return Fail("missing key", "holds no data/demo_* groups");
    return true;
  }

  const std::vector<std::string>& demos() const { return demos_; }

  void ReadDemo(const std::string& demo) {
    ++report_->items;
    const std::string where = fmt::format("{}: data/{}", path_, demo);
    auto skip = [&](const std::string& reason, const std::string& why) {
      ++report_->items_skipped;
      sink_->Problem(reason, fmt::format("{}: {}; demo skipped", where, why));
    };
    h5::Handle g(H5Gopen2(data_.get(), demo.c_str(), H5P_DEFAULT));
    if (!g.valid()) return skip("damaged demo", "not a group");
    if (H5Lexists(g.get(), "obs", H5P_DEFAULT) <= 0) return skip("missing key", "no 'obs' group");
    h5::Handle obs(H5Gopen2(g.get(), "obs", H5P_DEFAULT));
    if (!obs.valid()) return skip("damaged demo", "cannot open 'obs'");
    if (camera_->empty()) {
      const auto cams = Cameras(obs.get(), where + "/obs");
      if (cams.empty()) return skip("missing key", "no camera (uint8 [T, H, W, 3]) under obs");
      *camera_ = cams.front();
      std::string all;
      for (const auto& c : cams) all += (all.empty() ? "" : ", ") + c;
      spdlog::info("robomimic: reading camera '{}' (cameras: {}; --camera chooses)", *camera_, all);
    }
    const std::string& cam = *camera_;
    if (H5Lexists(obs.get(), cam.c_str(), H5P_DEFAULT) <= 0) return skip("missing key", fmt::format("no obs/{}", cam));
    if (H5Lexists(g.get(), "actions", H5P_DEFAULT) <= 0) return skip("missing key", "no 'actions'");
    std::vector<uint8_t> frames;
    std::vector<float> actions;
    hsize_t T = 0, H = 0, W = 0, A = 0;
    try {
      h5::Handle img(H5Dopen2(obs.get(), cam.c_str(), H5P_DEFAULT));
      GDLAM_CHECK(img.valid(), "{}/obs/{}: cannot open", where, cam);
      const auto fd = h5::DatasetDims(img.get(), H5T_INTEGER, 1, true, where + "/obs/" + cam);
      GDLAM_CHECK(fd.size() == 4 && fd[3] == 3 && fd[0] > 0 && fd[1] > 0 && fd[2] > 0,
                  "obs/{}: expected uint8 [T, H, W, 3], found rank {}", cam, fd.size());
      T = fd[0], H = fd[1], W = fd[2];
      GDLAM_CHECK(H <= 16384 && W <= 16384 && T * H * W * 3 <= (hsize_t(8) << 30),
                  "obs/{}: [{}, {}, {}, 3] is beyond 16384 px a side or 8 GiB a demo", cam, T, H, W);
      h5::Handle act(H5Dopen2(g.get(), "actions", H5P_DEFAULT));
      GDLAM_CHECK(act.valid(), "actions: cannot open");
      h5::Handle atype(H5Dget_type(act.get())), aspace(H5Dget_space(act.get()));
      GDLAM_CHECK(atype.valid() && aspace.valid() && H5Tget_class(atype.get()) == H5T_FLOAT, "actions: not floating point");
      hsize_t ad[8] = {0, 0};
      GDLAM_CHECK(H5Sget_simple_extent_ndims(aspace.get()) == 2, "actions: expected [T, A]");
      H5Sget_simple_extent_dims(aspace.get(), ad, nullptr);
      GDLAM_CHECK(ad[0] == T && ad[1] > 0 && ad[1] <= 4096, "actions: [{}, {}] for {} frames of obs/{}", ad[0], ad[1], T,
                  cam);
      A = ad[1];
      actions = h5::ReadFloats(act.get(), size_t(T * A), "actions");
      for (size_t i = 0; i < actions.size(); ++i)
        GDLAM_CHECK(std::isfinite(actions[i]), "actions: non-finite value at step {}, column {}", i / A, i % A);
      frames.resize(size_t(T * H * W * 3));
      GDLAM_CHECK(H5Dread(img.get(), H5T_NATIVE_UINT8, H5S_ALL, H5S_ALL, H5P_DEFAULT, frames.data()) >= 0,
                  "obs/{}: cannot be read (damaged file?)", cam);
    } catch (const UserError& e) {
      std::string why = e.what();
      if (why.rfind(where, 0) == 0) why = why.substr(std::min(why.size(), where.size() + 2));
      return skip(why.find("cannot") != std::string::npos ? "unreadable data" : "bad shape", why);
    }
    auto attrs = attributes_;
    attrs.emplace_back("file", path_);
    attrs.emplace_back("demo", demo);
    attrs.emplace_back("camera", cam);
    if (!sink_->Begin(where, int(A), format_.fps, std::move(attrs), int64_t(T))) {
      ++report_->items_skipped;
      return;
    }
    for (hsize_t t = 0; t < T; ++t) {
      cv::Mat rgb(int(H), int(W), CV_8UC3, frames.data() + size_t(t * H * W * 3));
      if (format_.rotate_180) {
        cv::Mat turned;
        cv::flip(rgb, turned, -1);
        sink_->Frame(int64_t(t), turned, true, actions.data() + size_t(t * A));
      } else {
        sink_->Frame(int64_t(t), rgb, true, actions.data() + size_t(t * A));
      }
    }
    sink_->End();
  }

 private:
  bool Fail(const std::string& reason, const std::string& why) {
    ++report_->sources_skipped;
    sink_->Problem(reason, fmt::format("{}: {}; file skipped", path_, why));
    return false;
  }

  bool SelectSplit() {
    const std::string key = "mask/" + format_.split;
    if (H5Lexists(fid_.get(), "mask", H5P_DEFAULT) <= 0 || H5Lexists(fid_.get(), key.c_str(), H5P_DEFAULT) <= 0)
      return Fail("missing key", fmt::format("no '{}' (the file's masks choose the demos of --split)", key));
    std::vector<std::string> names;
    try {
      h5::Handle d(H5Dopen2(fid_.get(), key.c_str(), H5P_DEFAULT));
      GDLAM_CHECK(d.valid(), "{}: {}: cannot open", path_, key);
      names = h5::ReadStrings(d.get(), path_ + ": " + key);
    } catch (const UserError& e) {
      return Fail("damaged file", e.what());
    }
    const std::set<std::string> chosen(names.begin(), names.end()), present(demos_.begin(), demos_.end());
    for (const auto& n : chosen)
      if (!present.count(n))
        sink_->Problem("missing key", fmt::format("{}: {} lists '{}', which is not a group under data", path_, key, n));
    demos_.erase(std::remove_if(demos_.begin(), demos_.end(), [&](const std::string& d) { return !chosen.count(d); }),
                 demos_.end());
    return true;
  }

  std::string path_;
  RobomimicOptions format_;
  IngestSink* sink_;
  IngestReport* report_;
  std::string* camera_;  // chosen once, from the first demo read, for every file
  h5::Handle fid_, data_;
  std::vector<std::pair<std::string, std::string>> attributes_;
  std::vector<std::string> demos_;
};

}  // namespace

IngestReport IngestRobomimic(const std::vector<std::string>& files, const std::string& out_dir, const pb::Config& cfg,
                             const RobomimicOptions& format, const IngestOptions& options) {
  h5::Quiet();
  const auto start = std::chrono::steady_clock::now();
  IngestReport report;
  IngestSink sink(out_dir, cfg, options, &report);
  std::string camera = format.camera;
  // Every file is opened first, so the progress line knows the demos to come.
  std::vector<std::unique_ptr<FileReader>> readers;
  int64_t total = 0;
  for (const auto& f : files) {
    ++report.sources;
    auto r = std::make_unique<FileReader>(f, format, &sink, &report, &camera);
    if (!r->Open()) continue;
    total += int64_t(r->demos().size());
    readers.push_back(std::move(r));
  }
  Progress progress("ingest robomimic", double(total), "demos");
  int64_t done = 0;
  for (auto& r : readers) {
    for (const auto& demo : r->demos()) {
      r->ReadDemo(demo);
      progress.Update(double(++done), fmt::format("{} frames", report.frames));
    }
    r.reset();  // closes the file
  }
  sink.Commit();
  report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

void WriteRobomimic(const std::string& path, const std::vector<RobomimicDemo>& demos, const std::string& env_args,
                    const std::map<std::string, std::vector<std::string>>& masks) {
  h5::Quiet();
  h5::Handle fid(H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT));
  GDLAM_CHECK(fid.valid(), "{}: cannot create HDF5 file", path);
  h5::Handle data(H5Gcreate2(fid.get(), "data", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT));
  GDLAM_CHECK(data.valid(), "{}: cannot create group 'data'", path);
  int64_t total = 0;
  for (const auto& d : demos) {
    const std::string where = path + ": data/" + d.name;
    h5::Handle g(H5Gcreate2(data.get(), d.name.c_str(), H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT));
    GDLAM_CHECK(g.valid(), "{}: cannot create group", where);
    h5::WriteAttr(g.get(), "num_samples", d.num_frames, where);
    h5::Handle obs(H5Gcreate2(g.get(), "obs", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT));
    const hsize_t T = hsize_t(d.num_frames), H = hsize_t(d.height), W = hsize_t(d.width);
    for (const auto& [cam, rgb] : d.cameras) {
      GDLAM_ASSERT(rgb.size() == T * H * W * 3, "{}: camera {} size", where, cam);
      h5::WriteDataset(obs.get(), cam, H5T_NATIVE_UINT8, {T, H, W, 3}, rgb.data(), {1, H, W, 3}, 4, where);
    }
    // A low-dimensional observation, as every robomimic file has, which is not a camera.
    const std::vector<double> eef(size_t(T) * 3, 0.5);
    h5::WriteDataset(obs.get(), "robot0_eef_pos", H5T_NATIVE_DOUBLE, {T, 3}, eef.data(), {}, 0, where);
    if (d.action_dim > 0)  // rows as given: the tests write demos whose actions disagree with the frames
      h5::WriteDataset(g.get(), "actions", H5T_NATIVE_DOUBLE, {d.actions.size() / size_t(d.action_dim), hsize_t(d.action_dim)},
                       d.actions.data(), {}, 0, where);
    total += d.num_frames;
  }
  h5::WriteAttr(data.get(), "total", total, path);
  h5::WriteAttr(data.get(), "env_args", env_args, path);
  if (!masks.empty()) {
    h5::Handle mask(H5Gcreate2(fid.get(), "mask", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT));
    for (const auto& [split, names] : masks) {
      // Fixed-length byte strings, as robomimic writes np.array(names, dtype="S").
      size_t width = 1;
      for (const auto& n : names) width = std::max(width, n.size());
      std::vector<char> buf(width * std::max<size_t>(1, names.size()), '\0');
      for (size_t i = 0; i < names.size(); ++i) std::copy(names[i].begin(), names[i].end(), buf.begin() + long(i * width));
      h5::Handle type(H5Tcopy(H5T_C_S1));
      H5Tset_size(type.get(), width);
      H5Tset_strpad(type.get(), H5T_STR_NULLPAD);
      h5::WriteDataset(mask.get(), split, type.get(), {hsize_t(names.size())}, buf.data(), {}, 0, path + ": mask");
    }
  }
}

}  // namespace gdlam::data
