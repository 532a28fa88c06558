// Checkpoints (DESIGN 7): a directory `step-NNNNNNNNN/` with tensor files (HDF5), the config and a
// versioned protobuf manifest holding a CRC-32C per file. Commit is a sequence of named steps:
// write into `step-N.tmp-<pid>/`, WriteManifest, FsyncTree, RenameIntoPlace, UpdateLatest.
// Loading verifies every checksum; a damaged checkpoint is reported and the previous one used.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "proto/checkpoint.pb.h"  // pb::Manifest

namespace gdlam::checkpoints {

constexpr int kManifestVersion = 1;
using NamedTensors = std::vector<std::pair<std::string, torch::Tensor>>;

/// Float32 tensors by name into one HDF5 file (written atomically), plus integer attributes.
void WriteTensors(const std::string& path, const NamedTensors& tensors, const std::map<std::string, int64_t>& attrs = {});
/// The same file from `count` tensors made one at a time by `next(k)` (name, tensor), in order: a
/// writer that never holds them all (the sharded optimizer gathers one at a time, issue 11).
void WriteTensorsFrom(const std::string& path, size_t count,
                      const std::function<std::pair<std::string, torch::Tensor>(size_t)>& next,
                      const std::map<std::string, int64_t>& attrs = {});
/// Reads them back; a missing, mis-shaped or damaged tensor is a UserError naming the file.
std::map<std::string, torch::Tensor> ReadTensors(const std::string& path, std::map<std::string, int64_t>* attrs = nullptr);
/// Copies `file` tensors into `into` (same names and shapes required).
void LoadInto(const std::map<std::string, torch::Tensor>& file, const NamedTensors& into, const std::string& what);

/// CRC-32C over the raw bytes of tensors in order: the identity of the frozen tokenizer, which a
/// checkpoint records instead of storing it.
uint32_t TensorsCrc(const std::vector<torch::Tensor>& tensors);

std::string StepDirName(int64_t step);  // "step-000000040"

/// Creates and returns the temporary directory of the checkpoint after `step` steps.
std::string BeginCheckpoint(const std::string& run_dir, int64_t step);
/// Checksums every file in `tmp_dir`, writes the manifest, fsyncs, renames the directory to its
/// final name and records it in `latest`. Returns the final path.
std::string CommitCheckpoint(const std::string& run_dir, const std::string& tmp_dir, pb::Manifest manifest);

/// Reads and checks a checkpoint directory; false with the reason when anything is damaged.
bool VerifyCheckpoint(const std::string& dir, pb::Manifest* manifest, std::string* problem);

struct Listed {
  int64_t step;
  std::string dir;
};
/// Committed checkpoint directories of a run, oldest first.
std::vector<Listed> ListCheckpoints(const std::string& run_dir);
/// The newest checkpoint that verifies; every damaged newer one is appended to `problems`.
std::optional<std::pair<std::string, pb::Manifest>> FindLatestGood(const std::string& run_dir,
                                                                   std::vector<std::string>* problems);
/// Keeps the last `keep_last` checkpoints plus every one whose step is a multiple of keep_every.
void PruneCheckpoints(const std::string& run_dir, int keep_last, int64_t keep_every);
/// Removes `*.tmp-<pid>` checkpoint directories whose writer is gone.
void RemoveStaleTemps(const std::string& run_dir);

}  // namespace gdlam::checkpoints
