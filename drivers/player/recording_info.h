// What a recording holds, per camera: frames, time span, rate, incomplete
// and lost frames; with `verify`, every frame file is read and checked
// (header, size, CRC-32) and each damaged one is named. Behind
// `sepadj info`. Not for the real-time path.
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "core/common/result.h"
#include "drivers/player/recording.h"

namespace sepadj::drivers {

struct CameraSummary {
  RecordedCamera camera;
  uint64_t frames = 0;
  int64_t first_timestamp_ns = 0;
  int64_t last_timestamp_ns = 0;
  double span_s = 0;
  double rate_hz = 0;                // (frames - 1) / span
  uint64_t incomplete = 0;           // recorded with kFrameIncomplete + dropped by the source
  uint64_t lost = 0;                 // lost as the source counted them
  uint64_t sequence_gaps = 0;        // frames missing between recorded sequence numbers
  uint64_t verified = 0;             // frames read and found intact (verify)
  std::vector<std::string> damaged;  // one message per damaged file (verify)
};

struct RecordingSummary {
  std::string directory;
  bool finished = false;
  std::vector<CameraSummary> cameras;
  std::vector<std::string> warnings;  // unreadable index lines
  bool damaged() const;
  nlohmann::json ToJson() const;
};

Result<RecordingSummary> SummarizeRecording(const std::string& directory, bool verify);

}  // namespace sepadj::drivers
