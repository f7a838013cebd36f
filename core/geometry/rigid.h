// Rigid and similarity transforms of 3D space.
//
//   Rigid3       b_from_a:  x_in_b = rotation * x_in_a + translation
//   Similarity3  b_from_a:  x_in_b = scale * rotation * x_in_a + translation
//
// A camera pose is a Rigid3 `cam_from_world` (OpenCV camera frame: x right,
// y down, z forward). Pure value types; real-time safe.
#pragma once

#include <Eigen/Core>

namespace sepadj {

struct Rigid3 {
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();

  Eigen::Vector3d operator*(const Eigen::Vector3d& x) const { return rotation * x + translation; }
  Rigid3 Inverse() const { return {rotation.transpose(), -(rotation.transpose() * translation)}; }
  // The projection centre of a cam_from_world pose, in world coordinates.
  Eigen::Vector3d Center() const { return -(rotation.transpose() * translation); }
};

inline Rigid3 operator*(const Rigid3& c_from_b, const Rigid3& b_from_a) {
  return {c_from_b.rotation * b_from_a.rotation,
          c_from_b.rotation * b_from_a.translation + c_from_b.translation};
}

struct Similarity3 {
  double scale = 1.0;
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();

  Eigen::Vector3d operator*(const Eigen::Vector3d& x) const {
    return scale * (rotation * x) + translation;
  }
  Similarity3 Inverse() const {
    const Eigen::Matrix3d rt = rotation.transpose();
    return {1.0 / scale, rt, -(rt * translation) / scale};
  }
};

// The pose of a camera after the world has been mapped by `new_from_old`:
// the image of every transformed point is unchanged. The scale of the world
// is absorbed (projection is invariant to scaling the camera-frame point).
Rigid3 TransformCamFromWorld(const Rigid3& cam_from_old, const Similarity3& new_from_old);

}  // namespace sepadj
