// Standard deviations of a camera's centre and omega-phi-kappa angles from
// the covariance of its pose correction (dw, dt), in the perturbation all
// adjustments share:
//
//   R' = Exp(dw) R,  t' = Exp(dw) t + dt      (X_cam = R X + t)
//
// The centre C = -R^T t moves by dC = -R^T dt to first order (dw drops out:
// C' = -R^T Exp(-dw)(Exp(dw) t + dt) = C - R^T Exp(-dw) dt), and the angles
// by J_opk * dw with J_opk the derivative of OmegaPhiKappaFromM(D Exp(dw) R)
// at dw = 0, D = diag(1, -1, -1), taken by central differences (the angles
// are smooth away from phi = +-90 deg). Real-time safe.
#pragma once

#include <Eigen/Core>

#include "core/geometry/rigid.h"

namespace sepadj {

// `cov_dw_dt`: 6x6, order (dw, dt).
void PoseSigmas(const Rigid3& cam_from_world, const Eigen::Matrix<double, 6, 6>& cov_dw_dt,
                Eigen::Vector3d* sigma_center, Eigen::Vector3d* sigma_omega_phi_kappa_rad);

// d(omega, phi, kappa) / d dw at dw = 0.
Eigen::Matrix3d OmegaPhiKappaJacobian(const Eigen::Matrix3d& cam_from_world_rotation);

}  // namespace sepadj
