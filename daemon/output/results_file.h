// The results file: one JSON line per frame (output/frame_json.h), the
// same content as the DDS TargetFrame samples, for replay and audit. A
// FrameSink: it runs on the output queue's thread, so a slow disk never
// holds back the frame path. Status samples are not written. Not
// real-time (allocation, file I/O).
#pragma once

#include <cstdio>
#include <memory>
#include <string>

#include "core/common/result.h"
#include "daemon/output/frame_output.h"

namespace sepadj::output {

class ResultsFile final : public FrameSink {
 public:
  // Creates (truncates) `path`.
  static Result<std::unique_ptr<ResultsFile>> Create(const std::string& path,
                                                     const std::string& system_id);
  ~ResultsFile() override;

  bool WriteFrame(const FrameOutput& frame) override;
  bool WriteStatus(const StatusOutput&) override { return true; }

 private:
  ResultsFile() = default;
  std::FILE* file_ = nullptr;
  std::string path_, system_id_;
};

}  // namespace sepadj::output
