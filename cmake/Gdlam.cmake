# gdlam_library(name SOURCES ... DEPS ...): one library per folder (DESIGN 3), warnings on.
function(gdlam_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  add_library(${name} STATIC ${ARG_SOURCES})
  target_include_directories(${name} PUBLIC ${PROJECT_SOURCE_DIR})
  target_compile_options(${name} PRIVATE ${GDLAM_WARNINGS})
  target_link_libraries(${name} PUBLIC ${ARG_DEPS})
  add_library(gdlam::${name} ALIAS ${name})
endfunction()

# gdlam_test(name SOURCES ... DEPS ... [PREFIX p.] [WHOLE]): a GoogleTest binary registered with
# CTest, one CTest test per case; WHOLE: the binary as one CTest test. A LibTorch process takes
# about 1.3 s to start here (its operator registration), more than most cases take, so the
# LibTorch test binaries run whole (their cases pass in one process as they do apart); test_model
# and test_cuda stay per case, since the GPU check runs their cases by name.
function(gdlam_test name)
  cmake_parse_arguments(ARG "WHOLE" "PREFIX" "SOURCES;DEPS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_compile_options(${name} PRIVATE ${GDLAM_WARNINGS})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} GTest::gtest GTest::gtest_main)
  if(ARG_WHOLE)
    add_test(NAME ${ARG_PREFIX}${name} COMMAND ${name})
    set_tests_properties(${ARG_PREFIX}${name} PROPERTIES TIMEOUT 600)
  else()
    include(GoogleTest)
    gtest_discover_tests(${name} TEST_PREFIX "${ARG_PREFIX}" DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)
  endif()
endfunction()
