# daemon/: the sepadjd service, the sepadj CLI, and what only they link
# (yaml-cpp, Cyclone DDS, libsystemd). sepadj_daemon holds everything but
# the two main() files, so that tests link the same code.

# DDS types: sepadj.idl compiled by idlc at build time (C type support).
idlc_generate(TARGET sepadj_idl FILES ${CMAKE_CURRENT_SOURCE_DIR}/idl/sepadj.idl
              DEFAULT_EXTENSIBILITY final)

file(GLOB SEPADJ_DAEMON_SOURCES CONFIGURE_DEPENDS
     ${CMAKE_CURRENT_SOURCE_DIR}/config/*.cc
     ${CMAKE_CURRENT_SOURCE_DIR}/dds/*.cc
     ${CMAKE_CURRENT_SOURCE_DIR}/output/*.cc
     ${CMAKE_CURRENT_SOURCE_DIR}/service/*.cc)
add_library(sepadj_daemon STATIC ${SEPADJ_DAEMON_SOURCES})
target_include_directories(sepadj_daemon PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(sepadj_daemon PUBLIC sepadj_core sepadj_drivers sepadj_idl yaml-cpp CycloneDDS::ddsc
                      PkgConfig::SYSTEMD Threads::Threads)
sepadj_precompile_headers(sepadj_daemon Eigen/Core nlohmann/json.hpp spdlog/spdlog.h
                          yaml-cpp/yaml.h atomic chrono memory mutex string thread vector)

file(GLOB SEPADJ_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cli/*.cc)
add_executable(sepadj ${SEPADJ_CLI_SOURCES})
# One translation unit per few commands: they parse the same heavy headers
# (CLI11, nlohmann-json, spdlog, Eigen), which was most of their compile time.
set_target_properties(sepadj PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 8)
target_link_libraries(sepadj PRIVATE sepadj_daemon sepadj_drivers CLI11::CLI11 opencv_imgcodecs)

add_executable(sepadjd ${CMAKE_CURRENT_SOURCE_DIR}/sepadjd/main.cc)
target_link_libraries(sepadjd PRIVATE sepadj_daemon CLI11::CLI11)
if(SEPADJ_SANITIZE)
  # Command-line parsing and printing: -Og halves their compile time under
  # the sanitizers; the libraries they call keep the preset's optimisation.
  target_compile_options(sepadj PRIVATE -Og)
  target_compile_options(sepadjd PRIVATE -Og)
elseif(SEPADJ_LIGHT_FRONTENDS)
  target_compile_options(sepadj PRIVATE -O1)
  target_compile_options(sepadjd PRIVATE -O1)
endif()

include(GNUInstallDirs)
install(TARGETS sepadj RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(TARGETS sepadjd RUNTIME DESTINATION ${CMAKE_INSTALL_SBINDIR})
install(FILES ${CMAKE_CURRENT_SOURCE_DIR}/idl/sepadj.idl DESTINATION ${CMAKE_INSTALL_DATADIR}/sepadj/idl)
install(FILES ${PROJECT_SOURCE_DIR}/systemd/sepadj.service DESTINATION lib/systemd/system)
install(FILES ${PROJECT_SOURCE_DIR}/systemd/sepadj-sysusers.conf DESTINATION lib/sysusers.d
        RENAME sepadj.conf)
install(FILES ${PROJECT_SOURCE_DIR}/systemd/sepadj-tmpfiles.conf DESTINATION lib/tmpfiles.d
        RENAME sepadj.conf)
install(FILES ${PROJECT_SOURCE_DIR}/config/demo.yaml ${PROJECT_SOURCE_DIR}/config/example-cell.yaml
              ${PROJECT_SOURCE_DIR}/config/cyclonedds-loopback.xml
              ${PROJECT_SOURCE_DIR}/config/example-control.csv
        DESTINATION ${CMAKE_INSTALL_DATADIR}/sepadj/config)
install(DIRECTORY ${PROJECT_SOURCE_DIR}/config/calibration
        DESTINATION ${CMAKE_INSTALL_DATADIR}/sepadj/config)
install(FILES ${PROJECT_SOURCE_DIR}/tools/python/subscribe_targets.py
        DESTINATION ${CMAKE_INSTALL_DATADIR}/sepadj/python)
