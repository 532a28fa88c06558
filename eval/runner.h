// `gdlam eval` and `gdlam encode` (DESIGN 8): the whole evaluation of a checkpoint on held-out
// data, or of a code another system produced (`--codes`), into report.json, report.md, the split
// masks and projection used, and pictures. One process or under mpirun (pairs split over ranks).
#pragma once

#include <string>
#include <vector>

namespace gdlam::eval {

struct EvalArgs {
  // Checkpoint form.
  std::string checkpoint;   // checkpoint dir, run dir or a run's `latest`
  std::string data, ood;    // held-out episode stores (ood optional)
  // --data given more than once (issue 12): one whole evaluation per store, into <out>/<k>_<name>,
  // each at the stride of the training source it belongs to, and sources.md / sources.json with
  // every store's numbers side by side.
  std::vector<std::string> sources;
  int stride = 0;           // pair stride; 0 = the run's data.stride
  std::string weights;      // tokenizer weights (else model.tokenizer.weights)
  // Codes form (no model).
  std::string codes, factors, codes_key, factors_key, groups;
  // Both.
  std::string config_path;  // optional: its eval section replaces the checkpoint's
  std::vector<std::string> overrides;  // --set
  std::string out;
  std::string name;         // model name in the tables
  std::string device = "auto";  // --device: where the model computes (model/device.h); the estimators stay on the CPU
};

/// Returns the process exit code; UserErrors are reported on rank 0 (and end every rank).
int RunEval(const EvalArgs& args);

struct EncodeArgs {
  std::string checkpoint, data, out, weights;
  std::vector<std::string> overrides;
  int batch_size = 0;  // 0 = eval.batch_size
  std::string device = "auto";  // --device: where the model encodes (model/device.h)
};

int RunEncode(const EncodeArgs& args);

}  // namespace gdlam::eval
