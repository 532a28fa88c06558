// The model family a config names (model.family), built behind the one interface of
// model/latent_action_model.h: the only place that knows which families exist.
#pragma once

#include <string>

#include "model/latent_action_model.h"  // LatentActionModelPtr
#include "proto/config.pb.h"            // pb::Config

namespace gdlam::model {

/// A new model of cfg's family on the CPU (LibTorch's global generator draws its initial
/// weights); `weights` (else model.tokenizer.weights) loads the frozen tokenizer.
LatentActionModelPtr BuildModel(const pb::Config& cfg, const std::string& weights = "");

}  // namespace gdlam::model
