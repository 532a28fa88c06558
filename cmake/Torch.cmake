# LibTorch 2.11 or later. By default the pinned PyTorch wheel that scripts/setup.sh installs into
# GDLAM_TORCH_VENV; -DTorch_DIR=<libtorch>/share/cmake/Torch picks another (a cluster's module,
# the libtorch archive).
#
# GDLAM_CUDA: compile and link the CUDA code path (c10::cuda device guards, events, the CUDA
# tests). ON by default where the CUDA toolkit is found, so the CUDA code is built on every build
# and cannot rot unseen even on machines without a GPU; -DGDLAM_CUDA=OFF builds for the CPU only
# and then needs no CUDA toolkit, whatever the LibTorch.
set(GDLAM_TORCH_VENV /opt/gdlam/torch-2.11.0 CACHE PATH "virtual environment holding the pinned PyTorch wheel")
set(GDLAM_TORCH_MIN_VERSION 2.11)

if(NOT Torch_DIR)
  file(GLOB _gdlam_torch_dirs "${GDLAM_TORCH_VENV}/lib/python3*/site-packages/torch/share/cmake/Torch")
  list(LENGTH _gdlam_torch_dirs _n)
  if(_n EQUAL 0)
    message(FATAL_ERROR "LibTorch not found: no PyTorch wheel in ${GDLAM_TORCH_VENV} (run ./scripts/setup.sh, "
                        "or pass -DTorch_DIR=<libtorch>/share/cmake/Torch for a LibTorch >= ${GDLAM_TORCH_MIN_VERSION})")
  endif()
  list(GET _gdlam_torch_dirs 0 _dir)
  set(Torch_DIR "${_dir}" CACHE PATH "LibTorch's CMake config folder" FORCE)
endif()
get_filename_component(GDLAM_TORCH_PREFIX "${Torch_DIR}/../../.." ABSOLUTE)

# LibTorch's include folder also holds the protobuf and fmt headers it was built with (older
# protobuf, newer fmt than Debian's). Ahead of the system folders they would shadow the ones our
# code links against, so targets see a copy of that folder made of links to everything but those
# two; <torch/torch.h> does not use either.
set(GDLAM_TORCH_INCLUDE "${CMAKE_BINARY_DIR}/torch-include")
file(REMOVE_RECURSE "${GDLAM_TORCH_INCLUDE}")
file(MAKE_DIRECTORY "${GDLAM_TORCH_INCLUDE}")
file(GLOB _entries RELATIVE "${GDLAM_TORCH_PREFIX}/include" "${GDLAM_TORCH_PREFIX}/include/*")
foreach(_e IN LISTS _entries)
  if(NOT _e STREQUAL "google" AND NOT _e STREQUAL "fmt")
    file(CREATE_LINK "${GDLAM_TORCH_PREFIX}/include/${_e}" "${GDLAM_TORCH_INCLUDE}/${_e}" SYMBOLIC)
  endif()
endforeach()
set(_torch_includes "${GDLAM_TORCH_INCLUDE}" "${GDLAM_TORCH_INCLUDE}/torch/csrc/api/include")

include(CheckLanguage)
check_language(CUDA)
if(CMAKE_CUDA_COMPILER)
  set(_cuda_default ON)
else()
  set(_cuda_default OFF)
endif()
option(GDLAM_CUDA "Build the CUDA code path (needs the CUDA toolkit and a CUDA LibTorch)" ${_cuda_default})

