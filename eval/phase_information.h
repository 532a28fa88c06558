// The information phase of `gdlam eval` (Appendix B): KSG, MINE and Barber-Agakov with their
// shuffled controls, code entropy and the linear probe (ID and OOD); and Cross-R^2 between
// groups (Appendix H), which needs only the codes.
#pragma once

#include <string>

#include "eval/phase_common.h"  // CodeSet, Clock, json

namespace gdlam::eval {

/// Appendix B on the pooled code z [n, C] against a [n, K]; the OOD probe when z_ood is given.
json Information(const Matrix& z, const Matrix& a, const Matrix* z_ood, const Matrix* a_ood, const pb::EvalConfig& e,
                 const std::string& target, const std::string& out, Clock* clock);

/// Cross-R^2 of the code's groups, per seed.
json CrossR2Stat(const CodeSet& cs, const pb::EvalConfig& e, Clock* clock);

}  // namespace gdlam::eval
