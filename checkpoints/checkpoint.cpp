#include "checkpoints/checkpoint.h"

#include <signal.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <regex>

#include <fmt/ranges.h>  // fmt::join

#include "common/atomic_file.h"  // AtomicFile, WriteFileAtomic, FsyncPath
#include "common/crc32c.h"       // Crc32c, Crc32cOfFile
#include "common/error.h"        // GDLAM_CHECK
#include "common/hdf5_util.h"      // h5::Handle, h5::WriteDataset, h5::WriteAttr

namespace gdlam::checkpoints {

namespace fs = std::filesystem;

// ---------------------------------------------------------------------------------------------
// Tensor files: writer and reader side by side, fields in the same order.

void WriteTensors(const std::string& path, const NamedTensors& tensors, const std::map<std::string, int64_t>& attrs) {
  WriteTensorsFrom(path, tensors.size(), [&](size_t k) { return tensors[k]; }, attrs);
}

void WriteTensorsFrom(const std::string& path, size_t count,
                      const std::function<std::pair<std::string, torch::Tensor>(size_t)>& next,
                      const std::map<std::string, int64_t>& attrs) {
  h5::Quiet();
  AtomicFile file(path);
  {
    h5::Handle fid(H5Fcreate(file.temp_path().c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT));
    GDLAM_CHECK(fid.valid(), "{}: cannot create checkpoint file", path);
    // No object timestamps on the group either (the datasets have none): equal state, equal bytes.
    h5::Handle gcpl(H5Pcreate(H5P_GROUP_CREATE));
    H5Pset_obj_track_times(gcpl.get(), 0);
    h5::Handle group(H5Gcreate2(fid.get(), "tensors", H5P_DEFAULT, gcpl.get(), H5P_DEFAULT));
    for (size_t k = 0; k < count; ++k) {
      const auto [name, t] = next(k);
      auto c = t.detach().to(torch::kCPU, torch::kFloat).contiguous();  // files hold CPU floats, whatever the device
      std::vector<hsize_t> dims;
      for (auto d : c.sizes()) dims.push_back(hsize_t(d));
      if (dims.empty()) dims.push_back(1);
      h5::WriteDataset(group.get(), name, H5T_NATIVE_FLOAT, dims, c.data_ptr<float>(), {}, 0, path);
    }
    for (const auto& [k, v] : attrs) h5::WriteAttr(fid.get(), k, v, path);
    group.Reset();
    GDLAM_CHECK(H5Fclose(fid.get()) >= 0, "{}: closing failed (disk full?)", path);
    fid = h5::Handle();
  }
  file.Commit();
}

std::map<std::string, torch::Tensor> ReadTensors(const std::string& path, std::map<std::string, int64_t>* attrs) {
  h5::Quiet();
  GDLAM_CHECK(H5Fis_hdf5(path.c_str()) > 0, "{}: not an HDF5 checkpoint file (damaged?)", path);
  h5::Handle fid(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT));
  GDLAM_CHECK(fid.valid(), "{}: cannot open (damaged?)", path);
  h5::Handle group(H5Gopen2(fid.get(), "tensors", H5P_DEFAULT));
  GDLAM_CHECK(group.valid(), "{}: no 'tensors' group", path);
  std::map<std::string, torch::Tensor> out;
  for (const auto& name : h5::LinkNames(group.get(), path + ": tensors")) {
    h5::Handle d(H5Dopen2(group.get(), name.c_str(), H5P_DEFAULT));
    GDLAM_CHECK(d.valid(), "{}: cannot open tensor '{}'", path, name);
    const auto dims = h5::DatasetDims(d.get(), H5T_FLOAT, 4, false, path + ": " + name);
    std::vector<int64_t> shape(dims.begin(), dims.end());
    size_t n = 1;
    for (auto x : dims) n *= size_t(x);
    auto values = h5::ReadFloats(d.get(), n, path + ": " + name);
    out[name] = torch::from_blob(values.data(), shape, torch::kFloat).clone();
  }
  if (attrs)
    for (auto& [k, v] : *attrs) v = h5::ReadAttrInt(fid.get(), k, path);
  return out;
}

