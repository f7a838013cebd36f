// SyntheticSource: a calibrated camera looking at a MovingScene
// (core/sim/moving_scene.h), rendered in real time with its ground truth.
// A real FrameSource backend, not a test double: the daemon runs on it
// unchanged, and `sepadj simulate --recording` records it.
//
// Frame k shows the scene at t = k / frame_rate_hz; sequence = k and
// timestamp_ns = start_time_ns + round(k * 1e9 / frame_rate_hz). Cameras
// created with the same start time and rate deliver equal sequences and
// timestamps for the same instant (the daemon shares one start time).
// real_time paces Next() at the rate (frame k is due at its timestamp; a
// deadline before that is a kTimeout) like a free-running camera: a
// consumer that falls more than buffer_count frames behind loses the
// older frames (counted in frames_lost, a gap in the sequence); otherwise
// frames come as fast as they are rendered. A frame for which the pool has
// no free buffer (the consumer holds them all) is lost too. After `frames`
// frames (0: never) Next() returns kEndOfStream.
//
// Image formation is that of core/sim/target_renderer.h (Green's-theorem
// pixel integral of the blurred disc image through the full camera model,
// shot and read noise, quantisation), rearranged for speed:
//  - At Open(), `noise_frames` background frames (level, gradient, shot and
//    read noise, quantised) are exposed once, with the full renderer;
//    frame k starts as a copy of background frame k % noise_frames (so the
//    background noise repeats with that period).
//  - Per frame, only a window around each visible target is rendered: the
//    rim (ceil(1.01 * perimeter / max_edge_px), at least 64, projected
//    points through the full camera model) is blurred into a window buffer (AddBlurredPolygon with
//    a workspace), and each window pixel adds signal S e- to the copied background value: DN +=
//    gain * (S + sqrt(S) * N(0,1)) (the target's shot noise, Gaussian approximation of Poisson; the
//    background's is already in the copy), rounded, saturating at the full well or the format's
//    maximum.
// Why: bench/synthetic_source_benchmark.cc, demo geometry (1024 x 1024,
// 30 targets of 7-12 px), release build, 2 shared cores, one run
// 2026-12-15: the full renderer (Render(), every pixel's noise,
// max_edge_px 0.05) 42 ms per frame; this source 3.2 ms per frame
// (about 0.1 ms per target; the frame copy is 0.04 ms). 4 cameras at 30 Hz
// cost ~0.4 of a core, where the full renderer could not keep up with one.
// Workspaces are sized at Open() for targets up to 100 px across; a larger
// target makes them grow once (an allocation on that frame).
//
// A target is rendered when it faces the camera ((C - X) . n > 0), its rim
// projects (in front of the camera) and its window meets the image. Target
// normals come from the scene (SceneFromCell points them at the cameras).
//
// Threading: thread-bound like every FrameSource. Next() is real-time safe:
// after Open() it allocates nothing (buffers from a FramePool, workspaces
// sized at Open()), takes no lock; the only system call is the sleep of
// real_time pacing.
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "core/common/result.h"
#include "core/network/network.h"
#include "core/sim/moving_scene.h"
#include "core/sim/target_renderer.h"
#include "drivers/frame_pool.h"
#include "drivers/frame_source.h"

namespace sepadj::drivers {

struct SyntheticOptions {
  // The camera: id (also the frame's camera_id), intrinsics, width,
  // height, cam_from_world (world = the scene's frame).
  Camera camera;
  std::shared_ptr<const MovingScene> scene;  // never null
  // Format, bit depth, PSF, background, noise, full well, gain. Its seed
  // and max_edge_px are not used (see seed and max_edge_px below).
  RenderOptions render;
  double signal_e = 2000;     // e- in a pixel fully inside a target, > 0
  double frame_rate_hz = 30;  // > 0
  bool real_time = true;      // pace at the rate; false: as fast as possible
  int64_t frames = 0;         // 0: unlimited; then kEndOfStream
  uint64_t seed = 1;
  int buffer_count = 8;       // 2..64
  int64_t start_time_ns = 0;  // timestamp of frame 0, host clock; 0: HostNowNs() at Start()
  int noise_frames = 4;       // pre-rendered background frames, 1..64
  double max_edge_px = 0.25;  // rim polygon edge, (0, 0.5]

  // Names the first bad value and its range.
  Status Validate() const;
};

// The truth of one target in the last delivered frame.
struct SyntheticTargetImage {
  bool rendered = false;  // faces the camera, in front of it, window meets the image
  Eigen::Vector2d projected_center_px = Eigen::Vector2d::Zero();  // Project(C)
  double diameter_px = 0;  // 2 sqrt(area / pi) of the imaged rim polygon
};

struct SyntheticTruth {
  uint64_t sequence = 0;
  int64_t timestamp_ns = 0;
  double time_s = 0;  // scene time, k / frame_rate_hz
  Rigid3 world_from_part;
  std::vector<SceneTargetState> targets;     // the scene's order
  std::vector<SyntheticTargetImage> images;  // one per target, same order
};

Result<std::unique_ptr<FrameSource>> MakeSyntheticSource(SyntheticOptions options);

class SyntheticSource final : public FrameSource {
 public:
  explicit SyntheticSource(SyntheticOptions options);
  ~SyntheticSource() override;

  const SyntheticOptions& options() const { return options_; }
  // The truth of the last frame Next() delivered (sequence 0, empty
  // targets before the first).
  const SyntheticTruth& last_truth() const { return truth_; }

  // Renders frame k of this camera into `pixels` (width * height pixels of
  // the format, rows packed) and its truth into `truth`; what Next() does
  // after pacing. Deterministic: the same k gives the same image. Valid
  // from Open(); no allocation.
  void RenderFrame(int64_t k, std::byte* pixels, SyntheticTruth* truth) noexcept;

 protected:
  Status OpenImpl() override;
  Result<ConfigReport> ConfigureImpl(const CameraSettings& settings) override;
  Status StartImpl() override;
  void StopImpl() noexcept override;
  void CloseImpl() noexcept override;
  FrameResult NextImpl(Deadline deadline) noexcept override;

 private:
  int64_t TimestampNs(int64_t k) const noexcept;

  SyntheticOptions options_;
  std::unique_ptr<FramePool> pool_;
  std::vector<std::vector<std::byte>> backgrounds_;  // noise_frames exposed frames
  std::vector<Eigen::Vector2d> rim_;
  std::vector<Eigen::Vector2d> rim_in_window_;
  std::vector<double> window_e_;
  BlurWorkspace workspace_;
  SyntheticTruth truth_;
  int64_t next_frame_ = 0;
  int64_t start_ns_ = 0;
};

}  // namespace sepadj::drivers
