// The per-frame-set measurement pipeline (DESIGN.md "Data flow"): one
// synchronised frame set in, one FrameOutput out.
//
//   1. centroiding of every present camera's image (CentroidDetector), the
//      cameras spread over `threads` threads (the caller's and
//      threads - 1 workers started at Create); with `windowed`, only in
//      windows around each target's image predicted from its current
//      coordinates and the camera's pose (size from its diameter), with a
//      full-frame pass at the detector's full_frame_interval;
//   2. correspondence per camera (KnownTargetMatcher): the cell's targets,
//      at their current coordinates (control values; the part's targets
//      where the last frame measured them, else their nominal start), are
//      projected with the camera's current pose and labelled one-to-one
//      when unambiguous;
//   3. the separate adjustment (SeparateAdjuster, the configured method and
//      budget) of the live network — every camera-target pair is in its
//      structure, the pairs matched in this frame set are the active
//      observations (Solve(network, active)), each weighted by its
//      centroid's sigma_px — warm-started from the previous frame's points
//      and poses. Datum: the control targets (fixed or weighted), or fixed
//      cameras; the poses of the other cameras are re-oriented every frame;
//   4. the output (SolutionOutput): targets with their covariance, flags,
//      solver figures, poses, and the latency of each stage.
//
// Degraded operation is explicit: a camera absent from the set (or whose
// image cannot be processed) contributes nothing, its pose is held, and
// the frame carries kFrameCameraMissing; a target matched in fewer than
// two cameras is unmeasured (kTargetTooFewRays, no coordinates); with fewer
// than two cameras in which anything was matched nothing is measured and
// the frame carries kFrameDegenerate. A target
// that is not measured keeps its last coordinates as the prediction for
// the next frame (the matcher's gate must cover its motion meanwhile),
// except the cell's targets that are not control: they are taken as one
// rigid part, whose pose is fitted in every frame set to those measured,
// when at least three are and they fit it within 1 % of the part's RMS
// radius or 3 sigma; from the cell file's coordinates, or, once those do
// not fit (rough values), from the part as measured in a set with half of
// its targets (the others join where they are measured later). An
// unmeasured one is then predicted where the part has taken it since it
// was last measured (at its nominal place on the part if never), so a
// target hidden while the part moves on is found again under its own id.
// So is a new target that has been seen to move with the part (the part's
// motion explained its own better than standing still did).
//
// New targets (not in the cell's list): after the known targets, the
// detections left unused in the cameras that contribute (and not within
// the gate of any known target's projection) go to the MultiViewMatcher
// (epipolar candidates across all camera pairs, triangulation,
// verification, unambiguous acceptance only). Each accepted target takes
// one of max_new_targets preallocated slots (points of the live network
// with every camera pair in its structure, inactive while free) and a new
// persistent id above every cell id (never reused); from then on it is
// tracked like the part's targets. It is tentative until measured again in
// the next frame set (then confirmed and reported among the part's
// targets, same flags), else freed at once: two glints that happen to lie
// on each other's epipolar line (0.3-1.3 per frame set in
// tests/core/correspondence_sequence_test.cc: ten glints per camera, 0.5 px
// gates, 4-8 cameras) never reach the output. A confirmed target not
// measured for new_target_timeout frame sets is freed (its id retired).
// FrameOutput::targets lists the cell's targets in the cell's order, then
// the confirmed new targets in slot order; labels() has tentative ones too.
//
// Bumped camera: a camera in which fewer than bump.max_matched_fraction of
// its projected known targets match, while at least two other cameras
// match more than bump.min_others_fraction, is taken out (its matches are
// discarded before they reach the network; it contributes nothing; frames
// carry kFrameCameraMissing) and centroided in full frame. Its detections
// and the control go to a re-orientation thread the pipeline owns
// (RobustResection, core/match/resection.h: offset vote, solvePnPRansac,
// refinement); the job is handed over and the result taken back through an
// atomic mailbox, the frame path never waits. The result is checked on the
// frame set that picks it up, with the normal gate: the camera rejoins when at least
// bump.min_control control targets and bump.accept_fraction of the
// projected ones match with an RMS below half the gate and, normalised by
// their sigma_px, with a median below the residual limit below; else a new
// job is posted, after 1, 2, 4 ... 256 frame sets (a camera that no pose
// fits is not re-oriented in a loop). The rest of the network goes on
// meanwhile.
//
// A camera whose observations no longer fit is found from its residuals
// too, after the solve: a camera that still matches (a move within the
// gate that the datum does not let the adjustment absorb, a changed
// interior orientation: focus, a knocked lens) but whose median normalised
// residual |v / sigma_px| is above bump.max_residual_ratio x the median of
// the other cameras' medians (at least 1), or when the median of all the
// cameras' medians is above max_residual_ratio (with few cameras one
// camera's error spreads into the others), the frame set is solved once
// without each camera in turn. A camera without which the others' median
// falls by max_residual_ratio, against the whole network and against
// leaving out any other camera, is taken out as bumped, and the frame set
// is solved without it, from the state before the solve, so that from
// that set on its observations reach no published coordinate. Otherwise nothing is
// taken out and the search waits 1, 2, 4 ... 256 frame sets. The search
// keeps to the solver's time budget: a frame set takes as many of its
// solves as can each have the time of the set's first solve, with the
// set's own solve again after them, and the rest follow in the next sets
// (stopped if the residuals fit again meanwhile).
// Judged with at least bump.min_projected observations per camera and at
// least three cameras judged.
//
// A label is checked by the other rays of its target too. One view cannot
// tell a target from whatever lies in its gate while its own image is
// missing (occluded, dropped): a new target not yet known, a glint. Such a
// ray misses the target the others intersect by up to the gate (~50 sigma
// for 1.5 px). After the solve (and after the cameras above), each
// target's worst ray, when its normalised residual |v / sigma_px| is above
// max_ray_residual_ratio x the median of the cameras' medians (at least 1),
// loses its label (the target then carries kTargetOutlierRays), and
// the frame set is solved again without those rays, from the state before
// the solve, with what is left of the solver's budget (none left: the set
// measures nothing, as any set the budget ends before its first
// iteration). Not in a camera with more of them than max(2, 2 %) of its
// rays (that is the camera's fault, for the tests above). Such a ray would
// otherwise reach its target's published coordinates (the adjustment's
// own outlier flags only flag it); a detection freed so is not searched
// for new targets before the next frame set. Counted: withdrawn_labels().
//
// ProcessDetections() runs the same stages from given detections (no
// centroiding): tests and benchmarks drive correspondence and adjustment
// with it.
//
// Real-time path: Process and ProcessDetections allocate nothing, take no
// lock a slower thread holds (the workers are woken by semaphores and only
// run centroiding; the re-orientation thread, which allocates, is handed
// its job through an atomic mailbox) and do no I/O. Create allocates. Process is called from one
// thread.
#pragma once

