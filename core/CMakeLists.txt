# sepadj_core: pure computation. Never links a camera SDK, DDS or systemd.
file(GLOB_RECURSE SEPADJ_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
list(FILTER SEPADJ_CORE_SOURCES EXCLUDE REGEX "_test\\.cc$|_benchmark\\.cc$")
add_library(sepadj_core STATIC ${SEPADJ_CORE_SOURCES})
target_include_directories(sepadj_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(sepadj_core PUBLIC Eigen3::Eigen nlohmann_json::nlohmann_json
                      spdlog::spdlog opencv_core opencv_imgproc opencv_calib3d
                      Threads::Threads)
# (Eigen alone is ~1/2 to 3/4 of a small unit's compile time.)
sepadj_precompile_headers(sepadj_core Eigen/Core Eigen/Geometry nlohmann/json.hpp algorithm cmath
                          cstdint map memory string vector)
