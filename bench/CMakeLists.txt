# The benchmark library behind `gdlam bench` (issue 11): the step bench and the suite that runs
# every ratio in one go. The bench_* programs below are the pieces it runs in child processes.
gdlam_library(gdlam_bench SOURCES step_bench.cpp suite.cpp
  DEPS gdlam_worker gdlam_model gdlam_config gdlam_common nlohmann_json::nlohmann_json)
gdlam_use_torch(gdlam_bench)

add_executable(bench_data bench_data.cpp)
target_compile_options(bench_data PRIVATE ${GDLAM_WARNINGS})
target_link_libraries(bench_data PRIVATE gdlam_data gdlam_config)
set_target_properties(bench_data PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

add_executable(bench_synth_view bench_synth_view.cpp)
target_compile_options(bench_synth_view PRIVATE ${GDLAM_WARNINGS})
find_package(Eigen3 REQUIRED NO_MODULE)
target_link_libraries(bench_synth_view PRIVATE gdlam_data Eigen3::Eigen)
set_target_properties(bench_synth_view PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

add_executable(bench_matmul bench_matmul.cpp)
target_compile_options(bench_matmul PRIVATE ${GDLAM_WARNINGS})
gdlam_use_torch(bench_matmul)
target_link_libraries(bench_matmul PRIVATE ${CMAKE_DL_LIBS})
set_target_properties(bench_matmul PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

add_executable(bench_model bench_model.cpp)
target_compile_options(bench_model PRIVATE ${GDLAM_WARNINGS})
target_link_libraries(bench_model PRIVATE gdlam_bench gdlam_model gdlam_config)
gdlam_use_torch(bench_model)
set_target_properties(bench_model PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

add_executable(bench_allreduce bench_allreduce.cpp)
target_compile_options(bench_allreduce PRIVATE ${GDLAM_WARNINGS})
target_link_libraries(bench_allreduce PRIVATE gdlam_worker)
gdlam_use_torch(bench_allreduce)
set_target_properties(bench_allreduce PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

add_executable(bench_checkpoint bench_checkpoint.cpp)
target_compile_options(bench_checkpoint PRIVATE ${GDLAM_WARNINGS})
target_link_libraries(bench_checkpoint PRIVATE gdlam_worker gdlam_checkpoints gdlam_model gdlam_config)
gdlam_use_torch(bench_checkpoint)
set_target_properties(bench_checkpoint PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

add_executable(bench_optimizer bench_optimizer.cpp)
target_compile_options(bench_optimizer PRIVATE ${GDLAM_WARNINGS})
target_link_libraries(bench_optimizer PRIVATE gdlam_worker)
gdlam_use_torch(bench_optimizer)
set_target_properties(bench_optimizer PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

add_executable(bench_ingest bench_ingest.cpp)
target_compile_options(bench_ingest PRIVATE ${GDLAM_WARNINGS})
target_link_libraries(bench_ingest PRIVATE gdlam_data gdlam_config)
set_target_properties(bench_ingest PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