#include <Eigen/Core>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <climits>
#include <cstdint>
#include <memory>
#include <semaphore>
#include <span>
#include <string>
#include <thread>
#include <vector>

#include "core/adjust/adjustment.h"
#include "core/adjust/separate_adjustment.h"
#include "core/common/image_view.h"
#include "core/common/result.h"
#include "core/detect/centroid_detector.h"
#include "core/match/known_target_matcher.h"
#include "core/match/multiview_matcher.h"
#include "core/match/resection.h"
#include "core/network/network.h"
#include "core/pipeline/frame_output.h"
#include "core/pipeline/solution_output.h"

namespace sepadj {

struct CellTarget {
  int64_t id = 0;
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();  // control value, or nominal start
  bool control = false;
  Eigen::Vector3d sigma = Eigen::Vector3d::Zero();  // control: 0 = coordinate fixed
  double diameter = 10;                             // cell unit: the expected blob size
};

enum class PipelineDatum { kControl, kFixedCameras };

struct PipelineOptions {
  DetectorOptions detector;
  MatchOptions match;
  AdjustmentOptions adjustment;  // method separate or accelerated
  PipelineDatum datum = PipelineDatum::kControl;
  // Floor of an observation's sigma_px (the centroid's own estimate can be
  // optimistic for very bright targets: calibration and model errors).
  double min_sigma_px = 0.01;
  int threads = 2;  // 1..16: centroiding threads, the caller's included
  // Tracking: centroid only windows around the targets' predicted images
  // (CentroidDetector::Track: a full-frame pass on the first frame set and
  // every detector.full_frame_interval-th), else every frame in full.
  bool windowed = true;
  // New targets: slots, the matcher's gates, frame sets unseen before a
  // slot is freed, candidate detections per camera (a camera with more
  // unused detections takes no part in that frame set's search).
  int max_new_targets = 64;
  // A labelled ray this many times the median normalised residual (at
  // least 1) off its target after the solve is withdrawn (see above);
  // 0: never.
  double max_ray_residual_ratio = 10;
  MultiViewOptions multiview;
  int new_target_timeout = 10;
  int max_new_candidates = 1024;
  struct Bump {
    bool enabled = true;
    int min_projected = 8;  // fewer known targets projected: no judgement
    double max_matched_fraction = 0.3;
    double min_others_fraction = 0.6;
    int min_control = 6;
    double accept_fraction = 0.6;
    double max_residual_ratio = 2.5;  // > 1
    ResectionOptions resection;
  } bump;

