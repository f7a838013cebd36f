// A network: one adjustment problem of shared/spec/network-format.md —
// cameras, target points and the image observations that tie them — held
// in memory as the solvers use it.
//
// Cameras and points are referred to by their index in `cameras` and
// `points`; the string / integer ids of the file are kept beside them.
// The mutable parts (camera poses, intrinsics, point coordinates) are the
// current estimates: a solver reads its starting values from them and
// writes its solution back, so a network is also the warm start of the next
// solve. Control values are kept apart from the estimates.
//
// Conventions: pose is cam_from_world (OpenCV frame, X_cam = R X + t);
// coordinates in the network's unit; observations in pixels, the centre of
// the top-left pixel at (0, 0).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "core/camera/camera_model.h"
#include "core/geometry/rigid.h"

namespace sepadj {

struct Camera {
  std::string id;
  int width = 0;
  int height = 0;
  Intrinsics intrinsics;
  Rigid3 cam_from_world;
  bool fixed = false;  // pose not adjusted
  // Indices into intrinsics.values adjusted with the pose (self-calibration).
  std::vector<int> adjust_intrinsics;
  // Cameras with the same non-empty group share one set of intrinsics (the
  // solver keeps them equal); empty: none.
  std::string intrinsics_group;
};

struct ControlPoint {
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();    // the control value
  Eigen::Vector3d sigma = Eigen::Vector3d::Zero();  // 0: coordinate fixed
  bool IsFixed(int axis) const { return sigma[axis] == 0.0; }
  bool AllFixed() const { return sigma.isZero(); }
  // The weighted control's term of phi at `point`: the sum over the
  // weighted (not fixed) axes of ((point - xyz) / sigma)^2.
  double Phi(const Eigen::Vector3d& point) const {
    double phi = 0;
    for (int a = 0; a < 3; ++a) {
      if (IsFixed(a)) continue;
      const double d = (point[a] - xyz[a]) / sigma[a];
      phi += d * d;
    }
    return phi;
  }
};

struct Point {
  int64_t id = 0;
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();  // current estimate
  bool is_control = false;
  ControlPoint control;  // meaningful when is_control
  // Whether coordinate `axis` is an unknown of the adjustment.
  bool IsAdjusted(int axis) const { return !is_control || !control.IsFixed(axis); }
};

struct Observation {
  int camera = 0;  // index into Network::cameras
  int point = 0;   // index into Network::points
  Eigen::Vector2d uv = Eigen::Vector2d::Zero();
  Eigen::Vector2d sigma_px = Eigen::Vector2d::Ones();
};

struct Network {
  std::vector<Camera> cameras;
  std::vector<Point> points;
  std::vector<Observation> observations;
  nlohmann::json meta;  // kept, never interpreted (null when absent)

  // Index of a camera / point by id, or -1.
  int CameraIndex(const std::string& id) const;
  int PointIndex(int64_t id) const;
};

// What the datum of a network is (spec "Datum").
enum class DatumKind { kDefined, kFree };

}  // namespace sepadj
