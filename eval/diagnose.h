// `gdlam diagnose`: does a trained model use its latent action? (issue 10). The metrics of
// `eval` say how much the code carries; this says where the prediction's error goes, in the
// predictor's token space and through the pixel decoder, against the two references that bound
// it: copying the current tokens (no action used) and the true future tokens (a perfect
// predictor, limited only by what the decoder can show). The prediction is also made with
// another pair's code, whole and one group at a time: what changes is what the action does.
#pragma once

#include <string>
#include <vector>

namespace gdlam::eval {

struct DiagnoseArgs {
  std::string checkpoint, data, weights, out;  // out: diagnose.json (optional)
  std::vector<std::string> overrides;
  int pairs = 512;     // pairs measured (the first ones of a fixed shuffle of the data's pairs)
  int batch_size = 0;  // 0 = eval.batch_size
  std::string device = "auto";  // --device (model/device.h)
};

/// Prints the table and writes `out` when given; returns the exit code.
int RunDiagnose(const DiagnoseArgs& args);

}  // namespace gdlam::eval
