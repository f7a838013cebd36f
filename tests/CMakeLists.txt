include(GoogleTest)
# One executable per *_test.cc below tests/, named after the file. Tests
# under tests/daemon/ link the daemon library (config, DDS, service),
# those under tests/drivers/ also sepadj_drivers (and Aravis, for the fake
# camera's own API); GLib and Aravis keep type-system and singleton memory
# until exit, which LeakSanitizer would report: those tests run with the
# narrow suppressions of tests/drivers/lsan.supp.
# Tests named aravis_gv_* start arv-fake-gv-camera-0.8, which binds GVCP
# port 3956 on 127.0.0.1: they share a resource lock so ctest -j never runs
# two at once.
file(GLOB_RECURSE SEPADJ_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_test.cc)
foreach(src ${SEPADJ_TEST_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  if(SEPADJ_SANITIZE)
    # The code under test (the libraries) keeps the preset's optimisation;
    # the test programs themselves, set-up and checks, are built at -Og,
    # which halves their compile time under the sanitizers (CI time).
    target_compile_options(${name} PRIVATE -Og)
  endif()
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
  if(src MATCHES "/tests/drivers/")
    target_link_libraries(${name} PRIVATE sepadj_drivers PkgConfig::ARAVIS)
    list(APPEND properties ENVIRONMENT
         "LSAN_OPTIONS=suppressions=${CMAKE_CURRENT_SOURCE_DIR}/drivers/lsan.supp:print_suppressions=0")
  endif()
  if(name MATCHES "^aravis_gv_")
    list(APPEND properties RESOURCE_LOCK gvcp_port_3956)
  endif()
  if(name MATCHES "cli")
    add_dependencies(${name} sepadj)  # runs the CLI as a process
  endif()
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES ${properties})
endforeach()

# Hardware checks: built, never run by ctest (they need a real camera).
add_executable(libcamera_hardware_check hardware/libcamera_hardware_check.cc)
target_link_libraries(libcamera_hardware_check PRIVATE sepadj_drivers)