void LoadInto(const std::map<std::string, torch::Tensor>& file, const NamedTensors& into, const std::string& what) {
  torch::NoGradGuard no_grad;
  for (const auto& [name, t] : into) {
    auto it = file.find(name);
    GDLAM_CHECK(it != file.end(), "{}: has no tensor '{}' (a checkpoint of another model?)", what, name);
    auto src = it->second;
    if (src.sizes() != t.sizes() && src.numel() == t.numel() && t.dim() == 0) src = src.reshape({});
    GDLAM_CHECK(src.sizes() == t.sizes(), "{}: tensor '{}' has shape [{}], the model [{}]", what, name,
                fmt::join(src.sizes().vec(), ", "), fmt::join(t.sizes().vec(), ", "));
    t.copy_(src);
  }
}

// ---------------------------------------------------------------------------------------------
// The commit sequence.

uint32_t TensorsCrc(const std::vector<torch::Tensor>& tensors) {
  uint32_t crc = 0;
  for (const auto& t : tensors) {
    auto c = t.detach().to(torch::kCPU).contiguous();
    crc = Crc32c(c.data_ptr(), size_t(c.numel()) * c.element_size(), crc);
  }
  return crc;
}

std::string StepDirName(int64_t step) { return fmt::format("step-{:09d}", step); }

std::string BeginCheckpoint(const std::string& run_dir, int64_t step) {
  const std::string tmp = (fs::path(run_dir) / fmt::format("{}.tmp-{}", StepDirName(step), ::getpid())).string();
  std::error_code ec;
  fs::remove_all(tmp, ec);
  GDLAM_CHECK(fs::create_directories(tmp, ec), "{}: cannot create checkpoint directory: {}", tmp, ec.message());
  return tmp;
}

namespace {

constexpr char kManifest[] = "manifest.pb";

// Manifest bytes followed by their CRC-32C, so a damaged manifest cannot pass for a valid one.
void WriteManifest(const std::string& dir, const pb::Manifest& m) {
  std::string bytes = m.SerializeAsString();
  const uint32_t crc = Crc32c(bytes.data(), bytes.size());
  bytes.append(reinterpret_cast<const char*>(&crc), 4);
  WriteFileAtomic((fs::path(dir) / kManifest).string(), bytes);
}

void FsyncTree(const std::string& dir) {
  for (const auto& e : fs::directory_iterator(dir)) FsyncPath(e.path().string());
  FsyncPath(dir);
}

std::string RenameIntoPlace(const std::string& run_dir, const std::string& tmp_dir, int64_t step) {
  const std::string final_dir = (fs::path(run_dir) / StepDirName(step)).string();
  std::error_code ec;
  if (fs::exists(final_dir)) fs::remove_all(final_dir, ec);  // a damaged or older copy of the same step
  fs::rename(tmp_dir, final_dir, ec);
  GDLAM_CHECK(!ec, "{}: cannot rename {} into place: {}", final_dir, tmp_dir, ec.message());
  FsyncPath(run_dir);
  return final_dir;
}

void UpdateLatest(const std::string& run_dir, int64_t step) {
  WriteFileAtomic((fs::path(run_dir) / "latest").string(), StepDirName(step) + "\n");
}

}  // namespace

std::string CommitCheckpoint(const std::string& run_dir, const std::string& tmp_dir, pb::Manifest manifest) {
  manifest.set_version(kManifestVersion);
  manifest.clear_files();
  std::vector<fs::path> files;
  for (const auto& e : fs::directory_iterator(tmp_dir))
    if (e.is_regular_file() && e.path().filename() != kManifest) files.push_back(e.path());
  std::sort(files.begin(), files.end());
  for (const auto& f : files) {
    uint64_t bytes = 0;
    const uint32_t crc = Crc32cOfFile(f.string(), &bytes);
    auto* entry = manifest.add_files();
    entry->set_name(f.filename().string());
    entry->set_bytes(bytes);
    entry->set_crc32c(crc);
  }
  manifest.set_wall_time(std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count());
  WriteManifest(tmp_dir, manifest);
  FsyncTree(tmp_dir);
  const auto final_dir = RenameIntoPlace(run_dir, tmp_dir, manifest.step());
  UpdateLatest(run_dir, manifest.step());
  return final_dir;
}

