gdlam_library(gdlam_config
  SOURCES config.cpp
  DEPS gdlam_proto gdlam_common nlohmann_json::nlohmann_json spdlog::spdlog)
