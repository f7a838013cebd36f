#include "core/adjust/pose_covariance.h"

#include <cmath>
#include <numbers>

#include "core/geometry/rotation.h"

namespace sepadj {

Eigen::Matrix3d OmegaPhiKappaJacobian(const Eigen::Matrix3d& r) {
  constexpr double kStep = 1e-6;
  Eigen::Matrix3d j;
  for (int a = 0; a < 3; ++a) {
    Eigen::Vector3d dw = Eigen::Vector3d::Zero();
    dw[a] = kStep;
    const Eigen::Vector3d plus =
        OmegaPhiKappaFromM(MFromCamFromWorldRotation(RotationFromVector(dw) * r));
    const Eigen::Vector3d minus =
        OmegaPhiKappaFromM(MFromCamFromWorldRotation(RotationFromVector(-dw) * r));
    Eigen::Vector3d d = plus - minus;
    for (int k = 0; k < 3; ++k) {  // angles wrap at +-pi
      d[k] = std::remainder(d[k], 2.0 * std::numbers::pi);
    }
    j.col(a) = d / (2.0 * kStep);
  }
  return j;
}

void PoseSigmas(const Rigid3& cam_from_world, const Eigen::Matrix<double, 6, 6>& cov,
                Eigen::Vector3d* sigma_center, Eigen::Vector3d* sigma_opk) {
  const Eigen::Matrix3d rt = cam_from_world.rotation.transpose();
  const Eigen::Matrix3d cov_center = rt * cov.block<3, 3>(3, 3) * rt.transpose();
  const Eigen::Matrix3d j = OmegaPhiKappaJacobian(cam_from_world.rotation);
  const Eigen::Matrix3d cov_opk = j * cov.block<3, 3>(0, 0) * j.transpose();
  *sigma_center = cov_center.diagonal().cwiseMax(0.0).cwiseSqrt();
  *sigma_opk = cov_opk.diagonal().cwiseMax(0.0).cwiseSqrt();
}

}  // namespace sepadj
