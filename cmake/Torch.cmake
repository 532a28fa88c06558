# LibTorch's headers cost about 50 s per translation unit on this machine. One precompiled
# <torch/torch.h> is built once (target gdlam_torch_pch) and reused by every target that calls
# gdlam_use_torch(), so each further LibTorch file costs seconds.
find_package(Torch REQUIRED)
add_library(gdlam_torch_pch STATIC ${PROJECT_SOURCE_DIR}/cmake/torch_pch.cpp)
target_compile_options(gdlam_torch_pch PRIVATE ${GDLAM_WARNINGS})
target_link_libraries(gdlam_torch_pch PUBLIC torch)
target_precompile_headers(gdlam_torch_pch PRIVATE <torch/torch.h>)

# gdlam_use_torch(target): link LibTorch and reuse the shared precompiled header.
function(gdlam_use_torch target)
  target_link_libraries(${target} PUBLIC torch)
  target_precompile_headers(${target} REUSE_FROM gdlam_torch_pch)
endfunction()
