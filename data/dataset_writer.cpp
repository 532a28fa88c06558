#include "data/dataset_writer.h"

#include <signal.h>
#include <unistd.h>

#include <cerrno>

#include <filesystem>

#include "common/atomic_file.h"  // FsyncPath
#include "common/error.h"        // GDLAM_CHECK

namespace gdlam::data {

namespace fs = std::filesystem;

namespace {
// A writer killed by a signal runs no destructor: its `<out>.tmp-<pid>` / `<out>.old-<pid>`
// folder stays. Remove those whose process is gone (kill(pid, 0) fails with ESRCH).
void RemoveStale(const std::string& out_dir) {
  const fs::path out(out_dir);
  const fs::path parent = out.parent_path().empty() ? fs::path(".") : out.parent_path();
  const std::string stem = out.filename().string();
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(parent, ec)) {
    const std::string name = e.path().filename().string();
    for (const char* tag : {".tmp-", ".old-"}) {
      const std::string prefix = stem + tag;
      if (name.compare(0, prefix.size(), prefix) != 0) continue;
      const std::string pid_text = name.substr(prefix.size());
      if (pid_text.empty() || pid_text.find_first_not_of("0123456789") != std::string::npos) continue;
      const pid_t pid = pid_t(std::stol(pid_text));
      if (::kill(pid, 0) != 0 && errno == ESRCH) fs::remove_all(e.path(), ec);
    }
  }
}
}  // namespace

DatasetWriter::DatasetWriter(const std::string& out_dir, int episodes_per_file, WriterOptions options)
    : out_dir_(fs::path(out_dir).lexically_normal().string()), per_file_(episodes_per_file), options_(options) {
  if (!out_dir_.empty() && out_dir_.back() == '/') out_dir_.pop_back();
  std::error_code ec;
  if (fs::exists(out_dir_, ec)) {
    GDLAM_CHECK(fs::is_directory(out_dir_, ec), "{}: exists and is not a directory", out_dir_);
    for (const auto& entry : fs::directory_iterator(out_dir_, ec))
      GDLAM_CHECK(entry.is_regular_file() && entry.path().extension() == ".h5",
                  "{}: holds '{}', which is not a gdlam episode file; refusing to replace the directory "
                  "(choose another --out)", out_dir_, entry.path().filename().string());
  }
  const auto parent = fs::path(out_dir_).parent_path();
  if (!parent.empty()) fs::create_directories(parent, ec);
  RemoveStale(out_dir_);
  staging_ = fmt::format("{}.tmp-{}", out_dir_, ::getpid());
  fs::remove_all(staging_, ec);
  GDLAM_CHECK(fs::create_directory(staging_, ec), "{}: cannot create staging directory: {}", staging_, ec.message());
}

DatasetWriter::~DatasetWriter() {
  current_.reset();
  if (!committed_) {
    std::error_code ec;
    fs::remove_all(staging_, ec);
  }
}

void DatasetWriter::FlushFile() {
  if (!current_) return;
  current_->Commit();
  current_.reset();
  ++files_;
}

void DatasetWriter::Add(const Episode& episode) {
  if (!current_)
    current_ = std::make_unique<EpisodeFileWriter>((fs::path(staging_) / EpisodeFileName("episodes", files_)).string(),
                                                   options_);
  current_->Add(episode);
  ++episodes_;
  if (current_->num_episodes() >= per_file_) FlushFile();
}

int DatasetWriter::Commit() {
  GDLAM_CHECK(episodes_ > 0, "{}: no episodes to write", out_dir_);
  FlushFile();
  std::error_code ec;
  // Swap: old dataset aside, staging into place, old removed. Each rename is atomic.
  const std::string old = fmt::format("{}.old-{}", out_dir_, ::getpid());
  const bool had_old = fs::exists(out_dir_, ec);
  if (had_old) {
    fs::rename(out_dir_, old, ec);
    GDLAM_CHECK(!ec, "{}: cannot move the previous dataset aside: {}", out_dir_, ec.message());
  }
  fs::rename(staging_, out_dir_, ec);
  GDLAM_CHECK(!ec, "{}: cannot move {} into place: {}", out_dir_, staging_, ec.message());
  committed_ = true;
  const auto parent = fs::path(out_dir_).parent_path();
  FsyncPath(parent.empty() ? std::string(".") : parent.string());
  if (had_old) fs::remove_all(old, ec);
  return files_;
}

}  // namespace gdlam::data
