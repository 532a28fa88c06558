// Loading, overriding and validating the text-format config (proto/config.proto).
// Every user mistake is one UserError naming the file, line and field.
#pragma once

#include <string>
#include <vector>

#include "proto/config.pb.h"  // gdlam::pb::Config

namespace gdlam::config {

/// Reads `path` (following its `base:` chain), applies `overrides` ("model.num_groups=8") in
/// order, then validates every field against the ranges declared in the schema.
pb::Config Load(const std::string& path, const std::vector<std::string>& overrides = {});

/// Same as Load, from text; `name` stands for the file in messages. For tests and embedding.
pb::Config LoadFromString(const std::string& text, const std::string& name,
                          const std::vector<std::string>& overrides = {});

/// The config as text format, with defaults filled in (what a run actually used).
std::string ToText(const pb::Config& cfg);

}  // namespace gdlam::config
