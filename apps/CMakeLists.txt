add_executable(gdlam main.cpp cmd_data.cpp)
target_compile_options(gdlam PRIVATE ${GDLAM_WARNINGS})
target_link_libraries(gdlam PRIVATE gdlam_data gdlam_config gdlam_common)
set_target_properties(gdlam PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
