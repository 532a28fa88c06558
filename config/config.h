// Loading, overriding and validating the text-format config (proto/config.proto).
// Every user mistake is one UserError naming the file, line and field.
#pragma once

#include <string>
#include <vector>

#include "proto/config.pb.h"  // gdlam::pb::Config

namespace gdlam::config {

/// Reads `path` (following its `base:` chain), applies `overrides` ("model.num_groups=8") in
/// order, then the tokenizer's config.json (ApplyTokenizerJson; `weights` overrides
/// model.tokenizer.weights), then validates every field against the ranges declared in the schema
/// and the relations between fields. A message names where each value involved came from.
pb::Config Load(const std::string& path, const std::vector<std::string>& overrides = {},
                const std::string& weights = "");

/// Same as Load, from text; `name` stands for the file in messages. For tests and embedding.
pb::Config LoadFromString(const std::string& text, const std::string& name,
                          const std::vector<std::string>& overrides = {}, const std::string& weights = "");

/// Hugging Face's config.json beside DINOv2 weights (`<dir of weights>/config.json`) describes
/// the weights, so it wins over model.tokenizer: its architecture fields are written into `tok`,
/// each difference logged once, and `changed` receives (field, "<json path>: <key>") for each
/// field it set. No-op (returns "") for kind PATCH, empty weights or no config.json beside them;
/// else returns the json's path. A malformed file or field is a UserError naming it.
std::string ApplyTokenizerJson(const std::string& weights, pb::TokenizerConfig* tok,
                               std::vector<std::pair<std::string, std::string>>* changed = nullptr);

/// The config as text format, with defaults filled in (what a run actually used).
std::string ToText(const pb::Config& cfg);

}  // namespace gdlam::config
