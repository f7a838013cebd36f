// Publishing over DDS (Cyclone DDS C API, types of daemon/idl/sepadj.idl):
// one TargetFrame sample per frame set on PREFIXtargets, camera poses on
// PREFIXcamera_poses (keyed by camera, sent when they change), and the
// daemon's Status on PREFIXstatus.
//
// QoS (outputs.dds): targets: reliability as configured (reliable with a
// max blocking time of 100 ms, or best-effort), KEEP_LAST history of
// history_depth, deadline when deadline_ms > 0. Poses and status:
// reliable, KEEP_LAST 1 per instance, TRANSIENT_LOCAL, so that a reader
// that joins late gets the current poses and status at once.
//
// A DdsPublisher is a FrameSink: it runs on the output queue's thread
// (output_queue.h), never on the frame path. dds_write may block (reliable
// flow control); the queue absorbs that. The conversion buffers are sized
// at creation; not thread-safe (one output thread).
//
// Set the Cyclone profile (cyclone_profile.h) before Create: the first
// participant of the process reads CYCLONEDDS_URI.
#pragma once

#include <dds/dds.h>

#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "core/common/result.h"
#include "daemon/config/cell_config.h"
#include "daemon/output/frame_output.h"
#include "sepadj.h"  // generated from daemon/idl/sepadj.idl by idlc

namespace sepadj::dds {

inline constexpr const char* kTargetsTopic = "targets";
inline constexpr const char* kCameraPosesTopic = "camera_poses";
inline constexpr const char* kStatusTopic = "status";

// The QoS of the targets topic for a writer or a matching reader.
dds_qos_t* CreateTargetsQos(const config::DdsConfig& config);
// Poses and status: reliable, KEEP_LAST 1, TRANSIENT_LOCAL.
dds_qos_t* CreateLatchedQos();

class DdsPublisher final : public output::FrameSink {
 public:
  // `camera_ids` name the cameras that CameraPoseOutput::camera indexes.
  static Result<std::unique_ptr<DdsPublisher>> Create(const config::DdsConfig& config,
                                                      const std::string& system_id,
                                                      std::vector<std::string> camera_ids,
                                                      size_t max_targets);
  ~DdsPublisher() override;
  DdsPublisher(const DdsPublisher&) = delete;
  DdsPublisher& operator=(const DdsPublisher&) = delete;

  bool WriteFrame(const output::FrameOutput& frame) override;
  bool WriteStatus(const output::StatusOutput& status) override;

  // Readers currently matched on the targets topic (discovery is
  // asynchronous: a caller that must not lose the first samples waits for
  // a match).
  int MatchedTargetReaders() const;
  int MatchedStatusReaders() const;

 private:
  DdsPublisher() = default;

  dds_entity_t participant_ = 0;
  dds_entity_t targets_writer_ = 0;
  dds_entity_t poses_writer_ = 0;
  dds_entity_t status_writer_ = 0;
  std::string system_id_;
  std::vector<std::string> camera_ids_;
  std::vector<sepadj_Target> target_buffer_;
  std::vector<sepadj_CameraStatus> camera_status_buffer_;
};

}  // namespace sepadj::dds
