// The running cell: a frame source per camera, the frame-set sync and the
// measurement pipeline (core/pipeline), on their own threads. sepadjd runs
// it on the configured drivers; `sepadj replay` runs the identical code on
// a recording.
//
//   camera thread j:  source.Next() ──ring──►  pipeline thread:  FrameSetSync
//                     release ◄──return ring──     -> MeasurementPipeline -> on_frame
//
// Each source is driven by its own thread, which is the only one that
// calls it and releases its frames (FrameSource is thread-bound): frames
// go to the pipeline thread through a lock-free ring and come back through
// another one when the pipeline is done with them. The pipeline thread
// files them into the sync, processes each frame set that is ready, hands
// the output to `on_frame` (sepadjd: OutputQueue::TryPush, never
// blocking) and returns the frames.
//
// Live cameras: when the pipeline falls behind and a camera's ring is full
// the new frame is dropped and counted (measurement stays current). With
// `lossless` (replay) the camera thread waits instead: every recorded frame
// is processed, and a player's thread runs at niceness 10 so that reading
// the recording never delays the measurement path.
//
// A camera that delivers no frame for camera_timeout_s, or whose source
// reports the device lost, is not ok (status); it is ok again with its next
// frame. The sources reconnect by themselves (drivers/).
//
// When every source has ended (a recording played once), the sets still
// pending are flushed and finished() becomes true.
//
// Capture times: live sources' host timestamps mapped to CLOCK_REALTIME;
// a recording's as recorded (the recording host's CLOCK_MONOTONIC).
// Synthetic cameras render the cell's one scene (SceneFromCell) from a
// common start time, so their frames share sequence numbers.
//
// Start-up (Create, Start) allocates; the frame path on all threads does
// not (rings, sync, pipeline and output are sized at start-up), except for
// the error messages of failed frames, which are rate-limited in the log.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <semaphore>
#include <string>
#include <thread>
#include <vector>

#include "core/common/result.h"
#include "core/pipeline/measurement_pipeline.h"
#include "core/sync/frame_set_sync.h"
#include "daemon/config/cell_config.h"
#include "daemon/output/frame_output.h"
#include "daemon/service/spsc_ring.h"
#include "drivers/frame_source.h"

namespace sepadj::service {

struct RunnerOptions {
  // Replay: every camera plays the camera of this recording that has its
  // id, instead of its configured driver.
  std::string replay_recording;
  bool max_pace = false;  // players: as fast as the pipeline takes frames
  bool lossless = false;  // wait instead of dropping frames (replay)
  bool preload = false;   // players: each pass read into memory once (PlayerOptions)
  double camera_timeout_s = 2.0;
  int threads = 2;        // centroiding threads
  int buffer_count = 16;  // set by the runner: frames in each source's pool
};

// The pipeline's settings from the cell file. Errors name the key.
Result<PipelineOptions> PipelineOptionsFromCell(const config::CellConfig& cell);
// The cell's control (and part) targets as the pipeline's targets.
std::vector<CellTarget> TargetsFromCell(const config::CellConfig& cell);

// The cell's cameras as frame sources (Closed), in camera order: the
// configured driver of each (synthetic cameras share one scene and start
// time), or with options.replay_recording the recording's camera of the
// same id; each source's pool holds options.buffer_count frames.
struct CellSource {
  std::string id;
  std::unique_ptr<drivers::FrameSource> source;
  std::optional<drivers::CameraSettings> settings;  // Configure() with these
  bool recorded_time = false;                       // timestamps from a recording
};
Result<std::vector<CellSource>> MakeCellSources(const config::CellConfig& cell,
                                                const RunnerOptions& options);
// Open() and Configure() (adjustments logged as warnings), and a check
// that the source delivers the size of `model`. Errors name the camera.
Status OpenCellSource(CellSource* source, const sepadj::Camera& model);

struct CameraCounters {
  bool ok = false;
  bool ended = false;
  uint64_t frames = 0;           // delivered by the source
  uint64_t dropped = 0;          // ring full (live)
  uint64_t errors = 0;           // corrupt frames, other source errors
  uint64_t lost = 0;             // the source's own count
  uint64_t reopened = 0;         // re-opened with new settings (SIGHUP)
  uint64_t reopen_failures = 0;  // new settings that failed (running ones kept)
  // Delivering, but taken out of the network by the pipeline in the last
  // frame set: bumped, or its observations no longer fit (being re-oriented).
  bool out_of_network = false;
  uint64_t out_of_network_sets = 0;  // frame sets it was taken out of, in all
};

class CellRunner {
 public:
  using FrameCallback = std::function<void(const output::FrameOutput&)>;

