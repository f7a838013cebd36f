#include "daemon/config/opencv_calibration.h"

#include <cmath>
#include <opencv2/core.hpp>

namespace sepadj::config {

Result<ImportedCalibration> ImportOpenCvCalibration(const std::string& path) {
  cv::FileStorage fs;
  try {
    if (!fs.open(path, cv::FileStorage::READ)) {
      return Error{path + ": cannot be opened as an OpenCV FileStorage file (YAML or XML)"};
    }
  } catch (const cv::Exception& e) {
    return Error{path + ": not a valid OpenCV FileStorage file: " + e.msg};
  }
  std::string problems;
  auto add = [&](const std::string& what) {
    if (!problems.empty()) problems += "; ";
    problems += what;
  };
  ImportedCalibration out;
  try {
    for (const char* key : {"image_width", "image_height"}) {
      const cv::FileNode n = fs[key];
      if (n.empty()) {
        add(std::string(key) + ": missing");
      } else if (!n.isInt() || static_cast<int>(n) <= 0) {
        add(std::string(key) + ": expected a positive integer");
      } else {
        (std::string(key) == "image_width" ? out.width : out.height) = static_cast<int>(n);
      }
    }
    cv::Mat k, d;
    if (fs["camera_matrix"].empty()) {
      add("camera_matrix: missing");
    } else {
      fs["camera_matrix"] >> k;
      if (k.rows != 3 || k.cols != 3) {
        add("camera_matrix: expected a 3x3 matrix, got " + std::to_string(k.rows) + "x" +
            std::to_string(k.cols));
        k.release();
      }
    }
    if (fs["distortion_coefficients"].empty()) {
      add("distortion_coefficients: missing");
    } else {
      fs["distortion_coefficients"] >> d;
      if (d.total() != 4 && d.total() != 5) {
        add("distortion_coefficients: expected 4 or 5 values (k1, k2, p1, p2[, k3]), got " +
            std::to_string(d.total()));
        d.release();
      }
    }
    using namespace opencv_index;
    out.intrinsics.model = CameraModel::kOpenCv;
    if (!k.empty()) {
      k.convertTo(k, CV_64F);
      const double fx = k.at<double>(0, 0), fy = k.at<double>(1, 1);
      if (!(fx > 0) || !(fy > 0)) add("camera_matrix: fx and fy must be positive");
      if (k.at<double>(0, 1) != 0) {
        add("camera_matrix: has skew (element 0,1 is not 0); the opencv model has none");
      }
      if (k.at<double>(1, 0) != 0 || k.at<double>(2, 0) != 0 || k.at<double>(2, 1) != 0 ||
          k.at<double>(2, 2) != 1) {
        add("camera_matrix: expected the form [fx 0 cx; 0 fy cy; 0 0 1]");
      }
      out.intrinsics[kFx] = fx;
      out.intrinsics[kFy] = fy;
      out.intrinsics[kCx] = k.at<double>(0, 2);
      out.intrinsics[kCy] = k.at<double>(1, 2);
    }
    if (!d.empty()) {
      d.convertTo(d, CV_64F);
      const double* c = d.ptr<double>();
      out.intrinsics[kK1] = c[0];
      out.intrinsics[kK2] = c[1];
      out.intrinsics[kP1] = c[2];
      out.intrinsics[kP2] = c[3];
      if (d.total() == 5) out.intrinsics[kK3] = c[4];
      for (size_t i = 0; i < d.total(); ++i) {
        if (!std::isfinite(c[i])) add("distortion_coefficients: not finite");
      }
    }
  } catch (const cv::Exception& e) {
    add("unreadable value: " + e.msg);
  }
  if (!problems.empty()) return Error{path + ": " + problems};
  return out;
}

}  // namespace sepadj::config
