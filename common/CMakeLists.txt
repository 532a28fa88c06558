gdlam_library(gdlam_common
  SOURCES error.cpp log.cpp host_allocator.cpp atomic_file.cpp npy.cpp safetensors.cpp crc32c.cpp tfrecord.cpp progress.cpp threads.cpp hdf5_util.cpp
  DEPS spdlog::spdlog fmt::fmt nlohmann_json::nlohmann_json HDF5::HDF5 ZLIB::ZLIB Threads::Threads)
