#include "daemon/dds/dds_publisher.h"

#include <cmath>

#include "core/geometry/rotation.h"

namespace sepadj::dds {
namespace {

static_assert(sepadj_kTargetMeasured == output::kTargetMeasured);
static_assert(sepadj_kTargetTooFewRays == output::kTargetTooFewRays);
static_assert(sepadj_kTargetIllConditioned == output::kTargetIllConditioned);
static_assert(sepadj_kTargetOutlierRays == output::kTargetOutlierRays);
static_assert(sepadj_kTargetControl == output::kTargetControl);
static_assert(sepadj_kFrameCameraMissing == output::kFrameCameraMissing);
static_assert(sepadj_kFrameNotConverged == output::kFrameNotConverged);
static_assert(sepadj_kFrameDegenerate == output::kFrameDegenerate);

std::string DdsError(const std::string& what, dds_return_t rc) {
  return "DDS: " + what + " failed: " + dds_strretcode(rc);
}

void Copy3(const Eigen::Vector3d& v, double out[3]) {
  for (int i = 0; i < 3; ++i) out[i] = v[i];
}

}  // namespace

dds_qos_t* CreateTargetsQos(const config::DdsConfig& config) {
  dds_qos_t* qos = dds_create_qos();
  if (config.reliability == "best-effort") {
    dds_qset_reliability(qos, DDS_RELIABILITY_BEST_EFFORT, 0);
  } else {
    dds_qset_reliability(qos, DDS_RELIABILITY_RELIABLE, DDS_MSECS(100));
  }
  dds_qset_history(qos, DDS_HISTORY_KEEP_LAST, config.history_depth);
  if (config.deadline_ms > 0) {
    dds_qset_deadline(qos, static_cast<dds_duration_t>(std::llround(config.deadline_ms * 1e6)));
  }
  return qos;
}

dds_qos_t* CreateLatchedQos() {
  dds_qos_t* qos = dds_create_qos();
  dds_qset_reliability(qos, DDS_RELIABILITY_RELIABLE, DDS_MSECS(100));
  dds_qset_history(qos, DDS_HISTORY_KEEP_LAST, 1);
  dds_qset_durability(qos, DDS_DURABILITY_TRANSIENT_LOCAL);
  return qos;
}

Result<std::unique_ptr<DdsPublisher>> DdsPublisher::Create(const config::DdsConfig& config,
                                                           const std::string& system_id,
                                                           std::vector<std::string> camera_ids,
                                                           size_t max_targets) {
  std::unique_ptr<DdsPublisher> p(new DdsPublisher());
  p->system_id_ = system_id;
  p->camera_ids_ = std::move(camera_ids);
  p->target_buffer_.reserve(max_targets);
  p->camera_status_buffer_.reserve(p->camera_ids_.size());
  p->participant_ =
      dds_create_participant(static_cast<dds_domainid_t>(config.domain), nullptr, nullptr);
  if (p->participant_ < 0) {
    const dds_return_t rc = p->participant_;
    p->participant_ = 0;
    return Error{DdsError("creating the participant on domain " + std::to_string(config.domain) +
                              " (check CYCLONEDDS_URI / outputs.dds.profile)",
                          rc)};
  }
  struct Endpoint {
    const dds_topic_descriptor_t* type;
    const char* name;
    dds_qos_t* qos;
    dds_entity_t* writer;
  };
  const Endpoint endpoints[] = {
      {&sepadj_TargetFrame_desc, kTargetsTopic, CreateTargetsQos(config), &p->targets_writer_},
      {&sepadj_CameraPose_desc, kCameraPosesTopic, CreateLatchedQos(), &p->poses_writer_},
      {&sepadj_Status_desc, kStatusTopic, CreateLatchedQos(), &p->status_writer_},
  };
  std::string error;
  for (const Endpoint& e : endpoints) {
    if (error.empty()) {
      const std::string name = config.topic_prefix + e.name;
      const dds_entity_t topic =
          dds_create_topic(p->participant_, e.type, name.c_str(), e.qos, nullptr);
      if (topic < 0) {
        error = DdsError("creating topic '" + name + "'", topic);
      } else {
        *e.writer = dds_create_writer(p->participant_, topic, e.qos, nullptr);
        if (*e.writer < 0) error = DdsError("creating the writer of '" + name + "'", *e.writer);
      }
    }
    dds_delete_qos(e.qos);
  }
  if (!error.empty()) return Error{error};  // the destructor deletes the participant
  return p;
}

DdsPublisher::~DdsPublisher() {
  if (participant_ > 0) dds_delete(participant_);
}

bool DdsPublisher::WriteFrame(const output::FrameOutput& frame) {
  target_buffer_.resize(frame.targets.size());
  for (size_t i = 0; i < frame.targets.size(); ++i) {
    const output::TargetOutput& t = frame.targets[i];
    sepadj_Target& s = target_buffer_[i];
    s.id = t.id;
    Copy3(t.xyz, s.xyz);
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) s.covariance[3 * r + c] = t.covariance(r, c);
    }
    s.rays = t.rays;
    s.rms_px = t.rms_px;
    s.flags = t.flags;
  }
  sepadj_TargetFrame sample{};
  sample.system_id = const_cast<char*>(system_id_.c_str());
  sample.frame_sequence = frame.sequence;
  sample.capture_time_ns = frame.capture_time_ns;
  sample.publication_time_ns = dds_time();
  sample.flags = frame.flags;
  sample.targets._length = sample.targets._maximum = static_cast<uint32_t>(target_buffer_.size());
  sample.targets._buffer = target_buffer_.data();
  sample.targets._release = false;
  sample.solver.iterations = frame.solver.iterations;
  sample.solver.converged = frame.solver.converged;
  sample.solver.sigma0 = frame.solver.sigma0;
  sample.solver.max_correction = frame.solver.max_correction;
  const output::StageLatencyUs& l = frame.solver.latency;
  sample.solver.latency = {l.sync, l.centroid, l.correspond, l.adjust, l.total};
  bool ok = dds_write(targets_writer_, &sample) == DDS_RETCODE_OK;

  if (frame.poses_changed) {
    for (const output::CameraPoseOutput& pose : frame.poses) {
      if (pose.camera < 0 || static_cast<size_t>(pose.camera) >= camera_ids_.size()) continue;
      sepadj_CameraPose ps{};
      ps.system_id = const_cast<char*>(system_id_.c_str());
      ps.camera_id = const_cast<char*>(camera_ids_[pose.camera].c_str());
      ps.frame_sequence = frame.sequence;
      ps.capture_time_ns = frame.capture_time_ns;
      Copy3(pose.rotation_vector, ps.rotation_vector);
      Copy3(pose.translation, ps.translation);
      Copy3(pose.center, ps.center);
      Copy3(pose.omega_phi_kappa_deg, ps.omega_phi_kappa_deg);
      Copy3(pose.sigma_center, ps.sigma_center);
      Copy3(pose.sigma_omega_phi_kappa_deg, ps.sigma_omega_phi_kappa_deg);
      ps.pose_fixed = pose.fixed;
      ok = dds_write(poses_writer_, &ps) == DDS_RETCODE_OK && ok;
    }
  }
  return ok;
}

