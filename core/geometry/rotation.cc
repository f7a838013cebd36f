#include "core/geometry/rotation.h"

#include <Eigen/Geometry>
#include <Eigen/LU>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>

namespace sepadj {

Eigen::Matrix3d Skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d s;
  s << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return s;
}

Eigen::Matrix3d RotationFromVector(const Eigen::Vector3d& w) {
  const double theta2 = w.squaredNorm();
  const Eigen::Matrix3d k = Skew(w);
  double a, b;  // R = I + a [w]x + b [w]x^2
  if (theta2 < 1e-16) {
    // Taylor series; the next terms are below double precision here.
    a = 1.0 - theta2 / 6.0;
    b = 0.5 - theta2 / 24.0;
  } else {
    const double theta = std::sqrt(theta2);
    a = std::sin(theta) / theta;
    b = (1.0 - std::cos(theta)) / theta2;
  }
  return Eigen::Matrix3d::Identity() + a * k + b * k * k;
}

Eigen::Vector3d VectorFromRotation(const Eigen::Matrix3d& r) {
  // Through the quaternion: stable at 0 and at pi, unlike acos((tr-1)/2).
  Eigen::Quaterniond q(r);
  q.normalize();
  if (q.w() < 0) q.coeffs() = -q.coeffs();
  const Eigen::Vector3d xyz = q.vec();
  const double s = xyz.norm();
  if (s < 1e-12) return 2.0 * xyz;  // sin(theta/2) ~ theta/2
  const double theta = 2.0 * std::atan2(s, q.w());
  return xyz * (theta / s);
}

Eigen::Matrix3d MFromOmegaPhiKappa(const Eigen::Vector3d& opk) {
  const double cw = std::cos(opk[0]), sw = std::sin(opk[0]);
  const double cp = std::cos(opk[1]), sp = std::sin(opk[1]);
  const double ck = std::cos(opk[2]), sk = std::sin(opk[2]);
  Eigen::Matrix3d rx, ry, rz;
  rx << 1, 0, 0, 0, cw, sw, 0, -sw, cw;
  ry << cp, 0, -sp, 0, 1, 0, sp, 0, cp;
  rz << ck, sk, 0, -sk, ck, 0, 0, 0, 1;
  return rz * ry * rx;
}

Eigen::Vector3d OmegaPhiKappaFromM(const Eigen::Matrix3d& m) {
  // M = Rz Ry Rx expands to
  //   M = [[ cp ck,  cw sk + sw sp ck,  sw sk - cw sp ck],
  //        [-cp sk,  cw ck - sw sp sk,  sw ck + cw sp sk],
  //        [ sp,    -sw cp,             cw cp          ]]
  const double phi = std::asin(std::clamp(m(2, 0), -1.0, 1.0));
  if (std::hypot(m(0, 0), m(1, 0)) < 1e-12) {
    // Gimbal lock (phi = +-90 deg): only omega + kappa (phi > 0) or
    // kappa - omega (phi < 0) is defined; take kappa = 0. Then
    // m01 = sin(+-omega ...) and m11 = cos(...) from the expansion above.
    const double omega = m(2, 0) > 0 ? std::atan2(m(0, 1), m(1, 1)) : std::atan2(-m(0, 1), m(1, 1));
    return {omega, phi, 0.0};
  }
  const double omega = std::atan2(-m(2, 1), m(2, 2));
  const double kappa = std::atan2(-m(1, 0), m(0, 0));
  return {omega, phi, kappa};
}

Eigen::Matrix3d CamFromWorldRotationFromM(const Eigen::Matrix3d& m) {
  Eigen::Matrix3d r = m;
  r.row(1) = -r.row(1);
  r.row(2) = -r.row(2);
  return r;
}

Eigen::Matrix3d MFromCamFromWorldRotation(const Eigen::Matrix3d& r) {
  return CamFromWorldRotationFromM(r);  // diag(1,-1,-1) is its own inverse
}

Eigen::Matrix3d NearestRotation(const Eigen::Matrix3d& m) {
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(m, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d d = Eigen::Matrix3d::Identity();
  d(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1 : 1;
  return svd.matrixU() * d * svd.matrixV().transpose();
}

}  // namespace sepadj
