// The report phase of `gdlam eval`: the report directory, staged and committed whole, and what
// goes into it besides the numbers (pair lists, masks, the list of files, the conventions).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "eval/phase_common.h"  // json

namespace gdlam::eval {

/// The report directory is written under a temporary name and renamed into place at the end, so
/// a failed evaluation never leaves a half-written report (nor touches an earlier one).
class StagedDir {
 public:
  explicit StagedDir(std::string final_dir);
  ~StagedDir();
  const std::string& path() const { return stage_; }
  void Commit();

 private:
  std::string final_, stage_;
  bool committed_ = false;
};

/// One value per line.
void WriteCsv(const std::string& path, const std::vector<uint64_t>& v);
/// A 1-D float32 .npy.
void WriteFloatsNpy(const std::string& path, const std::vector<float>& v);
/// Every file in the report directory, by name (pictures, pair lists, masks, matrices).
json ListedFiles(const std::string& dir);
/// How each number of the report was computed, as sentences for report.md.
json Conventions();

}  // namespace gdlam::eval
