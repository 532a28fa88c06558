gdlam_test(test_config SOURCES test_config.cpp DEPS gdlam_config)
target_compile_definitions(test_config PRIVATE GDLAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
gdlam_test(test_npy SOURCES test_npy.cpp DEPS gdlam_common)
gdlam_test(test_host_allocator SOURCES test_host_allocator.cpp DEPS gdlam_common)
gdlam_test(test_episode_store SOURCES test_episode_store.cpp DEPS gdlam_data)
gdlam_test(test_synth_world SOURCES test_synth_world.cpp DEPS gdlam_data gdlam_config)
gdlam_test(test_sharding SOURCES test_sharding.cpp DEPS gdlam_sharding)
gdlam_test(test_pair_loader SOURCES test_pair_loader.cpp DEPS gdlam_data gdlam_config)
gdlam_test(test_video_ingest SOURCES test_video_ingest.cpp DEPS gdlam_data gdlam_config)
gdlam_test(test_ingest_formats SOURCES test_ingest_formats.cpp DEPS gdlam_data gdlam_config)
# The gdlam command end to end: errors are one line and a non-zero exit.
add_test(NAME cli_errors COMMAND ${CMAKE_COMMAND} -DGDLAM=$<TARGET_FILE:gdlam> -DSRC=${PROJECT_SOURCE_DIR}
         -DWORK=${CMAKE_CURRENT_BINARY_DIR}/cli_work -P ${CMAKE_CURRENT_SOURCE_DIR}/cli_errors.cmake)
gdlam_test(test_safetensors SOURCES test_safetensors.cpp DEPS gdlam_common)
# The same tests with the parser itself built under AddressSanitizer: an out-of-bounds read on a
# damaged header fails the test instead of passing by luck.
gdlam_test(test_safetensors_asan
  SOURCES test_safetensors.cpp ${PROJECT_SOURCE_DIR}/common/safetensors.cpp ${PROJECT_SOURCE_DIR}/common/atomic_file.cpp
          ${PROJECT_SOURCE_DIR}/common/error.cpp
  DEPS fmt::fmt nlohmann_json::nlohmann_json PREFIX asan.)
target_include_directories(test_safetensors_asan PRIVATE ${PROJECT_SOURCE_DIR})
target_compile_options(test_safetensors_asan PRIVATE -fsanitize=address -fno-omit-frame-pointer)
target_link_options(test_safetensors_asan PRIVATE -fsanitize=address)
gdlam_test(test_model SOURCES test_model.cpp DEPS gdlam_model gdlam_config)
gdlam_use_torch(test_model)
target_compile_definitions(test_model PRIVATE GDLAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
gdlam_test(test_families SOURCES test_families.cpp DEPS gdlam_model gdlam_config WHOLE)
gdlam_use_torch(test_families)
target_compile_definitions(test_families PRIVATE GDLAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
gdlam_test(test_tokenizer SOURCES test_tokenizer.cpp DEPS gdlam_model WHOLE)
gdlam_use_torch(test_tokenizer)
gdlam_test(test_feature_cache SOURCES test_feature_cache.cpp DEPS gdlam_worker gdlam_data gdlam_model gdlam_config WHOLE)
gdlam_use_torch(test_feature_cache)
target_compile_definitions(test_feature_cache PRIVATE GDLAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
gdlam_test(test_adamw SOURCES test_adamw.cpp DEPS gdlam_worker gdlam_model gdlam_config WHOLE)
gdlam_use_torch(test_adamw)
target_compile_definitions(test_adamw PRIVATE GDLAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

gdlam_test(test_precision SOURCES test_precision.cpp DEPS gdlam_worker gdlam_coordinator gdlam_data gdlam_model gdlam_config
  WHOLE)
gdlam_use_torch(test_precision)
target_compile_definitions(test_precision PRIVATE GDLAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# Evaluation: known-answer tests of every metric (label-free, neural MI, causal protocols).
foreach(t test_eval_metrics test_eval_neural test_eval_causal test_inverse_dynamics)
  gdlam_test(${t} SOURCES ${t}.cpp DEPS gdlam_eval gdlam_config WHOLE)
  gdlam_use_torch(${t})
endforeach()
target_compile_definitions(test_eval_causal PRIVATE GDLAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# MPI integration tests of gdlam train (tests/train_tests.sh), run one at a time: several share
# the two cores and some measure how fast a signal or the watchdog acts.
add_executable(train_check train_check.cpp)
target_compile_options(train_check PRIVATE ${GDLAM_WARNINGS})
target_link_libraries(train_check PRIVATE gdlam_coordinator gdlam_checkpoints)
gdlam_use_torch(train_check)
foreach(case equivalence smoke resume crash flip sigterm watchdog badlaunch nonfinite oom commitfail cache sharding
             mixture family lapa hosts supervisor slurm)
  add_test(NAME train_${case}
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/train_tests.sh ${case} $<TARGET_FILE:gdlam> $<TARGET_FILE:train_check>
                   ${PROJECT_SOURCE_DIR} ${CMAKE_CURRENT_BINARY_DIR}/train_${case})
  set_tests_properties(train_${case} PROPERTIES RUN_SERIAL TRUE TIMEOUT 600)
endforeach()

# The fault matrix in its reduced form (scripts/fault_matrix.sh, 3 of its rows): a worker killed,
# a host lost, every rank preempted; each must end with the tensors of the run without faults.
add_test(NAME fault_matrix
         COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/fault_matrix.sh --rows kill-worker,host-lost,preempt --steps 16
                 --gdlam $<TARGET_FILE:gdlam> --work ${CMAKE_CURRENT_BINARY_DIR}/fault_matrix)
set_tests_properties(fault_matrix PROPERTIES RUN_SERIAL TRUE TIMEOUT 600 SKIP_RETURN_CODE 77)
# The hosts and Slurm need root (network namespaces, the daemons): without it they skip (77).
set_tests_properties(train_hosts train_slurm PROPERTIES SKIP_RETURN_CODE 77)

# Integration tests of gdlam eval and gdlam encode (tests/eval_tests.sh), one at a time: each
# evaluates a tiny run trained on 1 + 1 ranks (once, by the eval_prepare fixture, and copied)
# with the two cores to itself.
add_executable(eval_check eval_check.cpp)
target_compile_options(eval_check PRIVATE ${GDLAM_WARNINGS})
target_link_libraries(eval_check PRIVATE gdlam_data gdlam_config gdlam_common)
add_test(NAME eval_prepare
         COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/eval_tests.sh _prepare $<TARGET_FILE:gdlam> $<TARGET_FILE:eval_check>
                 ${PROJECT_SOURCE_DIR} ${CMAKE_CURRENT_BINARY_DIR}/eval_prepared)
set_tests_properties(eval_prepare PROPERTIES FIXTURES_SETUP eval_run RUN_SERIAL TRUE TIMEOUT 300)
foreach(case checkpoint mpi codes encode badinput flip diagnose study sources)
  add_test(NAME eval_${case}
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/eval_tests.sh ${case} $<TARGET_FILE:gdlam> $<TARGET_FILE:eval_check>
                   ${PROJECT_SOURCE_DIR} ${CMAKE_CURRENT_BINARY_DIR}/eval_${case})
  set_tests_properties(eval_${case} PROPERTIES RUN_SERIAL TRUE TIMEOUT 300 FIXTURES_REQUIRED eval_run
                       ENVIRONMENT GDLAM_EVAL_PREPARED=${CMAKE_CURRENT_BINARY_DIR}/eval_prepared)
endforeach()

# The CUDA code path against the CPU (tests/test_cuda.cpp): compiled wherever the CUDA code is,
# skipped with one line where no GPU is visible.
if(GDLAM_CUDA)
  gdlam_test(test_cuda SOURCES test_cuda.cpp DEPS gdlam_eval gdlam_worker gdlam_coordinator gdlam_data gdlam_model gdlam_config)
  gdlam_use_torch(test_cuda)
  target_compile_definitions(test_cuda PRIVATE GDLAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endif()
