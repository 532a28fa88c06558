// Logging setup: spdlog with an optional rank prefix (DESIGN 9).
#pragma once

#include <string>

namespace gdlam {

/// Configures the default spdlog logger. level: trace|debug|info|warn|error; rank < 0: no prefix.
void InitLogging(const std::string& level, int rank = -1);

}  // namespace gdlam
