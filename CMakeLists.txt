cmake_minimum_required(VERSION 3.25)
project(gdlam LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()
set(CMAKE_CXX_FLAGS_RELWITHDEBINFO "-O2 -g1")

option(GDLAM_ASAN "Build with AddressSanitizer (for the fuzz-style tests)" OFF)
if(GDLAM_ASAN)
  add_compile_options(-fsanitize=address -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address)
endif()

# Warnings on for our code; third-party headers come in as SYSTEM includes.
set(GDLAM_WARNINGS -Wall -Wextra -Wno-unused-parameter)
# We call the MPI C API only; its deprecated C++ bindings would need libmpi_cxx.
add_compile_definitions(OMPI_SKIP_MPICXX=1 MPICH_SKIP_MPICXX=1)

find_package(Protobuf REQUIRED)
find_package(HDF5 REQUIRED COMPONENTS C)
find_package(spdlog REQUIRED)
find_package(ZLIB REQUIRED)
find_package(GTest REQUIRED)
find_package(CLI11 QUIET)
find_package(Threads REQUIRED)
find_package(nlohmann_json REQUIRED)

include(cmake/Gdlam.cmake)
include(cmake/OpenCV.cmake)
include(cmake/Torch.cmake)

enable_testing()

add_subdirectory(proto)
add_subdirectory(common)
add_subdirectory(config)
add_subdirectory(sharding)
add_subdirectory(data)
add_subdirectory(model)
add_subdirectory(checkpoints)
add_subdirectory(worker)
add_subdirectory(coordinator)
add_subdirectory(apps)
add_subdirectory(tests)
add_subdirectory(bench)
