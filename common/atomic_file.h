// Writers never leave a partial file behind (issue 2, DESIGN 7): write under a temporary name in
// the same directory, fsync, rename onto the final name, fsync the directory.
#pragma once

#include <string>

namespace gdlam {

/// A temporary path beside `final_path`; Commit() moves it into place, the destructor removes it
/// if Commit() was never reached (an error or exception on the way).
class AtomicFile {
 public:
  explicit AtomicFile(std::string final_path);
  ~AtomicFile();
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;

  const std::string& temp_path() const { return temp_path_; }
  const std::string& final_path() const { return final_path_; }
  /// fsync the temp file, rename it to the final path, fsync the directory.
  void Commit();

 private:
  std::string final_path_;
  std::string temp_path_;
  bool committed_ = false;
};

/// Writes `bytes` to `path` atomically (AtomicFile).
void WriteFileAtomic(const std::string& path, const std::string& bytes);

/// fsync a file or directory by path; throws UserError naming the path on failure.
void FsyncPath(const std::string& path);

}  // namespace gdlam
