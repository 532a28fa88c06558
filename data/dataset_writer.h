// Writes a whole dataset directory: episodes are grouped into files of `episodes_per_file`, all
// written into a staging directory that replaces `out_dir` only at Commit(). A crash or an error
// leaves the previous dataset (or nothing) at `out_dir`, never a mix or a partial file.
#pragma once

#include <memory>
#include <string>

#include "data/episode_store.h"  // Episode, EpisodeFileWriter, WriterOptions

namespace gdlam::data {

class DatasetWriter {
 public:
  /// Fails early if `out_dir` exists and holds anything but gdlam episode files.
  DatasetWriter(const std::string& out_dir, int episodes_per_file, WriterOptions options);
  ~DatasetWriter();

  void Add(const Episode& episode);
  /// Writes the last file and moves the dataset into place. Returns the number of files.
  int Commit();
  int64_t episodes() const { return episodes_; }

 private:
  void FlushFile();
  std::string out_dir_, staging_;
  int per_file_;
  WriterOptions options_;
  std::unique_ptr<EpisodeFileWriter> current_;
  int files_ = 0;
  int64_t episodes_ = 0;
  bool committed_ = false;
};

}  // namespace gdlam::data
