#include "common/atomic_file.h"

#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "common/error.h"  // GDLAM_CHECK

namespace gdlam {

namespace {
std::atomic<int> g_counter{0};
}

AtomicFile::AtomicFile(std::string final_path) : final_path_(std::move(final_path)) {
  // Same directory as the target so rename() is atomic; pid + counter keep writers apart.
  temp_path_ = fmt::format("{}.tmp-{}-{}", final_path_, ::getpid(), g_counter.fetch_add(1));
}

AtomicFile::~AtomicFile() {
  if (!committed_) std::remove(temp_path_.c_str());
}

void FsyncPath(const std::string& path) {
  int fd = ::open(path.c_str(), O_RDONLY);
  GDLAM_CHECK(fd >= 0, "{}: cannot open for fsync: {}", path, std::strerror(errno));
  int rc = ::fsync(fd);
  int err = errno;
  ::close(fd);
  GDLAM_CHECK(rc == 0, "{}: fsync failed: {}", path, std::strerror(err));
}

void AtomicFile::Commit() {
  GDLAM_ASSERT(!committed_, "{} committed twice", final_path_);
  FsyncPath(temp_path_);
  GDLAM_CHECK(std::rename(temp_path_.c_str(), final_path_.c_str()) == 0, "{}: cannot rename {} into place: {}",
              final_path_, temp_path_, std::strerror(errno));
  committed_ = true;
  auto dir = std::filesystem::path(final_path_).parent_path();
  FsyncPath(dir.empty() ? std::string(".") : dir.string());
}

void WriteFileAtomic(const std::string& path, const std::string& bytes) {
  AtomicFile file(path);
  {
    std::ofstream out(file.temp_path(), std::ios::binary | std::ios::trunc);
    GDLAM_CHECK(out.good(), "{}: cannot open for writing (does the directory exist and is it writable?)", path);
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    out.flush();
    GDLAM_CHECK(out.good(), "{}: write failed (disk full?)", path);
  }
  file.Commit();
}

}  // namespace gdlam
