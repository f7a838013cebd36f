include(GoogleTest)
# One executable per *_test.cc below tests/, named after the file. Tests
# under tests/daemon/ link the daemon library (config, DDS, service); the
# others only sepadj_core.
file(GLOB_RECURSE SEPADJ_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_test.cc)
foreach(src ${SEPADJ_TEST_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  set(properties TIMEOUT 600)
  if(src MATCHES "/tests/daemon/")
    target_link_libraries(${name} PRIVATE sepadj_daemon GTest::gtest GTest::gtest_main)
    # DDS tests use their own domain ids; the lock keeps two of them from
    # discovering each other's participants on loopback all the same.
    if(name MATCHES "dds|listen|python|sepadjd")
      list(APPEND properties RESOURCE_LOCK sepadj_dds)
    endif()
  else()
    target_link_libraries(${name} PRIVATE sepadj_core GTest::gtest GTest::gtest_main)
  endif()
  target_compile_definitions(${name} PRIVATE
    SEPADJ_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    SEPADJ_BINARY_DIR="${PROJECT_BINARY_DIR}"
    SEPADJ_CLI="$<TARGET_FILE:sepadj>"
    SEPADJD="$<TARGET_FILE:sepadjd>"
    SEPADJ_VENV_PYTHON="${PROJECT_SOURCE_DIR}/build/venv/bin/python")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES ${properties})
endforeach()
