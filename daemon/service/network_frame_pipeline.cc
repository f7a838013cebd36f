#include "daemon/service/network_frame_pipeline.h"

#include <chrono>
#include <cmath>

#include "core/geometry/rotation.h"
#include "core/network/network_io.h"

namespace sepadj::service {
namespace {

constexpr double kDegPerRad = 180.0 / 3.14159265358979323846;

}  // namespace

Result<AdjustmentOptions> SolverOptions(const config::SolverConfig& solver) {
  if (solver.method == Method::kBundle) {
    return Error{
        "solver.method 'bundle' is not available in the real-time pipeline (use "
        "separate or accelerated)"};
  }
  AdjustmentOptions options;
  options.method = solver.method;
  options.max_iterations = solver.max_iterations;
  options.time_budget_us = solver.time_budget_us;
  options.phi_tolerance = solver.tolerance;
  options.outlier_threshold = solver.outlier_threshold;
  options.drop_outliers = solver.drop_outliers;
  if (Status s = options.Validate(); !s.ok()) return Error{"solver: " + s.message()};
  return options;
}

Result<std::unique_ptr<NetworkFramePipeline>> NetworkFramePipeline::Create(
    const std::string& network_path, const config::SolverConfig& solver,
    const NetworkPipelineOptions& options) {
  Result<AdjustmentOptions> adjustment = SolverOptions(solver);
  if (!adjustment.ok()) return adjustment.error();
  Result<Network> network = ReadNetworkFile(network_path);
  if (!network.ok()) return network.error();
  std::unique_ptr<NetworkFramePipeline> p(new NetworkFramePipeline());
  p->network_ = std::move(network.value());
  p->options_ = options;
  p->rng_.seed(options.seed);
  if (Status s = p->adjuster_.SetOptions(*adjustment); !s.ok()) return Error{s.message()};
  if (Status s = p->adjuster_.Prepare(p->network_); !s.ok()) {
    return Error{network_path + ": " + s.message()};
  }
  for (const Observation& o : p->network_.observations) p->observed_uv_.push_back(o.uv);
  p->residual_sq_.assign(p->network_.points.size(), 0.0);
  p->point_outlier_.assign(p->network_.points.size(), false);
  p->ray_count_.assign(p->network_.points.size(), 0);
  p->frame_.Reserve(p->network_.points.size(), p->network_.cameras.size());
  p->frame_.targets.resize(p->network_.points.size());
  p->frame_.poses.resize(p->network_.cameras.size());
  return p;
}

Status NetworkFramePipeline::SetSolver(const config::SolverConfig& solver) {
  Result<AdjustmentOptions> adjustment = SolverOptions(solver);
  if (!adjustment.ok()) return Status(adjustment.error());
  return adjuster_.SetOptions(*adjustment);
}

std::vector<std::string> NetworkFramePipeline::CameraIds() const {
  std::vector<std::string> ids;
  for (const Camera& c : network_.cameras) ids.push_back(c.id);
  return ids;
}

const output::FrameOutput& NetworkFramePipeline::SolveFrame(uint64_t sequence,
                                                            int64_t capture_time_ns) noexcept {
  using Clock = std::chrono::steady_clock;
  const Clock::time_point start = Clock::now();
  for (size_t i = 0; i < network_.observations.size(); ++i) {
    Observation& o = network_.observations[i];
    o.uv = observed_uv_[i];
    if (options_.noise_px > 0) {
      o.uv += options_.noise_px * Eigen::Vector2d(noise_(rng_), noise_(rng_));
    }
  }
  const Clock::time_point solve_start = Clock::now();
  const Solution& s = adjuster_.Solve(&network_);
  const Clock::time_point solve_end = Clock::now();

  std::fill(residual_sq_.begin(), residual_sq_.end(), 0.0);
  std::fill(point_outlier_.begin(), point_outlier_.end(), false);
  std::fill(ray_count_.begin(), ray_count_.end(), 0);
  for (size_t i = 0; i < network_.observations.size(); ++i) {
    const ObservationSolution& os = s.observations[i];
    if (!os.used) continue;
    const int p = network_.observations[i].point;
    residual_sq_[p] += os.residual_px.squaredNorm();
    ++ray_count_[p];
    if (os.outlier) point_outlier_[p] = true;
  }
  output::FrameOutput& f = frame_;
  f.sequence = sequence;
  f.capture_time_ns = capture_time_ns;
  f.flags = s.summary.converged ? 0 : output::kFrameNotConverged;
  for (size_t i = 0; i < network_.points.size(); ++i) {
    const Point& point = network_.points[i];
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
    if (rays >= 2 && !ps.flagged && finite) {
      t.flags |= output::kTargetMeasured;
      t.xyz = point.xyz;
      t.covariance = ps.covariance;
      t.rms_px = rms;  // over both coordinates of every ray
    } else {
      // Never a number pretending to be a measurement.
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

  bool changed = last_poses_.empty();
  for (size_t j = 0; j < network_.cameras.size(); ++j) {
    const Camera& camera = network_.cameras[j];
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
    if (!changed &&
        (last_poses_[j].rotation != r.rotation || last_poses_[j].translation != r.translation)) {
      changed = true;
    }
  }
  if (changed) {
    if (last_poses_.empty()) last_poses_.resize(network_.cameras.size());  // first frame only
    for (size_t j = 0; j < network_.cameras.size(); ++j) {
      last_poses_[j] = network_.cameras[j].cam_from_world;
    }
  }
  f.poses_changed = changed;
  const Clock::time_point end = Clock::now();
  auto us = [](Clock::duration d) {
    return static_cast<float>(std::chrono::duration<double, std::micro>(d).count());
  };
  // No sync, centroiding or correspondence stage here; total includes
  // preparing the observations and filling the output.
  f.solver.latency = {0.0f, 0.0f, 0.0f, us(solve_end - solve_start), us(end - start)};
  return f;
}

}  // namespace sepadj::service
