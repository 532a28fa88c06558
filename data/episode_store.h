// The episode store (DESIGN 6): HDF5 files holding episodes of uint8 RGB frames with optional
// actions, ground-truth factors and per-cause masks. Writers commit atomically; readers check
// every shape, dtype and attribute when a file is opened, so a run never fails mid-epoch.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

namespace gdlam::data {

/// One episode in memory. Shapes: frames [T, H, W, 3] RGB, actions [T, A], factors [T, K],
/// masks [T, H, W] with bit c set where cause mask_names[c] is.
struct Episode {
  int64_t num_frames = 0;
  int height = 0, width = 0;
  std::vector<uint8_t> frames;
  int action_dim = 0;              // 0 = no actions
  std::vector<float> actions;
  std::vector<std::string> factor_names;  // empty = no factors
  std::vector<float> factors;
  // Per factor how a pair (t, t+s) combines its rows: "sum" (per-step changes, like Appendix B's
  // continuous actions) or "last" (a state, like the terminal gripper). Empty = all "sum".
  std::vector<std::string> factor_reduce;
  std::vector<std::string> mask_names;    // empty = no masks
  std::vector<uint8_t> masks;
  double fps = 10;
  std::string source;              // where the frames came from (video path, "synth seed=1")
  std::string split;               // "id", "ood", "ingest", ...
  // Metadata of the dataset it came from (robomimic's env and total, an RLDS file path), kept
  // as string attributes "meta_<key>" of the episode group.
  std::vector<std::pair<std::string, std::string>> attributes;
};

struct WriterOptions {
  int chunk_frames = 1;       // frames per HDF5 chunk
  int compression_level = 1;  // deflate level, 0 = none
};

/// Writes one episode file. Nothing appears at `path` until Commit() returns; a writer destroyed
/// before that removes its temporary file.
class EpisodeFileWriter {
 public:
  EpisodeFileWriter(const std::string& path, WriterOptions options);
  ~EpisodeFileWriter();
  EpisodeFileWriter(const EpisodeFileWriter&) = delete;
  EpisodeFileWriter& operator=(const EpisodeFileWriter&) = delete;

  void Add(const Episode& episode);
  int num_episodes() const;
  void Commit();

 private:
  struct State;
  std::unique_ptr<State> s_;
};

/// What the reader knows about one episode without loading its frames.
struct EpisodeInfo {
  std::string file;   // the HDF5 file
  std::string name;   // group name inside it, "episodes/000003"
  int64_t num_frames = 0;
  double fps = 0;
  std::string source, split;
  std::vector<std::pair<std::string, std::string>> attributes;  // Episode::attributes
};

/// Pooled per-dimension action statistics (Appendix B's mu and sigma).
struct ActionStats {
  int64_t count = 0;
  std::vector<double> mean, std;  // [A]
};

/// Read side of a dataset: a directory of episode files or a single file. Thread-safe reads.
class EpisodeStore {
 public:
  /// Opens and checks every file; a damaged or foreign file is a UserError naming it.
  static std::unique_ptr<EpisodeStore> Open(const std::string& path);
  ~EpisodeStore();

  const std::string& path() const;
  const std::vector<EpisodeInfo>& episodes() const;
  int height() const;
  int width() const;
  int action_dim() const;                          // 0 when the dataset has no actions
  const std::vector<std::string>& factor_names() const;
  const std::vector<std::string>& factor_reduce() const;  // [K] "sum" or "last"
  const std::vector<std::string>& mask_names() const;
  const ActionStats& action_stats() const;
  int64_t total_frames() const;

  /// Actions [T, A] and factors [T, K] of episode e, held in memory since Open.
  const std::vector<float>& actions(int e) const;
  const std::vector<float>& factors(int e) const;

  /// Copies frame t of episode e ([H, W, 3] RGB) into dst. Damage found now is a UserError.
  void ReadFrame(int e, int64_t t, uint8_t* dst) const;
  /// Copies the cause-mask bitfield of frame t ([H, W]) into dst; requires mask_names().
  void ReadMask(int e, int64_t t, uint8_t* dst) const;
  /// Loads a whole episode (frames, actions, factors, masks).
  Episode ReadEpisode(int e) const;

  struct Impl;

 private:
  explicit EpisodeStore(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

/// Name of the i-th episode file a writer produces in a directory: "episodes-000012.h5".
std::string EpisodeFileName(const std::string& prefix, int index);

}  // namespace gdlam::data
