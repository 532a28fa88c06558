# gdlam_library(name SOURCES ... DEPS ...): one library per folder (DESIGN 3), warnings on.
function(gdlam_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  add_library(${name} STATIC ${ARG_SOURCES})
  target_include_directories(${name} PUBLIC ${PROJECT_SOURCE_DIR})
  target_compile_options(${name} PRIVATE ${GDLAM_WARNINGS})
  target_link_libraries(${name} PUBLIC ${ARG_DEPS})
  add_library(gdlam::${name} ALIAS ${name})
endfunction()

# gdlam_test(name SOURCES ... DEPS ... [PREFIX p.]): a GoogleTest binary registered with CTest.
function(gdlam_test name)
  cmake_parse_arguments(ARG "" "PREFIX" "SOURCES;DEPS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_compile_options(${name} PRIVATE ${GDLAM_WARNINGS})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} GTest::gtest GTest::gtest_main)
  include(GoogleTest)
  gtest_discover_tests(${name} TEST_PREFIX "${ARG_PREFIX}" DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 300)
endfunction()
