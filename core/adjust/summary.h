// What every adjustment method reports (shared/spec/network-format.md,
// "Result file"): how it ended and why, phi, redundancy, sigma0, time and
// the per-iteration history, plus the per-point, per-camera and
// per-observation figures that go into a result file.
//
//   phi        = sum_obs r^T W r + sum_control (x - x_c)^2 / sigma^2
//   redundancy = scalar observations - adjusted parameters (+7 if free)
//   sigma0     = sqrt(phi / redundancy)
//
// Covariances are sigma0^2 * Q. For the separate adjustment Q is the
// inverse of each point's (camera's) own normal block: it ignores the
// correlation with the other blocks and so underestimates the full-network
// covariance (the paper's eq. 4.12-4.17 make the same approximation). The
// bundle adjustment gives the full-network point covariance.
//
// Vectors are sized once (Reserve) so that a real-time solve that fills
// them does not allocate.
#pragma once

#include <Eigen/Core>
#include <array>
#include <string_view>
#include <vector>

#include "core/camera/camera_model.h"

namespace sepadj {

enum class Method { kSeparate, kAccelerated, kBundle };
std::string_view MethodName(Method method);

enum class Termination {
  kConverged,         // relative decrease of phi below the tolerance
  kIterationBudget,   // max_iterations reached
  kTimeBudget,        // time_budget_us reached
  kNumericalFailure,  // no usable step (singular normal equations)
};
std::string_view TerminationName(Termination termination);

struct IterationRecord {
  int iteration = 0;
  double max_correction = 0;  // largest |coordinate correction|, network unit
  double phi = 0;             // after the iteration
};

struct Summary {
  Method method = Method::kAccelerated;
  Termination termination = Termination::kIterationBudget;
  bool converged = false;
  int iterations = 0;
  double initial_phi = 0;
  double phi = 0;
  int redundancy = 0;
  double sigma0 = 0;
  double time_us = 0;
  std::vector<IterationRecord> history;
  int points_flagged = 0;  // singular / ill-conditioned, left unsolved
  int cameras_flagged = 0;
  int outliers = 0;
};

struct PointSolution {
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();  // sigma0^2 Q
  int rays = 0;                                          // observations of the point that were used
  bool flagged = false;  // normal matrix singular or ill-conditioned
};

struct CameraSolution {
  Eigen::Vector3d sigma_center = Eigen::Vector3d::Zero();
  Eigen::Vector3d sigma_omega_phi_kappa_rad = Eigen::Vector3d::Zero();
  std::array<double, kMaxIntrinsics> sigma_intrinsics{};
  bool flagged = false;
};

struct ObservationSolution {
  Eigen::Vector2d residual_px = Eigen::Vector2d::Zero();
  bool outlier = false;  // normalised residual above the threshold
  bool used = true;      // false: dropped (outlier re-solve) or invalid
};

struct Solution {
  Summary summary;
  std::vector<PointSolution> points;              // parallel to Network::points
  std::vector<CameraSolution> cameras;            // parallel to Network::cameras
  std::vector<ObservationSolution> observations;  // parallel to observations

  void Reserve(int cameras, int points, int observations, int max_iterations);
};

}  // namespace sepadj