if(GDLAM_CUDA)
  # LibTorch's own config: finds the toolkit, cuDNN, NVRTC and sets the CUDA link interface. Its
  # find_library calls name the LibTorch folder as PATHS, which CMake searches after the system
  # folders: with a second LibTorch installed (Debian's libtorch-dev), they took that one's
  # libtorch.so and libc10.so, and its Caffe2 config. Found here first, in the chosen LibTorch.
  set(Caffe2_DIR "${GDLAM_TORCH_PREFIX}/share/cmake/Caffe2" CACHE PATH "LibTorch's Caffe2 config folder" FORCE)
  foreach(_lib torch torch_cpu torch_cuda c10 c10_cuda caffe2_nvrtc kineto)
    find_library(${_lib}_LIBRARY ${_lib} PATHS "${GDLAM_TORCH_PREFIX}/lib" NO_DEFAULT_PATH)
  endforeach()
  set(TORCH_LIBRARY "${torch_LIBRARY}" CACHE FILEPATH "LibTorch's libtorch" FORCE)
  set(C10_CUDA_LIBRARY "${c10_cuda_LIBRARY}" CACHE FILEPATH "LibTorch's libc10_cuda" FORCE)
  set(CAFFE2_NVRTC_LIBRARY "${caffe2_nvrtc_LIBRARY}" CACHE FILEPATH "LibTorch's libcaffe2_nvrtc" FORCE)
  if(NOT kineto_LIBRARY)
    set(kineto_LIBRARY "" CACHE FILEPATH "LibTorch's kineto (none in the wheel)" FORCE)
  endif()
  find_package(Torch REQUIRED CONFIG)
  if(NOT TARGET c10_cuda AND NOT C10_CUDA_LIBRARY)
    message(FATAL_ERROR "GDLAM_CUDA=ON but the LibTorch in ${GDLAM_TORCH_PREFIX} has no CUDA (use -DGDLAM_CUDA=OFF)")
  endif()
  set(GDLAM_TORCH_VERSION ${Torch_VERSION})
  # NCCL for the gradients of CUDA workers (worker/nccl_reducer.h): the copy LibTorch itself loads
  # (the wheel's nvidia/nccl), else the CUDA toolkit's. Without it CUDA workers reduce over MPI.
  find_path(GDLAM_NCCL_INCLUDE nccl.h PATHS "${GDLAM_TORCH_PREFIX}/../nvidia/nccl/include" NO_DEFAULT_PATH)
  find_library(GDLAM_NCCL_LIBRARY NAMES libnccl.so.2 nccl PATHS "${GDLAM_TORCH_PREFIX}/../nvidia/nccl/lib" NO_DEFAULT_PATH)
  find_path(GDLAM_NCCL_INCLUDE nccl.h HINTS ${CUDAToolkit_INCLUDE_DIRS} /usr/local/cuda/include)
  find_library(GDLAM_NCCL_LIBRARY NAMES nccl libnccl.so.2 HINTS ${CUDAToolkit_LIBRARY_DIR} /usr/local/cuda/lib /usr/local/cuda/lib64)
  if(GDLAM_NCCL_INCLUDE AND GDLAM_NCCL_LIBRARY)
    set(GDLAM_NCCL ON)
    message(STATUS "gdlam: NCCL from ${GDLAM_NCCL_LIBRARY}")
  else()
    set(GDLAM_NCCL OFF)
    message(STATUS "gdlam: no NCCL found: CUDA workers reduce their gradients over MPI")
  endif()
  foreach(_t IN ITEMS torch torch_cpu torch_cuda c10 c10_cuda headeronly)
    if(TARGET ${_t})
      get_target_property(_inc ${_t} INTERFACE_INCLUDE_DIRECTORIES)
      if(_inc)
        list(FILTER _inc EXCLUDE REGEX "^${GDLAM_TORCH_PREFIX}/include")
        set_target_properties(${_t} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_torch_includes};${_inc}")
      endif()
    endif()
  endforeach()