  Status Validate() const;
};

// One camera's detections of a frame set (ProcessDetections); absent when
// !present.
struct CameraDetections {
  bool present = false;
  std::span<const Detection> detections;
};

inline constexpr int64_t kNoTarget = INT64_MIN;

// One camera's image of a frame set; absent when !present.
struct CameraImage {
  bool present = false;
  ImageView view;
  int64_t timestamp_ns = 0;
};

class MeasurementPipeline {
  using Clock0 = std::chrono::steady_clock::time_point;

 public:
  // `cameras`: the cell's cameras (calibration, image size, starting pose;
  // `fixed` is set from the datum). Errors: invalid options, no cameras, a
  // target list without enough control for the datum, duplicate ids.
  static Result<std::unique_ptr<MeasurementPipeline>> Create(const std::vector<Camera>& cameras,
                                                             const std::vector<CellTarget>& targets,
                                                             const PipelineOptions& options);
  ~MeasurementPipeline();
  MeasurementPipeline(const MeasurementPipeline&) = delete;
  MeasurementPipeline& operator=(const MeasurementPipeline&) = delete;

  // Processes one frame set (images in camera order, size cameras()).
  // `sync_us` is the time the set waited in synchronisation (reported as
  // the sync stage). The output stays valid until the next call.
  const output::FrameOutput& Process(std::span<const CameraImage> images, uint64_t sequence,
                                     int64_t capture_time_ns, float sync_us = 0) noexcept;
  // The same from detections (uv, sigma_px; no centroiding), in camera
  // order. The detections must stay valid until the next call.
  const output::FrameOutput& ProcessDetections(std::span<const CameraDetections> detections,
                                               uint64_t sequence, int64_t capture_time_ns,
                                               float sync_us = 0) noexcept;
  // Per camera, from the last frame set: the id given to each of its
  // detections (in their order), or kNoTarget.
  std::span<const int64_t> labels(int camera) const {
    return {labels_.data() + static_cast<size_t>(camera) * max_detections_,
            static_cast<size_t>(label_count_[camera])};
  }
  // Per camera: taken out as bumped (until a re-orientation is accepted).
  bool camera_bumped(int camera) const { return bumped_[camera] != 0; }
  // Re-orientations accepted so far (all cameras).
  int reorientations() const { return reorientations_; }
  // Labels withdrawn so far because their ray missed its target (all
  // cameras; see max_ray_residual_ratio).
  long withdrawn_labels() const { return withdrawn_labels_; }
  // Per camera, from the last frame set: the median of its normalised
  // residuals |v / sigma_px| after the solve (-1: not judged; never with
  // bump detection off), and the median of the judged cameras' medians.
  double residual_median(int camera) const { return residual_median_[camera]; }
  double residual_reference() const { return residual_reference_; }
  const MultiViewSummary& multiview_summary() const { return multiview_.summary(); }
  int live_new_targets() const { return live_slots_; }

  // New solver / matching settings (SIGHUP): from the next frame set.
  Status SetAdjustmentOptions(const AdjustmentOptions& options);
  Status SetMatchOptions(const MatchOptions& options);

  // New detection settings without allocating on the frame path: the
  // detectors are made anywhere (MakeDetectors allocates) and swapped in
  // by the thread that calls Process; *detectors then holds the old ones,
  // for their owner to free off the frame path.
  static Result<std::vector<CentroidDetector>> MakeDetectors(const DetectorOptions& options,
                                                             const std::vector<Camera>& cameras);
  void SwapDetectors(std::vector<CentroidDetector>* detectors, DetectorOptions* options) noexcept;
  const DetectorOptions& detector_options() const { return options_.detector; }

