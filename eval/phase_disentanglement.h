// The disentanglement phase of `gdlam eval` (Appendix A): Modularity, MIG and DCI of a code
// against one factor set, with the matrices and masks they used written into the report.
#pragma once

#include <string>
#include <vector>

#include "eval/phase_common.h"  // CodeSet, Clock, json

namespace gdlam::eval {

/// Appendix A against one factor set: Modularity and MIG (deterministic) and DCI per seed.
json Disentanglement(const CodeSet& cs, const Matrix& factors, const std::vector<std::string>& names,
                     const std::string& title, const pb::EvalConfig& e, const std::string& out, const std::string& tag,
                     Clock* clock);

}  // namespace gdlam::eval
