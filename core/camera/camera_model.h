// Camera models of shared/spec/network-format.md, with the residual of an
// image observation and its analytic derivatives.
//
// Both models work on the point in the OpenCV camera frame,
// point_in_cam = cam_from_world * point_in_world (x right, y down, z forward).
// For the photogrammetric model the image-space frame of the spec is
// (Xi, Yi, Zi) = (x, -y, -z) of that frame, because R = diag(1,-1,-1) * M.
//
// Residuals, in pixels, exactly as the spec defines them:
//   opencv:           r = (u_obs, v_obs) - Project(point_in_cam)
//   photogrammetric:  r = ((-c Xi/Zi) - (x + dx)) / sx,
//                         ((-c Yi/Zi) - (y + dy)) / sy
//                     with x, y, dx, dy computed from the *measured* (u, v).
//
// Intrinsics::values holds the model's parameters in the order of
// IntrinsicNames(model) (opencv: fx fy cx cy k1 k2 p1 p2 k3; photogrammetric:
// c_mm xp_mm yp_mm k1 k2 k3 p1 p2 b1 b2). pixel_size_mm is a property of the
// sensor and never adjusted.
//
// All functions here are allocation-free and real-time safe.
#pragma once

#include <Eigen/Core>
#include <array>
#include <optional>
#include <span>
#include <string_view>

namespace sepadj {

enum class CameraModel { kOpenCv, kPhotogrammetric };

inline constexpr int kMaxIntrinsics = 10;

struct Intrinsics {
  CameraModel model = CameraModel::kOpenCv;
  std::array<double, kMaxIntrinsics> values{};
  Eigen::Vector2d pixel_size_mm = Eigen::Vector2d::Zero();  // photogrammetric

