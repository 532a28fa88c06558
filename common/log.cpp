#include "common/log.h"

#include <spdlog/sinks/stdout_color_sinks.h>  // stderr_color_sink_mt
#include <spdlog/spdlog.h>                    // spdlog::set_default_logger

#include "common/error.h"  // GDLAM_CHECK

namespace gdlam {

void InitLogging(const std::string& level, int rank) {
  auto lvl = spdlog::level::from_str(level);
  GDLAM_CHECK(lvl != spdlog::level::off || level == "off",
              "--log-level {}: expected trace, debug, info, warn, error or off", level);
  auto logger = spdlog::stderr_color_mt("gdlam");
  spdlog::set_default_logger(logger);
  spdlog::set_level(lvl);
  spdlog::set_pattern(rank >= 0 ? fmt::format("[%H:%M:%S.%e] [rank {}] [%^%l%$] %v", rank)
                                : std::string("[%H:%M:%S.%e] [%^%l%$] %v"));
}

}  // namespace gdlam
