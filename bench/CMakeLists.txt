# Google Benchmark programs: one per *_benchmark.cc here.
file(GLOB SEPADJ_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_benchmark.cc)
foreach(src ${SEPADJ_BENCH_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE sepadj_core sepadj_drivers benchmark::benchmark)
  if(name MATCHES "end_to_end")
    # The daemon's path: runner, output queue, DDS.
    target_link_libraries(${name} PRIVATE sepadj_daemon)
    target_compile_definitions(${name} PRIVATE SEPADJ_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  endif()
  if(name MATCHES "ceres" )
    if(Ceres_FOUND)
      target_link_libraries(${name} PRIVATE Ceres::ceres)
    else()
      set_target_properties(${name} PROPERTIES EXCLUDE_FROM_ALL ON)
    endif()
  endif()
endforeach()

# The kernels' vector operations, counted (not timed): the adjustment's
# sources built over the counting vector type of sweep_kernel.h.
file(GLOB SEPADJ_COUNTED_SOURCES CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/core/adjust/*.cc
     ${PROJECT_SOURCE_DIR}/core/camera/*.cc ${PROJECT_SOURCE_DIR}/core/geometry/*.cc
     ${PROJECT_SOURCE_DIR}/core/network/*.cc ${PROJECT_SOURCE_DIR}/core/sim/network_sim.cc)
add_executable(kernel_op_count kernel_op_count.cc ${SEPADJ_COUNTED_SOURCES})
target_include_directories(kernel_op_count PRIVATE ${PROJECT_SOURCE_DIR})
target_compile_definitions(kernel_op_count PRIVATE SEPADJ_COUNT_OPS)
target_link_libraries(kernel_op_count PRIVATE Eigen3::Eigen nlohmann_json::nlohmann_json
                      spdlog::spdlog opencv_core opencv_calib3d Threads::Threads)
