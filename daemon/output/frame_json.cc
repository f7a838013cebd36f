#include "daemon/output/frame_json.h"

namespace sepadj::output {
namespace {

nlohmann::json Vec(const Eigen::Vector3d& v) { return {v[0], v[1], v[2]}; }

}  // namespace

std::string_view StateName(DaemonState state) {
  switch (state) {
    case DaemonState::kStarting:
      return "starting";
    case DaemonState::kRunning:
      return "running";
    case DaemonState::kDegraded:
      return "degraded";
    case DaemonState::kStalled:
      return "stalled";
    case DaemonState::kStopping:
      return "stopping";
  }
  return "?";
}

nlohmann::json FrameToJson(const std::string& system_id, const FrameOutput& frame) {
  nlohmann::json targets = nlohmann::json::array();
  for (const TargetOutput& t : frame.targets) {
    nlohmann::json cov = nlohmann::json::array();
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) cov.push_back(t.covariance(r, c));
    }
    targets.push_back({{"id", t.id},
                       {"xyz", Vec(t.xyz)},
                       {"covariance", cov},
                       {"rays", t.rays},
                       {"rms_px", t.rms_px},
                       {"flags", t.flags}});
  }
  const StageLatencyUs& l = frame.solver.latency;
  return {{"system_id", system_id},
          {"sequence", frame.sequence},
          {"capture_time_ns", frame.capture_time_ns},
          {"publication_time_ns", frame.publication_time_ns},
          {"flags", frame.flags},
          {"targets", targets},
          {"solver",
           {{"iterations", frame.solver.iterations},
            {"converged", frame.solver.converged},
            {"sigma0", frame.solver.sigma0},
            {"max_correction", frame.solver.max_correction},
            {"latency_us",
             {{"sync", l.sync},
              {"centroid", l.centroid},
              {"correspond", l.correspond},
              {"adjust", l.adjust},
              {"total", l.total}}}}}};
}

nlohmann::json StatusToJson(const std::string& system_id, const StatusOutput& status) {
  nlohmann::json cameras = nlohmann::json::array();
  int ok = 0;
  for (const CameraStatusOutput& c : status.cameras) {
    cameras.push_back({{"camera_id", c.camera_id},
                       {"ok", c.ok},
                       {"frames", c.frames},
                       {"frames_lost", c.frames_lost},
                       {"in_network", c.in_network}});
    ok += c.ok ? 1 : 0;
  }
  return {{"system_id", system_id},
          {"time_ns", status.time_ns},
          {"state", StateName(status.state)},
          {"frame_rate_hz", status.frame_rate_hz},
          {"cameras_ok", ok},
          {"cameras_lost", static_cast<int>(status.cameras.size()) - ok},
          {"cameras", cameras},
          {"frame_sets", status.frame_sets},
          {"frames_published", status.frames_published},
          {"frames_dropped", status.frames_dropped},
          {"frames_not_converged", status.frames_not_converged},
          {"message", status.message}};
}

nlohmann::json PoseToJson(const std::string& system_id, const std::string& camera_id,
                          uint64_t sequence, int64_t capture_time_ns,
                          const CameraPoseOutput& pose) {
  return {{"system_id", system_id},
          {"camera_id", camera_id},
          {"sequence", sequence},
          {"capture_time_ns", capture_time_ns},
          {"rotation_vector", Vec(pose.rotation_vector)},
          {"translation", Vec(pose.translation)},
          {"center", Vec(pose.center)},
          {"omega_phi_kappa_deg", Vec(pose.omega_phi_kappa_deg)},
          {"sigma_center", Vec(pose.sigma_center)},
          {"sigma_omega_phi_kappa_deg", Vec(pose.sigma_omega_phi_kappa_deg)},
          {"fixed", pose.fixed}};
}

}  // namespace sepadj::output
