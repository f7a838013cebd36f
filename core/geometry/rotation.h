// Rotations: rotation vectors (axis * angle, radians; Rodrigues) and the
// photogrammetric omega-phi-kappa angles of shared/spec/network-format.md.
//
//   R = Rodrigues(rotation_vector)      X_cam = R * X_world + t   (OpenCV)
//   M = Rz(kappa) * Ry(phi) * Rx(omega) X_image = M * (X_world - X0)
//   R = diag(1, -1, -1) * M
//
// with Rx(w) = [[1,0,0],[0,cos w, sin w],[0,-sin w, cos w]] and likewise Ry,
// Rz as the spec writes them (these are the *passive* rotations of the
// photogrammetry textbooks, the transposes of the usual active ones).
// All functions are pure, allocation-free and real-time safe.
#pragma once

#include <Eigen/Core>

namespace sepadj {

// [v]_x, so that Skew(a) * b == a.cross(b).
Eigen::Matrix3d Skew(const Eigen::Vector3d& v);

// Rodrigues: exp([v]_x). Exact for all angles, stable near zero.
Eigen::Matrix3d RotationFromVector(const Eigen::Vector3d& rotation_vector);

// Inverse of RotationFromVector; angle in [0, pi]. `rotation` must be a
// rotation matrix (orthonormal, det +1).
Eigen::Vector3d VectorFromRotation(const Eigen::Matrix3d& rotation);

// M = Rz(kappa) * Ry(phi) * Rx(omega), angles in radians.
Eigen::Matrix3d MFromOmegaPhiKappa(const Eigen::Vector3d& omega_phi_kappa_rad);

// Inverse of MFromOmegaPhiKappa, with phi in [-pi/2, pi/2].
Eigen::Vector3d OmegaPhiKappaFromM(const Eigen::Matrix3d& m);

// R = diag(1, -1, -1) * M and its inverse (the same matrix product).
Eigen::Matrix3d CamFromWorldRotationFromM(const Eigen::Matrix3d& m);
Eigen::Matrix3d MFromCamFromWorldRotation(const Eigen::Matrix3d& r);

// Re-orthonormalises a matrix that has drifted by round-off.
Eigen::Matrix3d NearestRotation(const Eigen::Matrix3d& m);

}  // namespace sepadj
