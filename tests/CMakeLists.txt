include(GoogleTest)
# One executable per *_test.cc below tests/, named after the file.
file(GLOB_RECURSE SEPADJ_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_test.cc)
foreach(src ${SEPADJ_TEST_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE sepadj_core GTest::gtest GTest::gtest_main)
  target_compile_definitions(${name} PRIVATE
    SEPADJ_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    SEPADJ_CLI="$<TARGET_FILE:sepadj>")
  if(name MATCHES "cli")
    add_dependencies(${name} sepadj)  # runs the CLI as a process
  endif()
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
endforeach()