bool VerifyCheckpoint(const std::string& dir, pb::Manifest* manifest, std::string* problem) {
  auto fail = [&](const std::string& why) {
    *problem = dir + ": " + why;
    return false;
  };
  std::ifstream in(fs::path(dir) / kManifest, std::ios::binary);
  if (!in.good()) return fail("no manifest.pb (incomplete checkpoint)");
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (bytes.size() < 4) return fail("manifest.pb is truncated");
  uint32_t stored;
  std::memcpy(&stored, bytes.data() + bytes.size() - 4, 4);
  bytes.resize(bytes.size() - 4);
  if (Crc32c(bytes.data(), bytes.size()) != stored) return fail("manifest.pb fails its checksum (damaged)");
  if (!manifest->ParseFromString(bytes)) return fail("manifest.pb does not parse");
  if (manifest->version() != kManifestVersion)
    return fail(fmt::format("manifest version {}, this build reads {}", manifest->version(), kManifestVersion));
  for (const auto& f : manifest->files()) {
    const auto path = (fs::path(dir) / f.name()).string();
    std::error_code ec;
    if (!fs::exists(path, ec)) return fail(fmt::format("{} is missing", f.name()));
    uint64_t n = 0;
    uint32_t crc = 0;
    try {
      crc = Crc32cOfFile(path, &n);
    } catch (const UserError& e) {
      return fail(e.what());
    }
    if (n != f.bytes()) return fail(fmt::format("{} has {} bytes, the manifest says {}", f.name(), n, f.bytes()));
    if (crc != f.crc32c()) return fail(fmt::format("{} fails its CRC-32C (damaged)", f.name()));
  }
  return true;
}

std::vector<Listed> ListCheckpoints(const std::string& run_dir) {
  std::vector<Listed> out;
  std::error_code ec;
  static const std::regex kName("step-(\\d{9})");
  for (const auto& e : fs::directory_iterator(run_dir, ec)) {
    std::smatch m;
    const std::string name = e.path().filename().string();
    if (e.is_directory() && std::regex_match(name, m, kName)) out.push_back({std::stoll(m[1].str()), e.path().string()});
  }
  std::sort(out.begin(), out.end(), [](const Listed& a, const Listed& b) { return a.step < b.step; });
  return out;
}

std::optional<std::pair<std::string, pb::Manifest>> FindLatestGood(const std::string& run_dir,
                                                                   std::vector<std::string>* problems) {
  auto list = ListCheckpoints(run_dir);
  for (auto it = list.rbegin(); it != list.rend(); ++it) {
    pb::Manifest m;
    std::string why;
    if (VerifyCheckpoint(it->dir, &m, &why)) return std::make_pair(it->dir, m);
    problems->push_back(why);
  }
  return std::nullopt;
}

void PruneCheckpoints(const std::string& run_dir, int keep_last, int64_t keep_every) {
  auto list = ListCheckpoints(run_dir);
  const int n = int(list.size());
  std::error_code ec;
  for (int i = 0; i < n - keep_last; ++i)
    if (keep_every <= 0 || list[size_t(i)].step % keep_every != 0) fs::remove_all(list[size_t(i)].dir, ec);
}

void RemoveStaleTemps(const std::string& run_dir) {
  static const std::regex kTmp("step-\\d{9}\\.tmp-(\\d+)");
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(run_dir, ec)) {
    std::smatch m;
    const std::string name = e.path().filename().string();
    if (!std::regex_match(name, m, kTmp)) continue;
    const pid_t pid = pid_t(std::stol(m[1].str()));
    if (pid == ::getpid() || (::kill(pid, 0) != 0 && errno == ESRCH)) fs::remove_all(e.path(), ec);
  }
}

}  // namespace gdlam::checkpoints
