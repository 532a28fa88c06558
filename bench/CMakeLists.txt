add_executable(bench_data bench_data.cpp)
target_compile_options(bench_data PRIVATE ${GDLAM_WARNINGS})
target_link_libraries(bench_data PRIVATE gdlam_data gdlam_config)
set_target_properties(bench_data PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

add_executable(bench_matmul bench_matmul.cpp)
target_compile_options(bench_matmul PRIVATE ${GDLAM_WARNINGS})
gdlam_use_torch(bench_matmul)
set_target_properties(bench_matmul PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