else()
  # CPU only: LibTorch's config would insist on the CUDA toolkit whenever the LibTorch was built
  # with CUDA (the PyPI wheel is), so the target is made here from the libraries and headers.
  # The version macros moved to torch/headeronly/version.h in 2.10; older ones keep them in the C++ API's.
  set(_version_file "${GDLAM_TORCH_PREFIX}/include/torch/headeronly/version.h")
  if(NOT EXISTS "${_version_file}")
    set(_version_file "${GDLAM_TORCH_PREFIX}/include/torch/csrc/api/include/torch/version.h")
  endif()
  file(READ "${_version_file}" _version_h)
  string(REGEX MATCH "TORCH_VERSION_MAJOR ([0-9]+)" _ "${_version_h}")
  set(_major ${CMAKE_MATCH_1})
  string(REGEX MATCH "TORCH_VERSION_MINOR ([0-9]+)" _ "${_version_h}")
  set(GDLAM_TORCH_VERSION ${_major}.${CMAKE_MATCH_1})
  find_library(_torch_lib torch PATHS "${GDLAM_TORCH_PREFIX}/lib" NO_DEFAULT_PATH REQUIRED)
  find_library(_torch_cpu_lib torch_cpu PATHS "${GDLAM_TORCH_PREFIX}/lib" NO_DEFAULT_PATH REQUIRED)
  find_library(_c10_lib c10 PATHS "${GDLAM_TORCH_PREFIX}/lib" NO_DEFAULT_PATH REQUIRED)
  add_library(torch INTERFACE IMPORTED)
  target_include_directories(torch SYSTEM INTERFACE ${_torch_includes})
  target_link_libraries(torch INTERFACE ${_torch_lib} ${_torch_cpu_lib} ${_c10_lib})
  # The PyPI wheels and the cxx11 libtorch archives since 2.7 use the new libstdc++ ABI.
  target_compile_definitions(torch INTERFACE _GLIBCXX_USE_CXX11_ABI=1)
endif()
if(GDLAM_TORCH_VERSION VERSION_LESS GDLAM_TORCH_MIN_VERSION)
  message(FATAL_ERROR "LibTorch ${GDLAM_TORCH_VERSION} in ${GDLAM_TORCH_PREFIX}: gdlam needs ${GDLAM_TORCH_MIN_VERSION} "
                      "or later (fused attention); run ./scripts/setup.sh or pass another -DTorch_DIR")
endif()
message(STATUS "gdlam: LibTorch ${GDLAM_TORCH_VERSION} from ${GDLAM_TORCH_PREFIX}, CUDA code path ${GDLAM_CUDA}")

# The PyTorch wheel's libtorch.so and libtorch_cpu.so export copies of libstdc++'s
# std::filesystem (built with an older toolchain); found first, fs::remove_all from our code
# jumped to a null pointer. libstdc++ goes first among every program's libraries, so the
# dynamic linker binds those names to it.
add_link_options("LINKER:--push-state,--no-as-needed" -lstdc++ "LINKER:--pop-state")

# LibTorch's headers cost about 50 s per translation unit on this machine. One precompiled
# <torch/torch.h> is built once (target gdlam_torch_pch) and reused by every target that calls
# gdlam_use_torch(), so each further LibTorch file costs seconds.
add_library(gdlam_torch_pch STATIC ${PROJECT_SOURCE_DIR}/cmake/torch_pch.cpp)
target_compile_options(gdlam_torch_pch PRIVATE ${GDLAM_WARNINGS})
target_link_libraries(gdlam_torch_pch PUBLIC torch)
if(GDLAM_CUDA)
  # Every file sees the same macro, so the shared precompiled header stays valid for all.
  target_compile_definitions(gdlam_torch_pch PUBLIC GDLAM_WITH_CUDA=1)
  if(GDLAM_NCCL)
    target_compile_definitions(gdlam_torch_pch PUBLIC GDLAM_WITH_NCCL=1)
    target_include_directories(gdlam_torch_pch SYSTEM PUBLIC "${GDLAM_NCCL_INCLUDE}")
    target_link_libraries(gdlam_torch_pch PUBLIC "${GDLAM_NCCL_LIBRARY}")
  endif()
endif()
target_precompile_headers(gdlam_torch_pch PRIVATE <torch/torch.h>)

# gdlam_use_torch(target): link LibTorch and reuse the shared precompiled header.
function(gdlam_use_torch target)
  target_link_libraries(${target} PUBLIC gdlam_torch_pch)
  target_precompile_headers(${target} REUSE_FROM gdlam_torch_pch)
endfunction()