  double& operator[](int i) { return values[i]; }
  double operator[](int i) const { return values[i]; }
};

using IntrinsicsJacobian = Eigen::Matrix<double, 2, kMaxIntrinsics>;

std::string_view ModelName(CameraModel model);
std::optional<CameraModel> ModelFromName(std::string_view name);
std::span<const std::string_view> IntrinsicNames(CameraModel model);
int IntrinsicCount(CameraModel model);
std::optional<int> IntrinsicIndex(CameraModel model, std::string_view name);
// Parameters that must be positive (fx, fy, c_mm).
bool IntrinsicMustBePositive(CameraModel model, int index);

namespace opencv_index {
enum : int { kFx, kFy, kCx, kCy, kK1, kK2, kP1, kP2, kK3 };
}
namespace photogrammetric_index {
enum : int { kC, kXp, kYp, kK1, kK2, kK3, kP1, kP2, kB1, kB2 };
}

// Residual of the observation `uv` (pixels) of a point at `point_in_cam`.
// Derivative outputs may be null. Returns false, leaving the outputs
// undefined, when the point is not in front of the camera (z <= 0).
inline bool ObservationResidual(const Intrinsics& k, const Eigen::Vector3d& point_in_cam,
                                const Eigen::Vector2d& uv, Eigen::Vector2d* residual_px,
                                Eigen::Matrix<double, 2, 3>* d_r_d_point_in_cam,
                                IntrinsicsJacobian* d_r_d_intrinsics);

// The pixel at which a point at `point_in_cam` is imaged (the inverse of the
// photogrammetric model's correction is found by Newton iteration). Returns
// nothing when the point is behind the camera or the iteration fails.
std::optional<Eigen::Vector2d> Project(const Intrinsics& k, const Eigen::Vector3d& point_in_cam);

// ---------------------------------------------------------------------------
// Implementation (inline: it is the inner loop of every adjustment).

namespace internal {

inline bool OpenCvResidual(const Intrinsics& k, const Eigen::Vector3d& p, const Eigen::Vector2d& uv,
                           Eigen::Vector2d* r, Eigen::Matrix<double, 2, 3>* d_p,
                           IntrinsicsJacobian* d_k) {
  using namespace opencv_index;
  const double z = p.z();
  if (!(z > 0)) return false;
  const double iz = 1.0 / z;
  const double x = p.x() * iz, y = p.y() * iz;
  const double k1 = k[kK1], k2 = k[kK2], k3 = k[kK3], p1 = k[kP1], p2 = k[kP2];
  const double fx = k[kFx], fy = k[kFy];
  const double xx = x * x, yy = y * y, xy = x * y, r2 = xx + yy;
  const double radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
  const double xd = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xx);
  const double yd = y * radial + p1 * (r2 + 2.0 * yy) + 2.0 * p2 * xy;
  (*r)[0] = uv[0] - (fx * xd + k[kCx]);
  (*r)[1] = uv[1] - (fy * yd + k[kCy]);
  if (d_p != nullptr) {
    const double dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);  // d radial / d r2
    const double dxd_dx = radial + 2.0 * xx * dradial + 2.0 * p1 * y + 6.0 * p2 * x;
    const double dxd_dy = 2.0 * xy * dradial + 2.0 * p1 * x + 2.0 * p2 * y;
    const double dyd_dx = dxd_dy;
    const double dyd_dy = radial + 2.0 * yy * dradial + 6.0 * p1 * y + 2.0 * p2 * x;
    // d(x, y)/d(X, Y, Z) = [[1/z, 0, -x/z], [0, 1/z, -y/z]]; r = obs - f.
    const double a00 = -fx * dxd_dx * iz, a01 = -fx * dxd_dy * iz;
    const double a10 = -fy * dyd_dx * iz, a11 = -fy * dyd_dy * iz;
    (*d_p)(0, 0) = a00;
    (*d_p)(0, 1) = a01;
    (*d_p)(0, 2) = -(a00 * x + a01 * y);
    (*d_p)(1, 0) = a10;
    (*d_p)(1, 1) = a11;
    (*d_p)(1, 2) = -(a10 * x + a11 * y);
  }
  if (d_k != nullptr) {
    d_k->setZero();
    (*d_k)(0, kFx) = -xd;
    (*d_k)(1, kFy) = -yd;
    (*d_k)(0, kCx) = -1.0;
    (*d_k)(1, kCy) = -1.0;
    (*d_k)(0, kK1) = -fx * x * r2;
    (*d_k)(1, kK1) = -fy * y * r2;
    (*d_k)(0, kK2) = -fx * x * r2 * r2;
    (*d_k)(1, kK2) = -fy * y * r2 * r2;
    (*d_k)(0, kK3) = -fx * x * r2 * r2 * r2;
    (*d_k)(1, kK3) = -fy * y * r2 * r2 * r2;
    (*d_k)(0, kP1) = -fx * 2.0 * xy;
    (*d_k)(1, kP1) = -fy * (r2 + 2.0 * yy);
    (*d_k)(0, kP2) = -fx * (r2 + 2.0 * xx);
    (*d_k)(1, kP2) = -fy * 2.0 * xy;
  }
  return true;
}

