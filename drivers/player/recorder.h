// Recorder: writes the frames of any FrameSources as a recording
// (recording.h, docs/recording-format.md).
//
// Recorder::Write() stores one frame: a PGM file and a line of the
// camera's index (flushed, so a recording cut off by a crash or a full
// disk is readable up to its last whole frame). Write() calls for
// different cameras may run on different threads; one camera's frames
// come from one thread. No allocation per frame; the file writes are
// system calls, so a recorder runs on its own threads, never on the
// real-time path (RecordSources() gives each source a thread).
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "core/common/result.h"
#include "drivers/frame_source.h"
#include "drivers/player/recording.h"

namespace sepadj::drivers {

class Recorder {
 public:
  struct Options {
    nlohmann::json calibration;   // network snapshot, or null
    nlohmann::json ground_truth;  // synthetic sources, or null
  };

  // `directory` must not exist or be empty; it is created.
  static Result<std::unique_ptr<Recorder>> Create(std::string directory, Options options);
  ~Recorder();

  // Adds a camera (id = its folder name) before its first frame; returns
  // its index. Writes the manifest.
  Result<int> AddCamera(std::string id, const std::string& source_spec,
                        const StreamDescription& description);

  // Stores a frame of camera `camera`. On error (disk full, ...) the
  // message names the file; the recording stays readable.
  Status Write(int camera, const Frame& frame);

  uint64_t frames_written(int camera) const;
  uint64_t bytes_written() const { return bytes_written_.load(std::memory_order_relaxed); }

  // Records the sources' final counters in the manifest and marks it
  // finished.
  Status Finish(const std::vector<SourceStats>& stats);

  const std::string& directory() const { return directory_; }

 private:
  struct Camera;
  Recorder(std::string directory, Options options);

  std::string directory_;
  Manifest manifest_;
  std::mutex manifest_mutex_;
  std::vector<std::unique_ptr<Camera>> cameras_;
  std::atomic<uint64_t> bytes_written_{0};
};

// Records `frames_per_camera` frames from every source (each already
// Open, configured and Streaming) into `recorder`, whose camera i is
// source i. One thread per source. A lost camera is reported through
// `on_event` and waited for (the source reconnects); the recording goes on
// until every camera has its frames, `stop` is set, or a camera has
// delivered nothing for `give_up_after_s`. `on_event` and `on_progress`
// may be called from the recording threads (serialised).
struct RecordProgress {
  std::vector<uint64_t> frames;  // per camera
  uint64_t bytes = 0;
};
struct RecordOptions {
  uint64_t frames_per_camera = 0;
  double give_up_after_s = 60;
  std::function<void(const std::string&)> on_event;
  std::function<void(const RecordProgress&)> on_progress;  // about 5 times a second
  const std::atomic<bool>* stop = nullptr;
};
Status RecordSources(const std::vector<FrameSource*>& sources, Recorder& recorder,
                     const RecordOptions& options);

}  // namespace sepadj::drivers
