// Subscribing to the daemon's topics (sepadj listen, tests): a reader on
// one topic whose samples are decoded into the in-memory output types.
// The targets reader's QoS follows outputs.dds (reliability, history);
// poses and status readers are TRANSIENT_LOCAL and get the latest sample
// of a running daemon at once. Not real-time; one thread.
#pragma once

#include <dds/dds.h>

#include <memory>
#include <string>
#include <vector>

#include "core/common/result.h"
#include "daemon/config/cell_config.h"
#include "daemon/output/frame_output.h"

namespace sepadj::dds {

enum class Topic { kTargets, kCameraPoses, kStatus };

struct ReceivedFrame {
  std::string system_id;
  output::FrameOutput frame;
};
struct ReceivedPose {
  std::string system_id, camera_id;
  uint64_t sequence = 0;
  int64_t capture_time_ns = 0;
  output::CameraPoseOutput pose;  // pose.camera is not set (ids are by name)
};
struct ReceivedStatus {
  std::string system_id;
  output::StatusOutput status;
  uint32_t cameras_ok = 0, cameras_lost = 0;
};

class DdsSubscriber {
 public:
  static Result<std::unique_ptr<DdsSubscriber>> Create(const config::DdsConfig& config,
                                                       Topic topic);
  ~DdsSubscriber();
  DdsSubscriber(const DdsSubscriber&) = delete;
  DdsSubscriber& operator=(const DdsSubscriber&) = delete;

  // Waits up to `timeout_ns` for data, then takes every available sample
  // of this subscriber's topic into the matching vector. Returns how many
  // were taken (0 on timeout).
  Result<int> Take(int64_t timeout_ns, std::vector<ReceivedFrame>* frames,
                   std::vector<ReceivedPose>* poses, std::vector<ReceivedStatus>* statuses);

  int MatchedWriters() const;
  Topic topic() const { return topic_; }

 private:
  DdsSubscriber() = default;

  Topic topic_ = Topic::kTargets;
  dds_entity_t participant_ = 0;
  dds_entity_t reader_ = 0;
  dds_entity_t waitset_ = 0;
};

}  // namespace sepadj::dds
