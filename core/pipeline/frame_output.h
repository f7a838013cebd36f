// What one frame set produces for the outside world: the measured targets,
// the solver's figures, optionally the camera poses. These are the
// in-memory forms the pipeline (core/pipeline) fills and the output sinks
// (daemon/output: DDS, results file) consume; daemon/idl/sepadj.idl is the
// wire form and has the same fields and units (coordinates in the cell's
// unit, covariance in unit^2, times in ns on CLOCK_REALTIME, latencies in
// us). The namespace is the outputs' (sepadj::output), the types are the
// pipeline's.
//
// A FrameOutput is filled in place on the real-time path: its vectors are
// reserved at start-up (Reserve) and reused, so copying a frame with no
// more targets / poses than reserved allocates nothing.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

namespace sepadj::output {

// TargetOutput::flags (same values as sepadj.idl's kTarget*).
inline constexpr uint32_t kTargetMeasured = 0x1;
inline constexpr uint32_t kTargetTooFewRays = 0x2;
inline constexpr uint32_t kTargetIllConditioned = 0x4;
inline constexpr uint32_t kTargetOutlierRays = 0x8;
inline constexpr uint32_t kTargetControl = 0x10;
// FrameOutput::flags (sepadj.idl's kFrame*).
inline constexpr uint32_t kFrameCameraMissing = 0x1;
inline constexpr uint32_t kFrameNotConverged = 0x2;  // iterations 0: nothing measured
inline constexpr uint32_t kFrameDegenerate = 0x4;

struct TargetOutput {
  int64_t id = 0;
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();  // zero unless kTargetMeasured
  uint16_t rays = 0;
  float rms_px = 0;
  uint32_t flags = 0;
};

struct StageLatencyUs {
  float sync = 0, centroid = 0, correspond = 0, adjust = 0, total = 0;
};

struct SolverOutput {
  uint32_t iterations = 0;
  bool converged = false;
  double sigma0 = 0;
  double max_correction = 0;
  // Labels withdrawn in this frame set: rays that missed their targets
  // (MeasurementPipeline, max_ray_residual_ratio). Not published.
  uint32_t withdrawn_labels = 0;
  StageLatencyUs latency;
};

struct CameraPoseOutput {
  int camera = 0;  // index into the cell's cameras (the sink knows their ids)
  Eigen::Vector3d rotation_vector = Eigen::Vector3d::Zero();  // cam_from_world
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();
  Eigen::Vector3d center = Eigen::Vector3d::Zero();
  Eigen::Vector3d omega_phi_kappa_deg = Eigen::Vector3d::Zero();
  Eigen::Vector3d sigma_center = Eigen::Vector3d::Zero();
  Eigen::Vector3d sigma_omega_phi_kappa_deg = Eigen::Vector3d::Zero();
  bool fixed = false;
};

struct FrameOutput {
  uint64_t sequence = 0;
  int64_t capture_time_ns = 0;
  int64_t publication_time_ns = 0;  // set by the sink when it writes
  uint32_t flags = 0;
  std::vector<TargetOutput> targets;
  SolverOutput solver;
  // Poses solved in this frame set; published by a sink only when
  // poses_changed (cameras that did not move are not re-sent every frame).
  bool poses_changed = false;
  std::vector<CameraPoseOutput> poses;

  void Reserve(size_t max_targets, size_t max_cameras) {
    targets.reserve(max_targets);
    poses.reserve(max_cameras);
  }
  // Copies `other` into this frame's storage (no allocation within the
  // reserved capacity).
  void CopyFrom(const FrameOutput& other) {
    sequence = other.sequence;
    capture_time_ns = other.capture_time_ns;
    publication_time_ns = other.publication_time_ns;
    flags = other.flags;
    targets.assign(other.targets.begin(), other.targets.end());
    solver = other.solver;
    poses_changed = other.poses_changed;
    poses.assign(other.poses.begin(), other.poses.end());
  }
};

}  // namespace sepadj::output
