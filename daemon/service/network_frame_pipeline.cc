#include "daemon/service/network_frame_pipeline.h"

#include <chrono>
#include <cmath>

#include "core/network/network_io.h"

namespace sepadj::service {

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
  // (anderson_carry_history stays off here: on the demo cell it saved a
  // sweep a set but no measurable time. The ASan failure once blamed on it
  // was sets published with no iteration done, with or without it.)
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
  p->solution_output_.Reset(p->network_, &p->frame_);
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
      // (v, u: one draw per statement, in the order GCC took the arguments
      // of the call this was, so that a seed gives the frames it gave.)
      const double nv = noise_(rng_);
      const double nu = noise_(rng_);
      o.uv += options_.noise_px * Eigen::Vector2d(nu, nv);
    }
  }
  const Clock::time_point solve_start = Clock::now();
  const Solution& s = adjuster_.Solve(&network_);
  const Clock::time_point solve_end = Clock::now();

  output::FrameOutput& f = frame_;
  f.sequence = sequence;
  f.capture_time_ns = capture_time_ns;
  f.flags = s.summary.converged ? 0 : output::kFrameNotConverged;
  solution_output_.Fill(network_, s, &f);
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
