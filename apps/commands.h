// The gdlam subcommands (DESIGN 3). Each registers its CLI11 options and a callback that parses,
// calls one library function and reports (STYLE "apps/": thin, no math).
#pragma once

#include <CLI/CLI.hpp>  // CLI::App

#include <string>
#include <vector>

#include "proto/config.pb.h"  // pb::Config

namespace gdlam::apps {

/// --config and repeatable --set, shared by every subcommand that takes a config.
struct ConfigArgs {
  std::string path;
  std::vector<std::string> overrides;
  void Add(CLI::App* cmd, bool required);
  /// The validated config; the schema's defaults when no --config was given. `weights`
  /// (a --weights flag) stands in for model.tokenizer.weights when looking for its config.json.
  pb::Config Load(const std::string& weights = "") const;
};

void AddSynth(CLI::App* app);
void AddIngest(CLI::App* app);
void AddInspect(CLI::App* app);
void AddTokenize(CLI::App* app);
void AddModelInfo(CLI::App* app);
/// `precompute`: the feature cache of issue 11 (worker/precompute.h).
void AddPrecompute(CLI::App* app);
/// `train` sets *exit_code (its ranks may exit non-zero without a UserError on rank 0).
void AddTrain(CLI::App* app, const std::string* level, int* exit_code);
/// `eval` and `encode` set *exit_code too (they may run under mpirun).
void AddEval(CLI::App* app, const std::string* level, int* exit_code);
void AddEncode(CLI::App* app, const std::string* level, int* exit_code);
void AddDiagnose(CLI::App* app, int* exit_code);
void AddInverseDynamics(CLI::App* app, int* exit_code);
void AddStudyTables(CLI::App* app);
/// `bench step` and `bench all` (issue 11, bench/).
void AddBench(CLI::App* app);

}  // namespace gdlam::apps
