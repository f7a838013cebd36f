// A bridge, NOT the camera pipeline: frames from a network file. Each
// "frame set" is the network's observations (plus, optionally, zero-mean
// Gaussian image noise of noise_px drawn afresh per frame, so that frames
// differ), solved by the SeparateAdjuster with the cell's solver settings,
// warm-started from the previous frame's solution, and turned into one
// FrameOutput (targets, solver figures, camera poses). It exercises
// everything after correspondence — the real-time solve, the output queue,
// DDS, the results file, the service protocol — until the centroiding,
// correspondence (imaging) and frame sources (acquisition) exist.
// The datum is the network file's (its control points / fixed cameras);
// the cell's datum setting is not applied here.
//
// Start-up (Create) allocates; SolveFrame does not (the adjuster and the
// output frame are sized at start-up). Single-threaded.
#pragma once

#include <memory>
#include <random>
#include <string>
#include <vector>

#include "core/adjust/separate_adjustment.h"
#include "core/common/result.h"
#include "core/network/network.h"
#include "core/pipeline/solution_output.h"
#include "daemon/config/cell_config.h"
#include "daemon/output/frame_output.h"

namespace sepadj::service {

struct NetworkPipelineOptions {
  double noise_px = 0;  // image noise added per frame, px; 0: same observations each frame
  uint64_t seed = 1;
};

// The adjustment options of a cell's solver section. Errors: the bundle
// method (not real-time) and anything AdjustmentOptions::Validate refuses.
Result<AdjustmentOptions> SolverOptions(const config::SolverConfig& solver);

class NetworkFramePipeline {
 public:
  static Result<std::unique_ptr<NetworkFramePipeline>> Create(
      const std::string& network_path, const config::SolverConfig& solver,
      const NetworkPipelineOptions& options);

  // New solver settings (SIGHUP): they apply from the next frame.
  Status SetSolver(const config::SolverConfig& solver);

  // Solves one frame set and returns its output (valid until the next call).
  const output::FrameOutput& SolveFrame(uint64_t sequence, int64_t capture_time_ns) noexcept;

  const Network& network() const { return network_; }
  std::vector<std::string> CameraIds() const;

 private:
  NetworkFramePipeline() = default;

  Network network_;
  std::vector<Eigen::Vector2d> observed_uv_;  // the file's observations
  SeparateAdjuster adjuster_;
  NetworkPipelineOptions options_;
  std::mt19937_64 rng_;
  std::normal_distribution<double> noise_{0.0, 1.0};
  SolutionOutput solution_output_;
  output::FrameOutput frame_;
};

}  // namespace sepadj::service
