# OpenCV's modules as the imported targets OpenCV's own CMake package
# defines (opencv_core, opencv_imgproc, ...), from Debian's per-module
# packages (libopencv-core-dev, libopencv-imgproc-dev, ...). The package
# that ships OpenCVConfig.cmake, libopencv-dev, also installs every other
# module and their dependencies (VTK, contrib, ...: about 100 packages a
# fresh machine would download for nothing).
#
# sepadj_opencv_modules(VERSION MODULE...) defines opencv_MODULE for each
# MODULE and for the modules it depends on.

set(SEPADJ_OPENCV_DEPENDS_imgproc core)
set(SEPADJ_OPENCV_DEPENDS_imgcodecs imgproc core)
set(SEPADJ_OPENCV_DEPENDS_flann core)
set(SEPADJ_OPENCV_DEPENDS_features2d flann imgproc core)
set(SEPADJ_OPENCV_DEPENDS_calib3d features2d flann imgproc core)

function(sepadj_opencv_module module)
  if(TARGET opencv_${module})
    return()
  endif()
  foreach(dependency ${SEPADJ_OPENCV_DEPENDS_${module}})
    sepadj_opencv_module(${dependency})
  endforeach()
  find_library(SEPADJ_OPENCV_${module}_LIBRARY opencv_${module})
  if(NOT SEPADJ_OPENCV_${module}_LIBRARY)
    message(FATAL_ERROR "OpenCV module ${module}: libopencv_${module}.so not found "
                        "(Debian: libopencv-${module}-dev; scripts/install-deps.sh installs it)")
  endif()
  add_library(opencv_${module} SHARED IMPORTED GLOBAL)
  list(TRANSFORM SEPADJ_OPENCV_DEPENDS_${module} PREPEND opencv_ OUTPUT_VARIABLE dependencies)
  set_target_properties(opencv_${module} PROPERTIES
    IMPORTED_LOCATION ${SEPADJ_OPENCV_${module}_LIBRARY}
    INTERFACE_INCLUDE_DIRECTORIES ${SEPADJ_OPENCV_INCLUDE_DIR}
    INTERFACE_LINK_LIBRARIES "${dependencies}")
endfunction()

function(sepadj_opencv_modules version)
  find_path(SEPADJ_OPENCV_INCLUDE_DIR opencv2/core/version.hpp PATH_SUFFIXES opencv4)
  if(NOT SEPADJ_OPENCV_INCLUDE_DIR)
    message(FATAL_ERROR "OpenCV: opencv2/core/version.hpp not found "
                        "(Debian: libopencv-core-dev; scripts/install-deps.sh installs it)")
  endif()
  file(STRINGS ${SEPADJ_OPENCV_INCLUDE_DIR}/opencv2/core/version.hpp lines
       REGEX "#define CV_VERSION_(MAJOR|MINOR|REVISION) ")
  foreach(part MAJOR MINOR REVISION)
    string(REGEX REPLACE ".*#define CV_VERSION_${part} +([0-9]+).*" "\\1" ${part} "${lines}")
  endforeach()
  set(found ${MAJOR}.${MINOR}.${REVISION})
  if(found VERSION_LESS version)
    message(FATAL_ERROR "OpenCV ${found} in ${SEPADJ_OPENCV_INCLUDE_DIR}: ${version} or newer needed")
  endif()
  message(STATUS "OpenCV ${found} (${SEPADJ_OPENCV_INCLUDE_DIR}): modules ${ARGN}")
  foreach(module ${ARGN})
    sepadj_opencv_module(${module})
  endforeach()
endfunction()
