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
# Compile flags and libraries of a test program of `group` (core: tests of
# core/ and of the CLI as a process; drivers; daemon). The libraries'
# usage requirements decide the flags, so every program of a group can
# reuse one precompiled header (gtest, Eigen, nlohmann-json and the
# standard headers most tests include: parsing them was ~1/5 to 1/2 of a
# test's compile time), built once per group on an anchor target.
function(sepadj_test_settings target group)
  if(SEPADJ_SANITIZE)
    # The code under test (the libraries) keeps the preset's optimisation;
    # the test programs themselves, set-up and checks, are built at -Og.
    target_compile_options(${target} PRIVATE -Og)
  elseif(SEPADJ_LIGHT_FRONTENDS)
    target_compile_options(${target} PRIVATE -O1)
  endif()
  if(group STREQUAL "daemon")
    target_link_libraries(${target} PRIVATE sepadj_daemon GTest::gtest GTest::gtest_main)
  else()
    target_link_libraries(${target} PRIVATE sepadj_core GTest::gtest GTest::gtest_main)
  endif()
  if(group STREQUAL "drivers")
    target_link_libraries(${target} PRIVATE sepadj_drivers PkgConfig::ARAVIS)
  endif()
  target_compile_definitions(${target} PRIVATE
    SEPADJ_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    SEPADJ_BINARY_DIR="${PROJECT_BINARY_DIR}"
    SEPADJ_CLI="$<TARGET_FILE:sepadj>"
    SEPADJD="$<TARGET_FILE:sepadjd>"
    SEPADJ_VENV_PYTHON="${PROJECT_SOURCE_DIR}/build/venv/bin/python")
endfunction()

# The daemon's programs also compile the IDL's generated C: no C++ header
# for it.
set_source_files_properties(${PROJECT_BINARY_DIR}/daemon/sepadj.c PROPERTIES
                            SKIP_PRECOMPILE_HEADERS ON)
foreach(group core drivers daemon)
  add_library(sepadj_test_pch_${group} OBJECT ${CMAKE_CURRENT_SOURCE_DIR}/support/pch_anchor.cc)
  sepadj_test_settings(sepadj_test_pch_${group} ${group})
  set(headers <gtest/gtest.h> <Eigen/Core> <Eigen/Geometry> <nlohmann/json.hpp> <algorithm>
      <chrono> <cmath> <cstdio> <filesystem> <fstream> <map> <random> <string> <thread> <vector>)
  target_precompile_headers(sepadj_test_pch_${group} PRIVATE ${headers})
endforeach()

file(GLOB_RECURSE SEPADJ_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_test.cc)
foreach(src ${SEPADJ_TEST_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  set(group core)
  if(src MATCHES "/tests/daemon/")
    set(group daemon)
  elseif(src MATCHES "/tests/drivers/")
    set(group drivers)
  endif()
  sepadj_test_settings(${name} ${group})
  target_precompile_headers(${name} REUSE_FROM sepadj_test_pch_${group})
  set(properties TIMEOUT 600)
  if(group STREQUAL "daemon" AND name MATCHES "dds|listen|python|sepadjd")
    # DDS tests use their own domain ids; the lock keeps two of them from
    # discovering each other's participants on loopback all the same.
    list(APPEND properties RESOURCE_LOCK sepadj_dds)
  endif()
  if(group STREQUAL "drivers" OR name MATCHES "^aravis_gv_")
    # Aravis and GLib keep process-lifetime allocations (also in a sepadjd
    # these tests start).
    list(APPEND properties ENVIRONMENT
         "LSAN_OPTIONS=suppressions=${CMAKE_CURRENT_SOURCE_DIR}/drivers/lsan.supp:print_suppressions=0")
  endif()
  if(name MATCHES "^aravis_gv_")
    list(APPEND properties RESOURCE_LOCK gvcp_port_3956)
  endif()
  if(name MATCHES "cli")
    add_dependencies(${name} sepadj)  # runs the CLI as a process
  endif()
  # ctest -j starts the tests of highest COST first (a clean tree has no
  # timing data): the two locked groups, run one test at a time (DDS /
  # daemon 67 s, GigE 33 s under ASan), and the longest test (the sweep
  # kernel against its reference, 43 s) would otherwise be left for the end
  # of the phase, one core idle.
  if(name MATCHES "dds|listen|python|sepadjd|^aravis_gv_|^sweep_kernel_test$")
    list(APPEND properties COST 100)
  endif()
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES ${properties})
endforeach()

# Hardware checks: built, never run by ctest (they need a real camera).
add_executable(libcamera_hardware_check hardware/libcamera_hardware_check.cc)
target_link_libraries(libcamera_hardware_check PRIVATE sepadj_drivers)
