#include "core/camera/camera_model.h"

#include <Eigen/LU>
#include <cmath>

namespace sepadj {
namespace {

constexpr std::string_view kOpenCvNames[] = {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"};
constexpr std::string_view kPhotogrammetricNames[] = {"c_mm", "xp_mm", "yp_mm", "k1", "k2",
                                                      "k3",   "p1",    "p2",    "b1", "b2"};

}  // namespace

std::string_view ModelName(CameraModel model) {
  return model == CameraModel::kOpenCv ? "opencv" : "photogrammetric";
}

std::optional<CameraModel> ModelFromName(std::string_view name) {
  if (name == "opencv") return CameraModel::kOpenCv;
  if (name == "photogrammetric") return CameraModel::kPhotogrammetric;
  return std::nullopt;
}

std::span<const std::string_view> IntrinsicNames(CameraModel model) {
  if (model == CameraModel::kOpenCv) return kOpenCvNames;
  return kPhotogrammetricNames;
}

int IntrinsicCount(CameraModel model) { return static_cast<int>(IntrinsicNames(model).size()); }

std::optional<int> IntrinsicIndex(CameraModel model, std::string_view name) {
  const auto names = IntrinsicNames(model);
  for (size_t i = 0; i < names.size(); ++i) {
    if (names[i] == name) return static_cast<int>(i);
  }
  return std::nullopt;
}

bool IntrinsicMustBePositive(CameraModel model, int index) {
  if (model == CameraModel::kOpenCv) {
    return index == opencv_index::kFx || index == opencv_index::kFy;
  }
  return index == photogrammetric_index::kC;
}

std::optional<Eigen::Vector2d> Project(const Intrinsics& k, const Eigen::Vector3d& point_in_cam) {
  if (!(point_in_cam.z() > 0)) return std::nullopt;
  if (k.model == CameraModel::kOpenCv) {
    // The residual of the observation (0, 0) is minus the projection.
    Eigen::Vector2d r;
    internal::OpenCvResidual(k, point_in_cam, Eigen::Vector2d::Zero(), &r, nullptr, nullptr);
    return Eigen::Vector2d(-r);
  }
  // Photogrammetric: the correction acts on the measured coordinates, so the
  // imaged pixel solves residual(u, v) = 0. Newton on (u, v), starting from
  // the undistorted pixel; d r / d(u, v) comes from d r / d(xp, yp).
  using namespace photogrammetric_index;
  const double sx = k.pixel_size_mm[0], sy = k.pixel_size_mm[1];
  const double c = k[kC];
  Eigen::Vector2d uv((c * point_in_cam.x() / point_in_cam.z() + k[kXp]) / sx,
                     (c * point_in_cam.y() / point_in_cam.z() + k[kYp]) / sy);
  Eigen::Vector2d r;
  IntrinsicsJacobian dk;
  for (int it = 0; it < 50; ++it) {
    internal::PhotogrammetricResidual(k, point_in_cam, uv, &r, nullptr, &dk);
    // x = u sx - xp, so d r / d u = -sx * d r / d xp; y = yp - v sy, so
    // d r / d v = -sy * d r / d yp.
    Eigen::Matrix2d j;
    j.col(0) = -sx * dk.col(kXp);
    j.col(1) = -sy * dk.col(kYp);
    const Eigen::Vector2d step = j.inverse() * r;
    if (!step.allFinite()) return std::nullopt;
    uv -= step;
    if (step.norm() < 1e-12) return uv;
  }
  return std::nullopt;
}

}  // namespace sepadj
