// A trained model from a checkpoint (DESIGN 7), for evaluation and export: the path may be a
// checkpoint directory, a run directory (its newest good checkpoint) or a run's `latest` file.
// The config comes from the checkpoint itself, so a checkpoint can never meet the wrong model.
#pragma once

#include <torch/torch.h>

#include <string>
#include <vector>

#include "model/latent_action_model.h"  // LatentActionModel
#include "proto/checkpoint.pb.h"     // pb::Manifest
#include "proto/config.pb.h"         // pb::Config

namespace gdlam::eval {

struct LoadedModel {
  model::LatentActionModelPtr model;  // the checkpoint's family, eval mode, no gradients needed
  pb::Config cfg;                    // the checkpoint's config (plus overrides)
  pb::Manifest manifest;
  std::string dir;                   // the checkpoint directory used
  std::string hash;                  // "crc32c:XXXXXXXX" of model.h5, as recorded in the manifest
};

/// Resolves `path`, verifies every checksum, rebuilds the model of the checkpoint's config
/// (tokenizer weights: `weights`, else model.tokenizer.weights), checks the frozen tokenizer is
/// the one the run trained with, and loads the trained tensors. `overrides` apply to the config
/// (eval.* fields, typically). Any problem is a UserError naming the checkpoint.
LoadedModel LoadCheckpointModel(const std::string& path, const std::string& weights,
                                const std::vector<std::string>& overrides);

/// The directory `path` names (see above), without loading anything.
std::string ResolveCheckpointDir(const std::string& path);

}  // namespace gdlam::eval
