# sepadj_drivers: FrameSource interface and its backends (player/recorder,
# aravis, libcamera). Depends on core and camera SDKs; core never depends on it.
file(GLOB_RECURSE SEPADJ_DRIVERS_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
list(FILTER SEPADJ_DRIVERS_SOURCES EXCLUDE REGEX "_test\\.cc$|_benchmark\\.cc$")
add_library(sepadj_drivers STATIC ${SEPADJ_DRIVERS_SOURCES})
target_include_directories(sepadj_drivers PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(sepadj_drivers PUBLIC sepadj_core Threads::Threads
                      PRIVATE PkgConfig::ARAVIS PkgConfig::LIBCAMERA ZLIB::ZLIB)
sepadj_precompile_headers(sepadj_drivers Eigen/Core nlohmann/json.hpp spdlog/spdlog.h atomic chrono
                          memory mutex string thread vector)
