// The daemon's side of the outputs: its status and the sinks that write
// frames and status out. The frame types themselves (FrameOutput,
// TargetOutput, ...) are the pipeline's, core/pipeline/frame_output.h.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/pipeline/frame_output.h"

namespace sepadj::output {

enum class DaemonState { kStarting, kRunning, kDegraded, kStalled, kStopping };

struct CameraStatusOutput {
  std::string camera_id;
  bool ok = false;
  uint64_t frames = 0;
  uint64_t frames_lost = 0;
  bool in_network = true;  // its observations are used (false: taken out, re-orienting)
};

// Not on the real-time path (strings): posted about once a second.
struct StatusOutput {
  int64_t time_ns = 0;
  DaemonState state = DaemonState::kStarting;
  double frame_rate_hz = 0;
  std::vector<CameraStatusOutput> cameras;
  uint64_t frame_sets = 0;
  uint64_t frames_published = 0;  // filled by the output queue
  uint64_t frames_dropped = 0;    // filled by the output queue
  uint64_t frames_not_converged = 0;
  std::string message;
};

// Where outputs go: DDS, a results file. Called from one thread, the
// output queue's; may block (a slow network, a slow disk) without holding
// back the frame path.
class FrameSink {
 public:
  virtual ~FrameSink() = default;
  // False when the frame could not be written (counted by the queue).
  virtual bool WriteFrame(const FrameOutput& frame) = 0;
  virtual bool WriteStatus(const StatusOutput& status) = 0;
};

}  // namespace sepadj::output