bool DdsPublisher::WriteStatus(const output::StatusOutput& status) {
  camera_status_buffer_.resize(status.cameras.size());
  uint32_t ok_count = 0;
  for (size_t i = 0; i < status.cameras.size(); ++i) {
    const output::CameraStatusOutput& c = status.cameras[i];
    camera_status_buffer_[i] = {const_cast<char*>(c.camera_id.c_str()), c.ok, c.frames,
                                c.frames_lost, c.in_network};
    ok_count += c.ok ? 1 : 0;
  }
  sepadj_Status s{};
  s.system_id = const_cast<char*>(system_id_.c_str());
  s.time_ns = status.time_ns != 0 ? status.time_ns : dds_time();
  s.state = static_cast<sepadj_DaemonState>(status.state);
  s.frame_rate_hz = status.frame_rate_hz;
  s.cameras_ok = ok_count;
  s.cameras_lost = static_cast<uint32_t>(status.cameras.size()) - ok_count;
  s.cameras._length = s.cameras._maximum = static_cast<uint32_t>(camera_status_buffer_.size());
  s.cameras._buffer = camera_status_buffer_.data();
  s.cameras._release = false;
  s.frame_sets = status.frame_sets;
  s.frames_published = status.frames_published;
  s.frames_dropped = status.frames_dropped;
  s.frames_not_converged = status.frames_not_converged;
  s.message = const_cast<char*>(status.message.c_str());
  return dds_write(status_writer_, &s) == DDS_RETCODE_OK;
}

int DdsPublisher::MatchedTargetReaders() const {
  dds_publication_matched_status_t st{};
  if (dds_get_publication_matched_status(targets_writer_, &st) != DDS_RETCODE_OK) return 0;
  return static_cast<int>(st.current_count);
}

int DdsPublisher::MatchedStatusReaders() const {
  dds_publication_matched_status_t st{};
  if (dds_get_publication_matched_status(status_writer_, &st) != DDS_RETCODE_OK) return 0;
  return static_cast<int>(st.current_count);
}

}  // namespace sepadj::dds
