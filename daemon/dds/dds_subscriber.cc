#include "daemon/dds/dds_subscriber.h"

#include <algorithm>
#include <iterator>

#include "daemon/dds/dds_publisher.h"

namespace sepadj::dds {
namespace {

Eigen::Vector3d Vec3(const double v[3]) { return {v[0], v[1], v[2]}; }

void Decode(const sepadj_TargetFrame& s, ReceivedFrame* out) {
  out->system_id = s.system_id ? s.system_id : "";
  output::FrameOutput& f = out->frame;
  f.sequence = s.frame_sequence;
  f.capture_time_ns = s.capture_time_ns;
  f.publication_time_ns = s.publication_time_ns;
  f.flags = s.flags;
  f.targets.resize(s.targets._length);
  for (uint32_t i = 0; i < s.targets._length; ++i) {
    const sepadj_Target& t = s.targets._buffer[i];
    output::TargetOutput& o = f.targets[i];
    o.id = t.id;
    o.xyz = Vec3(t.xyz);
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) o.covariance(r, c) = t.covariance[3 * r + c];
    }
    o.rays = t.rays;
    o.rms_px = t.rms_px;
    o.flags = t.flags;
  }
  f.solver.iterations = s.solver.iterations;
  f.solver.converged = s.solver.converged;
  f.solver.sigma0 = s.solver.sigma0;
  f.solver.max_correction = s.solver.max_correction;
  const sepadj_StageLatency& l = s.solver.latency;
  f.solver.latency = {l.sync_us, l.centroid_us, l.correspond_us, l.adjust_us, l.total_us};
}

void Decode(const sepadj_CameraPose& s, ReceivedPose* out) {
  out->system_id = s.system_id ? s.system_id : "";
  out->camera_id = s.camera_id ? s.camera_id : "";
  out->sequence = s.frame_sequence;
  out->capture_time_ns = s.capture_time_ns;
  out->pose.rotation_vector = Vec3(s.rotation_vector);
  out->pose.translation = Vec3(s.translation);
  out->pose.center = Vec3(s.center);
  out->pose.omega_phi_kappa_deg = Vec3(s.omega_phi_kappa_deg);
  out->pose.sigma_center = Vec3(s.sigma_center);
  out->pose.sigma_omega_phi_kappa_deg = Vec3(s.sigma_omega_phi_kappa_deg);
  out->pose.fixed = s.pose_fixed;
}

void Decode(const sepadj_Status& s, ReceivedStatus* out) {
  out->system_id = s.system_id ? s.system_id : "";
  output::StatusOutput& st = out->status;
  st.time_ns = s.time_ns;
  st.state = static_cast<output::DaemonState>(s.state);
  st.frame_rate_hz = s.frame_rate_hz;
  st.cameras.clear();
  for (uint32_t i = 0; i < s.cameras._length; ++i) {
    const sepadj_CameraStatus& c = s.cameras._buffer[i];
    st.cameras.push_back(
        {c.camera_id ? c.camera_id : "", c.ok, c.frames, c.frames_lost, c.in_network});
  }
  st.frame_sets = s.frame_sets;
  st.frames_published = s.frames_published;
  st.frames_dropped = s.frames_dropped;
  st.frames_not_converged = s.frames_not_converged;
  st.message = s.message ? s.message : "";
  out->cameras_ok = s.cameras_ok;
  out->cameras_lost = s.cameras_lost;
}

}  // namespace