  int cameras() const { return static_cast<int>(network_.cameras.size()); }
  // The live network: current poses and target coordinates.
  const Network& network() const { return network_; }
  // Per camera, from the last Process: its detection and match summaries.
  const DetectionSummary& detection_summary(int camera) const {
    return detectors_[camera].summary();
  }
  const MatchSummary& match_summary(int camera) const { return matchers_[camera].summary(); }
  // Per camera: whether it contributed to the last frame set.
  bool camera_used(int camera) const { return camera_ok_[camera] != 0; }

 private:
  MeasurementPipeline() = default;
  void DetectCamera(int j) noexcept;
  void Predict(int j) noexcept;
  void WorkerLoop(int worker) noexcept;
  void ResectionLoop() noexcept;
  const output::FrameOutput& Measure(Clock0 t0, Clock0 t1, float sync_us) noexcept;
  // The cameras with an active observation (something matched in them).
  int CamerasUsed() const noexcept;
  // The part's pose from its targets measured in `f` (part_ok_ when at
  // least 3, not collinear, and rigid within part_tolerance_ or their
  // noise; else, with half of them measured, they become the reference).
  void FitPart(const output::FrameOutput& f) noexcept;
  // Camera j's median of |v / sigma_px| over its used observations in `s`,
  // or -1 with fewer than bump.min_projected; the median of medians[q],
  // q != j, that are >= 0 (-1: none).
  double CameraResidualMedian(const Solution& s, int j) noexcept;
  double OthersReference(const double* medians, int j) noexcept;
  // residual_median_ and residual_reference_ from `s`; with `take_out`,
  // the cameras that stand out are taken out (bumped_) and counted, else
  // kResidualsSuspect when the whole network does not fit, or
  // kResidualsFit.
  static constexpr int kResidualsFit = 0, kResidualsSuspect = -1;
  int JudgeResiduals(const Solution& s, bool take_out) noexcept;
  // The median of the other cameras' residual medians after a solve
  // without camera c from the state before the frame's solve (infinite if
  // that fails); the network's state is left for the caller to restore.
  double LeaveOneOutLevel(int c) noexcept;
  // From search_level_: the camera without which the others fit, or -1.
  int DecideMisfit() const noexcept;
  // The median of |v / sigma_px| of camera j's control matches in this
  // frame set (matched with the candidate pose), or -1 without any.
  double CandidateResidualMedian(int j) noexcept;
  // The points and poses as they were before this frame set's solve.
  void RestoreStateBeforeSolve() noexcept;