  static Result<std::unique_ptr<CellRunner>> Create(const config::CellConfig& cell,
                                                    const RunnerOptions& options);
  ~CellRunner();  // Stop()
  CellRunner(const CellRunner&) = delete;
  CellRunner& operator=(const CellRunner&) = delete;

  // Opens, configures and starts every source, then the threads.
  // `on_frame` runs on the pipeline thread for every frame set (the
  // real-time path: it must not block, allocate or do I/O, except in a
  // lossless replay). Errors name the camera.
  Status Start(FrameCallback on_frame);
  // Stops the threads (the pipeline first, then the cameras), closes the
  // sources. Idempotent.
  void Stop();

  // Every source ended and every frame set processed.
  bool finished() const { return finished_.load(); }
  uint64_t frame_sets() const { return frame_sets_.load(); }
  // Steady-clock ns of the last frame set processed (0: none yet).
  int64_t last_frame_set_ns() const { return last_frame_set_ns_.load(); }

  // Thread-safe copies for the status.
  std::vector<CameraCounters> Counters() const;
  SyncStats sync_stats() const;

  // New solver settings (SIGHUP): applied by the pipeline thread before its
  // next frame set.
  Status SetSolver(const config::SolverConfig& solver);
  // New detection settings (SIGHUP): the detectors are made here (this
  // thread allocates) and swapped in by the pipeline thread before its
  // next frame set; no frame is dropped.
  Status SetDetection(const config::CellConfig& cell);

  // SIGHUP, cameras: the cameras whose driver or driver settings differ in
  // `cell` from the running ones. The camera list (ids, order) and each
  // camera's calibration, image size and starting pose must be unchanged:
  // the pipeline's network is built on them, so changing them needs a
  // restart (an error naming the camera and what changed). Replaying a
  // recording: none (every camera plays the recording).
  Result<std::vector<int>> ChangedCameras(const config::CellConfig& cell) const;
  // Re-opens these cameras with their settings in `cell`, each on its own
  // thread; returns once the new sources are made (not yet opened). The
  // camera stops, its frames come back from the pipeline, its source is
  // closed and the new one opened, configured and started; meanwhile it
  // is not ok and the other cameras go on measuring. When the new settings
  // fail (refused, camera not answering) the error is logged and the
  // camera goes back to its running settings (retried every second while
  // that fails: the camera is then lost).
  Status ReopenCameras(const config::CellConfig& cell, const std::vector<int>& cameras);

  const std::vector<std::string>& camera_ids() const { return camera_ids_; }
  size_t max_targets() const { return targets_; }

 private:
  struct Camera;
  CellRunner() = default;
  struct Reopen;
  void CameraLoop(int j) noexcept;
  // On camera j's thread: replaces its source; false when it has none
  // streaming afterwards (to be retried with cam.retry).
  bool ReplaceSource(Camera& cam, int j, CellSource next, bool fallback);
  void PipelineLoop() noexcept;
  void ProcessSet(const FrameSet& set, int64_t now_ns) noexcept;
  void ReturnFrame(int handle) noexcept;

  RunnerOptions options_;
  // options_ with the sources' pool size: what every source is made with
  // (start-up and re-opens).
  RunnerOptions source_options_;
  std::vector<std::string> camera_ids_;
  size_t targets_ = 0;
  std::vector<std::unique_ptr<Camera>> cameras_;
  std::unique_ptr<MeasurementPipeline> pipeline_;
  std::optional<FrameSetSync> sync_;
  FrameSet set_;
  std::vector<CameraImage> images_;
  FrameCallback on_frame_;
  int slots_per_camera_ = 0;
  int max_held_ = 0;  // frames of one camera the pipeline thread may hold

  std::atomic<bool> stop_pipeline_{false}, stop_cameras_{false};
  // Released by a camera thread for each frame it hands over: the pipeline
  // thread waits on it when it has nothing to do.
  std::counting_semaphore<> arrived_{0};
  std::atomic<bool> finished_{false};
  std::atomic<uint64_t> frame_sets_{0};
  std::atomic<int64_t> last_frame_set_ns_{0};
  std::thread pipeline_thread_;
  bool started_ = false;

  mutable std::mutex mailbox_mutex_;  // the pipeline thread only try_locks it
  std::optional<AdjustmentOptions> pending_solver_;
  // Detectors waiting to be swapped in, or (after the swap) the old ones.
  std::vector<CentroidDetector> pending_detectors_;
  DetectorOptions pending_detector_options_;
  bool detectors_pending_ = false;
  std::vector<sepadj::Camera> models_;  // the cameras as the pipeline was made
  config::CellConfig cell_;             // as started; cameras: see Camera::config
  SyncStats sync_stats_;                // copied under mailbox_mutex_ by the pipeline thread
};

}  // namespace sepadj::service
