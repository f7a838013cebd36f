file(GLOB SEPADJ_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cli/*.cc)
add_executable(sepadj ${SEPADJ_CLI_SOURCES})
target_link_libraries(sepadj PRIVATE sepadj_core CLI11::CLI11 opencv_imgcodecs)
install(TARGETS sepadj RUNTIME DESTINATION bin)