Result<std::unique_ptr<DdsSubscriber>> DdsSubscriber::Create(const config::DdsConfig& config,
                                                             Topic topic) {
  std::unique_ptr<DdsSubscriber> s(new DdsSubscriber());
  s->topic_ = topic;
  s->participant_ =
      dds_create_participant(static_cast<dds_domainid_t>(config.domain), nullptr, nullptr);
  if (s->participant_ < 0) {
    const dds_return_t rc = s->participant_;
    s->participant_ = 0;
    return Error{std::string("DDS: creating the participant failed: ") + dds_strretcode(rc) +
                 " (check CYCLONEDDS_URI / --profile)"};
  }
  const dds_topic_descriptor_t* type = topic == Topic::kTargets       ? &sepadj_TargetFrame_desc
                                       : topic == Topic::kCameraPoses ? &sepadj_CameraPose_desc
                                                                      : &sepadj_Status_desc;
  const std::string name = config.topic_prefix + (topic == Topic::kTargets       ? kTargetsTopic
                                                  : topic == Topic::kCameraPoses ? kCameraPosesTopic
                                                                                 : kStatusTopic);
  dds_qos_t* qos = topic == Topic::kTargets ? CreateTargetsQos(config) : CreateLatchedQos();
  if (topic == Topic::kTargets) dds_qset_deadline(qos, DDS_INFINITY);  // accept any offer
  const dds_entity_t t = dds_create_topic(s->participant_, type, name.c_str(), nullptr, nullptr);
  if (t < 0) {
    dds_delete_qos(qos);
    return Error{"DDS: creating topic '" + name + "' failed: " + dds_strretcode(t)};
  }
  s->reader_ = dds_create_reader(s->participant_, t, qos, nullptr);
  dds_delete_qos(qos);
  if (s->reader_ < 0) {
    return Error{"DDS: creating the reader of '" + name +
                 "' failed: " + dds_strretcode(s->reader_)};
  }
  s->waitset_ = dds_create_waitset(s->participant_);
  const dds_entity_t condition = dds_create_readcondition(s->reader_, DDS_ANY_STATE);
  if (s->waitset_ < 0 || condition < 0 ||
      dds_waitset_attach(s->waitset_, condition, 0) != DDS_RETCODE_OK) {
    return Error{"DDS: creating the wait set of '" + name + "' failed"};
  }
  return s;
}

DdsSubscriber::~DdsSubscriber() {
  if (participant_ > 0) dds_delete(participant_);
}

Result<int> DdsSubscriber::Take(int64_t timeout_ns, std::vector<ReceivedFrame>* frames,
                                std::vector<ReceivedPose>* poses,
                                std::vector<ReceivedStatus>* statuses) {
  const dds_return_t woke = dds_waitset_wait(waitset_, nullptr, 0, timeout_ns);
  if (woke < 0) return Error{std::string("DDS: waiting failed: ") + dds_strretcode(woke)};
  if (woke == 0) return 0;
  constexpr int kBatch = 16;
  void* samples[kBatch] = {};
  dds_sample_info_t infos[kBatch];
  int taken = 0;
  for (;;) {
    const dds_return_t n = dds_take(reader_, samples, infos, kBatch, kBatch);
    if (n < 0) return Error{std::string("DDS: take failed: ") + dds_strretcode(n)};
    for (int i = 0; i < n; ++i) {
      if (!infos[i].valid_data) continue;
      ++taken;
      switch (topic_) {
        case Topic::kTargets:
          if (frames)
            Decode(*static_cast<sepadj_TargetFrame*>(samples[i]), &frames->emplace_back());
          break;
        case Topic::kCameraPoses:
          if (poses) Decode(*static_cast<sepadj_CameraPose*>(samples[i]), &poses->emplace_back());
          break;
        case Topic::kStatus:
          if (statuses) Decode(*static_cast<sepadj_Status*>(samples[i]), &statuses->emplace_back());
          break;
      }
    }
    if (n > 0) dds_return_loan(reader_, samples, n);
    std::fill(std::begin(samples), std::end(samples), nullptr);  // loan again next round
    if (n < kBatch) break;
  }
  return taken;
}

int DdsSubscriber::MatchedWriters() const {
  dds_subscription_matched_status_t st{};
  if (dds_get_subscription_matched_status(reader_, &st) != DDS_RETCODE_OK) return 0;
  return static_cast<int>(st.current_count);
}

}  // namespace sepadj::dds
