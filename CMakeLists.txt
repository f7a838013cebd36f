cmake_minimum_required(VERSION 3.25)
project(sepadj VERSION 0.1.0 LANGUAGES CXX C)  # C: the idlc-generated type support

# Layers, bottom to top (each may depend only on those above it in this list):
#   core     pure computation: Eigen, OpenCV, nlohmann-json, spdlog
#   drivers  FrameSource backends: core + camera SDKs
#   daemon   sepadjd and the sepadj CLI: everything
# tests/ and bench/ may depend on everything; Ceres only in bench/ and tests
# that compare against it.

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "" FORCE)
endif()

option(SEPADJ_NATIVE "Compile for the build machine's CPU (-march=native)" OFF)
option(SEPADJ_SANITIZE "Build with AddressSanitizer and UBSan" OFF)
option(SEPADJ_BUILD_TESTS "Build the tests" ON)
option(SEPADJ_BUILD_BENCH "Build the benchmarks" ON)
# CI: the test programs and the command-line front-ends at -O1 (about half
# their compile time); the libraries, the code under test, keep the build
# type's optimisation. Never for a build that is installed or benchmarked.
option(SEPADJ_LIGHT_FRONTENDS "Tests and CLI front-ends at -O1 (CI time)" OFF)

# The portable build targets x86-64-v3 (AVX2 + FMA), the floor of current
# industrial PCs; SEPADJ_NATIVE adds whatever the build machine has.
if(SEPADJ_NATIVE)
  add_compile_options(-march=native)
elseif(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64")
  add_compile_options(-march=x86-64-v3)
endif()
add_compile_options(-Wall -Wextra -Wno-unused-parameter)
# GCC contracts a * b + c into an FMA across statements (-ffp-contract=fast,
# its default also with -std=c++20); Clang only within one expression. The
# same contraction rule under both (the ASan tree is Clang's): rounding that
# differs by compiler would otherwise decide the tests' threshold cases.
if(CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  add_compile_options(-ffp-contract=fast)
endif()
# GCC's garbage collector: collect only past 4 GiB. It changes nothing in
# the code (the objects are identical) and saves 8-24 % of a unit's compile
# time (both builds at once, same load: separate_adjustment.cc 66.5 against
# 72.6 s, sweep_kernel_test.cc 41.6 / 49.2, network_io_test.cc 8.5 / 11.2);
# a unit then peaks at 2.5 GB instead of 2.0.
add_compile_options("$<$<COMPILE_LANG_AND_ID:CXX,GNU>:--param=ggc-min-expand=100;--param=ggc-min-heapsize=4194304>")
# UBSan without its alignment and null checks: they instrument every
# reference and pointer use, which in the Eigen code is 2.3x the compile time
# of the rest of ASan + UBSan together (core/network/validate.cc at -O1: 118 s
# of CPU with them, 50 s without, 43 s ASan alone; .text 4.7 MB vs 1.7 MB).
# A null dereference still stops the test under ASan (SEGV report); x86 has
# no alignment traps, and C++17's aligned new keeps Eigen's fixed-size types
# aligned. The arithmetic, bounds, shift, enum/bool, return, vptr and
# pointer-overflow checks stay on.
if(SEPADJ_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize=alignment,null
                      -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

# A library's precompiled headers (the headers most of its units include,
# parsed once), for its C++ units only: a library may also compile C (the
# daemon's IDL type support).
function(sepadj_precompile_headers target)
  set(headers ${ARGN})
  list(TRANSFORM headers REPLACE "(.+)" "$<$<COMPILE_LANGUAGE:CXX>:<\\1$<ANGLE-R>>")
  target_precompile_headers(${target} PRIVATE ${headers})
endfunction()

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(spdlog REQUIRED)
include(cmake/OpenCVModules.cmake)
sepadj_opencv_modules(4.6 core imgproc calib3d imgcodecs features2d)
find_package(CLI11 REQUIRED)
find_package(Threads REQUIRED)
find_package(PkgConfig REQUIRED)
find_package(ZLIB REQUIRED)
# libaravis-0.8's .pc requires libusb-1.0's (libusb-1.0-0-dev).
pkg_check_modules(ARAVIS REQUIRED IMPORTED_TARGET aravis-0.8)
pkg_check_modules(LIBCAMERA REQUIRED IMPORTED_TARGET libcamera)
# daemon/ only (core never links these):
find_package(yaml-cpp 0.7 REQUIRED)
find_package(CycloneDDS 0.10 REQUIRED)  # also brings idlc_generate()
pkg_check_modules(SYSTEMD REQUIRED IMPORTED_TARGET libsystemd)

add_subdirectory(core)
add_subdirectory(drivers)
add_subdirectory(daemon)

if(SEPADJ_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  add_subdirectory(tests)
endif()
if(SEPADJ_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  find_package(Ceres 2.1 QUIET)
  # Debian's CMake package points at the static libceres.a, built for the
  # baseline x86-64: its Eigen template instances then collide with ours
  # (-march=x86-64-v3, other alignment) at link time and the heap is
  # corrupted. The shared library keeps its Eigen to itself.
  find_library(SEPADJ_CERES_SHARED NAMES libceres.so)
  if(Ceres_FOUND AND SEPADJ_CERES_SHARED)
    foreach(config "" _RELEASE _RELWITHDEBINFO _DEBUG _MINSIZEREL)
      set_property(TARGET Ceres::ceres PROPERTY IMPORTED_LOCATION${config} ${SEPADJ_CERES_SHARED})
    endforeach()
  endif()
  add_subdirectory(bench)
endif()