  PipelineOptions options_;
  Network network_;
  std::vector<CentroidDetector> detectors_;
  std::vector<KnownTargetMatcher> matchers_;
  SeparateAdjuster adjuster_;
  SolutionOutput solution_output_;
  output::FrameOutput frame_;
  std::vector<uint8_t> active_;      // per observation
  std::vector<KnownTarget> known_;   // per point, current coordinates
  std::vector<Eigen::Vector2d> uv_;  // detections of one camera
  std::vector<double> diameter_;     // per point
  // Per camera: the predicted images of the targets (windowed mode).
  std::vector<std::vector<Prediction>> predictions_;
  std::vector<int> prediction_count_;
  std::vector<unsigned char> camera_ok_;
  std::vector<Status> detect_status_;  // per camera, from the last Process
  // The state before the solve, restored when it fails.
  std::vector<Eigen::Vector3d> previous_xyz_;
  std::vector<Rigid3> previous_pose_;
  // Observation index of (camera j, point i): j * points + i.
  int points_ = 0;
  int cell_points_ = 0;  // then max_new_targets slots
  int max_detections_ = 0;
  int64_t next_id_ = 0;
  uint64_t frame_count_ = 0;
  std::vector<CameraDetections> input_;   // per camera, this frame set
  std::vector<unsigned char> live_;       // per point: cell, or slot in use
  std::vector<uint64_t> last_seen_;       // per point: frame measured last
  std::vector<unsigned char> confirmed_;  // per point: cell, or new and measured twice
  int live_slots_ = 0;
  std::vector<KnownTarget> known_list_;  // live points, compact
  std::vector<int> known_point_;         // its point index
  std::vector<int64_t> labels_;          // camera x max_detections
  std::vector<int> label_count_;
  std::vector<int> control_points_;  // point indices of the control
  // The part: the cell's targets that are not control, as one rigid body.
  // part_from_ref_ (valid: part_ok_) is fitted in each frame set to those
  // measured, from their reference coordinates: the cell file's, until
  // those do not fit, then the part as measured (part_ref_measured_). Each
  // keeps where it was last measured, also in the part's frame then, so an
  // unmeasured one is predicted as the part moved.
  std::vector<int> part_points_;           // point indices
  std::vector<Eigen::Vector3d> part_ref_;  // per cell point (the cell file's xyz at first)
  // Per cell point, its reference: none; sound (the cell file's, or as
  // measured); rough (not measured when the references became the part as
  // measured: mapped there from the old one; prediction only, no fit).
  enum : unsigned char { kRefNone, kRefSound, kRefRough };
  std::vector<unsigned char> part_ref_state_;
  bool part_ref_measured_ = false;
  std::vector<Eigen::Vector3d> fit_ref_, fit_measured_;
  double part_tolerance_ = 0;  // 1 % of the part's RMS radius
  Rigid3 part_from_ref_;
  bool part_ok_ = false;
  std::vector<Eigen::Vector3d> seen_xyz_;      // per point: last measured
  std::vector<Eigen::Vector3d> seen_in_part_;  // the same, by part_from_ref_ then
  std::vector<unsigned char> seen_part_ok_;
  std::vector<unsigned char> rides_part_;  // per new target: moves with the part
  MultiViewMatcher multiview_;
  std::vector<MultiViewCamera> mv_cameras_;
  std::vector<Eigen::Vector2d> mv_uv_, mv_sigma_;  // camera x max_new_candidates
  std::vector<int> mv_index_;                      // its detection index
  // Bumped cameras and the re-orientation mailbox.
  std::vector<unsigned char> bumped_;
  std::vector<double> matched_fraction_;
  std::vector<double> residual_median_;   // per camera, last frame set
  std::vector<double> residual_scratch_;  // points_ (a camera's), or cameras
  double residual_reference_ = 0;         // median of the judged medians
  std::vector<double> loo_median_;        // per camera, a solve without one
  std::vector<uint8_t> active_saved_;     // one camera's row of active_
  bool search_active_ = false;            // a search spread over frame sets
  int search_next_ = 0;                   // the next camera to leave out
  double search_all_ = 0;                 // the network's level when it began
  std::vector<double> search_level_;      // per camera, -1: not left out yet
  // A wait after a refusal: 1, 2, 4 ... 256 frame sets, 0 once reset.
  struct Backoff {
    uint64_t next = 0;  // not before this frame set
    int wait = 1;
    bool Due(uint64_t frame) const { return frame >= next; }
    void Refuse(uint64_t frame) {
      next = frame + static_cast<uint64_t>(wait);
      wait = std::min(2 * wait, 256);
    }
    void Reset() { wait = 1; }
  };
  std::vector<Backoff> job_backoff_;  // per camera: its re-orientation jobs
  Backoff search_backoff_;            // the misfit search
  int reorientations_ = 0;
  long withdrawn_labels_ = 0;
  // Per observation (j * points + i): the detection of camera j it was
  // made from in this frame set.
  std::vector<int32_t> obs_detection_;
  // Rays that missed their target (observation indices): the candidates,
  // then those withdrawn in this frame set; per camera the candidates'
  // count and its rays.
  std::vector<int32_t> gross_;
  std::vector<int> gross_count_, camera_rays_;
  // Withdraws the labels of the rays that miss their targets in `s` (see
  // max_ray_residual_ratio); how many.
  int WithdrawGrossRays(const Solution& s) noexcept;
  enum : int { kMailIdle, kMailPosted, kMailDone };
  std::atomic<int> mail_{kMailIdle};
  int job_camera_ = -1;
  std::vector<Eigen::Vector3d> job_control_;
  std::vector<Eigen::Vector2d> job_uv_;
  int job_uv_count_ = 0;
  Rigid3 job_start_;
  Intrinsics job_intrinsics_;
  int job_width_ = 0, job_height_ = 0;
  ResectionResult job_result_;
  std::thread resection_thread_;
  std::unique_ptr<std::counting_semaphore<4>> job_ready_;

  // Centroiding workers.
  std::span<const CameraImage> images_;
  std::atomic<int> next_camera_{0};
  std::vector<std::thread> workers_;
  std::unique_ptr<std::counting_semaphore<64>> work_;
  std::unique_ptr<std::counting_semaphore<64>> done_;
  std::atomic<bool> stop_{false};
};

}  // namespace sepadj