inline bool PhotogrammetricResidual(const Intrinsics& k, const Eigen::Vector3d& p,
                                    const Eigen::Vector2d& uv, Eigen::Vector2d* r,
                                    Eigen::Matrix<double, 2, 3>* d_p, IntrinsicsJacobian* d_k) {
  using namespace photogrammetric_index;
  const double z = p.z();
  if (!(z > 0)) return false;  // Zi = -z < 0: in front of the camera
  const double sx = k.pixel_size_mm[0], sy = k.pixel_size_mm[1];
  const double isx = 1.0 / sx, isy = 1.0 / sy;
  const double c = k[kC];
  const double k1 = k[kK1], k2 = k[kK2], k3 = k[kK3], p1 = k[kP1], p2 = k[kP2];
  const double b1 = k[kB1], b2 = k[kB2];
  // Measured image coordinates, y up, relative to the principal point.
  const double x = uv[0] * sx - k[kXp];
  const double y = -(uv[1] * sy - k[kYp]);
  const double xx = x * x, yy = y * y, xy = x * y, r2 = xx + yy;
  const double kr = r2 * (k1 + r2 * (k2 + r2 * k3));
  const double dx = x * kr + p1 * (r2 + 2.0 * xx) + 2.0 * p2 * xy + b1 * x + b2 * y;
  const double dy = y * kr + 2.0 * p1 * xy + p2 * (r2 + 2.0 * yy);
  // -c Xi/Zi = c X/Z and -c Yi/Zi = -c Y/Z in the OpenCV camera frame.
  const double iz = 1.0 / z;
  const double xc = c * p.x() * iz, yc = -c * p.y() * iz;
  (*r)[0] = (xc - (x + dx)) * isx;
  (*r)[1] = (yc - (y + dy)) * isy;
  if (d_p != nullptr) {
    (*d_p)(0, 0) = c * iz * isx;
    (*d_p)(0, 1) = 0.0;
    (*d_p)(0, 2) = -xc * iz * isx;
    (*d_p)(1, 0) = 0.0;
    (*d_p)(1, 1) = -c * iz * isy;
    (*d_p)(1, 2) = -yc * iz * isy;
  }
  if (d_k != nullptr) {
    d_k->setZero();
    const double dkr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
    // kr = k1 r2 + k2 r2^2 + k3 r2^3, d kr / d r2 = dkr, d r2 / dx = 2x.
    const double ddx_dx = kr + 2.0 * xx * dkr + 6.0 * p1 * x + 2.0 * p2 * y + b1;
    const double ddx_dy = 2.0 * xy * dkr + 2.0 * p1 * y + 2.0 * p2 * x + b2;
    const double ddy_dx = 2.0 * xy * dkr + 2.0 * p1 * y + 2.0 * p2 * x;
    const double ddy_dy = kr + 2.0 * yy * dkr + 2.0 * p1 * x + 6.0 * p2 * y;
    (*d_k)(0, kC) = p.x() * iz * isx;
    (*d_k)(1, kC) = -p.y() * iz * isy;
    // x = u sx - xp: d x / d xp = -1.   y = yp - v sy: d y / d yp = +1.
    (*d_k)(0, kXp) = (1.0 + ddx_dx) * isx;
    (*d_k)(1, kXp) = ddy_dx * isy;
    (*d_k)(0, kYp) = -ddx_dy * isx;
    (*d_k)(1, kYp) = -(1.0 + ddy_dy) * isy;
    (*d_k)(0, kK1) = -x * r2 * isx;
    (*d_k)(1, kK1) = -y * r2 * isy;
    (*d_k)(0, kK2) = -x * r2 * r2 * isx;
    (*d_k)(1, kK2) = -y * r2 * r2 * isy;
    (*d_k)(0, kK3) = -x * r2 * r2 * r2 * isx;
    (*d_k)(1, kK3) = -y * r2 * r2 * r2 * isy;
    (*d_k)(0, kP1) = -(r2 + 2.0 * xx) * isx;
    (*d_k)(1, kP1) = -2.0 * xy * isy;
    (*d_k)(0, kP2) = -2.0 * xy * isx;
    (*d_k)(1, kP2) = -(r2 + 2.0 * yy) * isy;
    (*d_k)(0, kB1) = -x * isx;
    (*d_k)(0, kB2) = -y * isx;
  }
  return true;
}

}  // namespace internal

inline bool ObservationResidual(const Intrinsics& k, const Eigen::Vector3d& point_in_cam,
                                const Eigen::Vector2d& uv, Eigen::Vector2d* residual_px,
                                Eigen::Matrix<double, 2, 3>* d_r_d_point_in_cam,
                                IntrinsicsJacobian* d_r_d_intrinsics) {
  return k.model == CameraModel::kOpenCv
             ? internal::OpenCvResidual(k, point_in_cam, uv, residual_px, d_r_d_point_in_cam,
                                        d_r_d_intrinsics)
             : internal::PhotogrammetricResidual(k, point_in_cam, uv, residual_px,
                                                 d_r_d_point_in_cam, d_r_d_intrinsics);
}

}  // namespace sepadj
