gdlam_library(gdlam_common
  SOURCES error.cpp log.cpp atomic_file.cpp npy.cpp
  DEPS spdlog::spdlog fmt::fmt)
