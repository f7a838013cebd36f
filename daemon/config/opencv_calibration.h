// Import of a camera calibration written by OpenCV's cv::FileStorage (YAML
// or XML), as the calibration sample and most calibration tools write it:
//   image_width, image_height   integers
//   camera_matrix               3x3 [fx 0 cx; 0 fy cy; 0 0 1]
//   distortion_coefficients     4 or 5 values k1, k2, p1, p2[, k3]
// It becomes the `opencv` camera model of shared/spec/network-format.md,
// which is exactly cv::projectPoints with those coefficients. OpenCV's
// pixel convention (centre of the top-left pixel at (0, 0)) is ours, so
// nothing is shifted. A camera_matrix with skew is refused (the model has
// none). Not real-time (file I/O).
#pragma once

#include <string>

#include "core/camera/camera_model.h"
#include "core/common/result.h"

namespace sepadj::config {

struct ImportedCalibration {
  int width = 0;
  int height = 0;
  Intrinsics intrinsics;  // model kOpenCv
};

// Errors name the file and the node: "cam0.yml: camera_matrix: missing".
Result<ImportedCalibration> ImportOpenCvCalibration(const std::string& path);

}  // namespace sepadj::config
