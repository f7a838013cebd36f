#include "core/pipeline/solution_output.h"

#include <algorithm>
#include <cmath>

#include "core/geometry/rotation.h"

namespace sepadj {
namespace {

constexpr double kDegPerRad = 180.0 / 3.14159265358979323846;

}  // namespace

void SolutionOutput::Reset(const Network& network, output::FrameOutput* frame) {
  residual_sq_.assign(network.points.size(), 0.0);
  point_outlier_.assign(network.points.size(), 0);
  ray_count_.assign(network.points.size(), 0);
  last_poses_.assign(network.cameras.size(), Rigid3{});
  have_poses_ = false;
  frame->Reserve(network.points.size(), network.cameras.size());
  frame->targets.resize(network.points.size());
  frame->poses.resize(network.cameras.size());
}

void SolutionOutput::Fill(const Network& network, const Solution& s,
                          output::FrameOutput* frame) noexcept {
  std::fill(residual_sq_.begin(), residual_sq_.end(), 0.0);
  std::fill(point_outlier_.begin(), point_outlier_.end(), 0);
  std::fill(ray_count_.begin(), ray_count_.end(), 0);
  for (size_t i = 0; i < network.observations.size(); ++i) {
    const ObservationSolution& os = s.observations[i];
    if (!os.used) continue;
    const int p = network.observations[i].point;
    residual_sq_[p] += os.residual_px.squaredNorm();
    ++ray_count_[p];
    if (os.outlier) point_outlier_[p] = 1;
  }
  output::FrameOutput& f = *frame;
  // A solve that the budget ended before its first iteration has the
  // starting values (the last frame's solution): nothing of this frame is
  // measured, and the frame says so (not converged).
  const bool solved = s.summary.iterations > 0;
  for (size_t i = 0; i < network.points.size(); ++i) {
    const Point& point = network.points[i];
    const PointSolution& ps = s.points[i];
    output::TargetOutput& t = f.targets[i];
    t.id = point.id;
    t.flags = point.is_control ? output::kTargetControl : 0;
    if (point_outlier_[i]) t.flags |= output::kTargetOutlierRays;
    const int rays = ray_count_[i];
    t.rays = static_cast<uint16_t>(rays);
    const float rms = rays > 0 ? static_cast<float>(std::sqrt(residual_sq_[i] / (2.0 * rays))) : 0;
    if (point.is_control && point.control.AllFixed()) {
      // Part of the datum: its coordinates are the control values, held.
      t.xyz = point.control.xyz;
      t.covariance.setZero();
      t.rms_px = rms;
      continue;
    }
    const bool finite = point.xyz.allFinite() && ps.covariance.allFinite();
    if (rays < 2) t.flags |= output::kTargetTooFewRays;
    if (ps.flagged || !finite) t.flags |= output::kTargetIllConditioned;
    if (rays >= 2 && !ps.flagged && finite && solved) {
      t.flags |= output::kTargetMeasured;
      t.xyz = point.xyz;
      t.covariance = ps.covariance;
      t.rms_px = rms;
    } else {
      t.xyz.setZero();
      t.covariance.setZero();
      t.rms_px = 0;
    }
  }
  f.solver.iterations = static_cast<uint32_t>(s.summary.iterations);
  f.solver.converged = s.summary.converged;
  f.solver.sigma0 = s.summary.sigma0;
  f.solver.max_correction =
      s.summary.history.empty() ? 0.0 : s.summary.history.back().max_correction;

  bool changed = !have_poses_;
  for (size_t j = 0; j < network.cameras.size(); ++j) {
    const Camera& camera = network.cameras[j];
    const CameraSolution& cs = s.cameras[j];
    output::CameraPoseOutput& pose = f.poses[j];
    const Rigid3& r = camera.cam_from_world;
    pose.camera = static_cast<int>(j);
    pose.rotation_vector = VectorFromRotation(r.rotation);
    pose.translation = r.translation;
    pose.center = r.Center();
    pose.omega_phi_kappa_deg =
        OmegaPhiKappaFromM(MFromCamFromWorldRotation(r.rotation)) * kDegPerRad;
    pose.sigma_center = cs.sigma_center;
    pose.sigma_omega_phi_kappa_deg = cs.sigma_omega_phi_kappa_rad * kDegPerRad;
    pose.fixed = camera.fixed;
    if (last_poses_[j].rotation != r.rotation || last_poses_[j].translation != r.translation) {
      changed = true;
    }
    last_poses_[j] = r;
  }
  have_poses_ = true;
  f.poses_changed = changed;
}

}  // namespace sepadj
