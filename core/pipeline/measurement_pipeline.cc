#include "core/pipeline/measurement_pipeline.h"

#include <algorithm>
#include <chrono>
#include <climits>
#include <cmath>
#include <limits>
#include <optional>
#include <set>
#include <string>

#include "core/camera/camera_model.h"
#include "core/common/thread_role.h"
#include "core/geometry/helmert.h"

namespace sepadj {
namespace {

using Clock = std::chrono::steady_clock;

float Micros(Clock::time_point a, Clock::time_point b) {
  return static_cast<float>(std::chrono::duration<double, std::micro>(b - a).count());
}

// The median of values[0, n), n >= 1 (reorders them).
double Median(double* values, int n) noexcept {
  const int half = n / 2;
  std::nth_element(values, values + half, values + n);
  if (n % 2 == 1) return values[half];
  return 0.5 * (values[half] + *std::max_element(values, values + half));
}

}  // namespace

Status PipelineOptions::Validate() const {
  if (Status s = detector.Validate(); !s.ok()) return Error{"detection: " + s.message()};
  if (Status s = match.Validate(); !s.ok()) return Error{"matching: " + s.message()};
  if (adjustment.method == Method::kBundle) {
    return Error{"solver: the bundle method is not available in the real-time pipeline"};
  }
  if (Status s = adjustment.Validate(); !s.ok()) return Error{"solver: " + s.message()};
  if (!(min_sigma_px > 0)) return Error{"min_sigma_px must be positive"};
  if (Status s = multiview.Validate(); !s.ok()) return Error{"new targets: " + s.message()};
  if (max_new_targets < 0) return Error{"max_new_targets must be >= 0"};
  if (!(max_ray_residual_ratio == 0 || max_ray_residual_ratio > 1)) {
    return Error{"max_ray_residual_ratio must be 0 (off) or > 1"};
  }
  if (new_target_timeout < 1) return Error{"new_target_timeout must be >= 1"};
  if (max_new_candidates < 0) return Error{"max_new_candidates must be >= 0"};
  if (!(bump.max_matched_fraction >= 0 && bump.max_matched_fraction < 1) ||
      !(bump.min_others_fraction > bump.max_matched_fraction) || bump.min_control < 4 ||
      !(bump.accept_fraction > 0 && bump.accept_fraction <= 1) || bump.min_projected < 1 ||
      !(bump.max_residual_ratio > 1)) {
    return Error{"bump detection options out of range"};
  }
  if (threads < 1 || threads > 16) {
    return Error{"threads must be 1..16, got " + std::to_string(threads)};
  }
  return Status::Ok();
}

Result<std::unique_ptr<MeasurementPipeline>> MeasurementPipeline::Create(
    const std::vector<Camera>& cameras, const std::vector<CellTarget>& targets,
    const PipelineOptions& options) {
  if (Status s = options.Validate(); !s.ok()) return Error{s.message()};
  if (cameras.empty()) return Error{"the pipeline needs at least one camera"};
  if (targets.empty()) return Error{"the pipeline needs targets to measure"};
  std::set<int64_t> ids;
  int control = 0;
  for (const CellTarget& t : targets) {
    if (!ids.insert(t.id).second) return Error{"target id " + std::to_string(t.id) + " twice"};
    control += t.control ? 1 : 0;
  }
  if (options.datum == PipelineDatum::kControl && control < 3) {
    return Error{"datum 'control' needs at least 3 control targets, the cell has " +
                 std::to_string(control)};
  }
  std::unique_ptr<MeasurementPipeline> p(new MeasurementPipeline());
  p->options_ = options;
  Network& net = p->network_;
  net.cameras = cameras;
  for (Camera& c : net.cameras) c.fixed = options.datum == PipelineDatum::kFixedCameras;
  for (const CellTarget& t : targets) {
    Point point;
    point.id = t.id;
    point.xyz = t.xyz;
    point.is_control = t.control;
    if (t.control) {
      point.control.xyz = t.xyz;
      point.control.sigma = t.sigma;
    }
    net.points.push_back(point);
    p->known_.push_back({t.id, t.xyz});
    p->diameter_.push_back(t.diameter);
  }
  p->cell_points_ = static_cast<int>(net.points.size());
  int64_t max_id = INT64_MIN;
  for (const CellTarget& t : targets) max_id = std::max(max_id, t.id);
  p->next_id_ = max_id + 1;
  for (int s = 0; s < options.max_new_targets; ++s) {
    Point slot;  // inactive until used: no active observation
    slot.id = kNoTarget;
    net.points.push_back(slot);
    p->known_.push_back({kNoTarget, Eigen::Vector3d::Zero()});
    p->diameter_.push_back(targets.front().diameter);
  }
  p->points_ = static_cast<int>(net.points.size());
  p->live_.assign(p->points_, 0);
  std::fill(p->live_.begin(), p->live_.begin() + p->cell_points_, 1);
  p->last_seen_.assign(p->points_, 0);
  p->confirmed_ = p->live_;
  p->known_list_.resize(p->points_);
  p->known_point_.resize(p->points_);
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (int i = 0; i < p->cell_points_; ++i) {
    p->part_ref_.push_back(targets[i].xyz);
    if (targets[i].control) {
      p->control_points_.push_back(i);
    } else {
      p->part_points_.push_back(i);
      centroid += targets[i].xyz;
    }
  }
  if (!p->part_points_.empty()) {
    centroid /= static_cast<double>(p->part_points_.size());
    double sq = 0;
    for (int i : p->part_points_) sq += (targets[i].xyz - centroid).squaredNorm();
    // The cell file's coordinates and a measurement of a rigid part agree
    // far better than this; targets on parts that move apart do not.
    p->part_tolerance_ = 0.01 * std::sqrt(sq / static_cast<double>(p->part_points_.size()));
  }
  p->part_ref_state_.assign(p->cell_points_, kRefSound);
  p->fit_ref_.resize(p->part_points_.size());
  p->fit_measured_.resize(p->part_points_.size());
  p->seen_xyz_.resize(p->points_);
  p->seen_in_part_.resize(p->points_);
  p->seen_part_ok_.assign(p->points_, 0);
  p->rides_part_.assign(p->points_, 0);
  // Every camera-target pair: the frame's matches are the active ones.
  for (int j = 0; j < static_cast<int>(net.cameras.size()); ++j) {
    for (int i = 0; i < p->points_; ++i) {
      Observation o;
      o.camera = j;
      o.point = i;
      o.sigma_px = Eigen::Vector2d::Constant(1.0);
      net.observations.push_back(o);
    }
  }
  p->active_.assign(net.observations.size(), 0);
  p->obs_detection_.assign(net.observations.size(), -1);
  p->gross_.reserve(p->points_);
  p->gross_count_.assign(net.cameras.size(), 0);
  p->camera_rays_.assign(net.cameras.size(), 0);
  Result<std::vector<CentroidDetector>> detectors = MakeDetectors(options.detector, net.cameras);
  if (!detectors.ok()) return detectors.error();
  p->detectors_ = std::move(detectors.value());
  for (const Camera& c : net.cameras) {
    Result<KnownTargetMatcher> m =
        KnownTargetMatcher::Create(options.match, p->points_, options.detector.max_detections);
    if (!m.ok()) return Error{"camera " + c.id + ": " + m.error().message};
    p->matchers_.push_back(std::move(m).value());
  }
  p->uv_.resize(options.detector.max_detections);
  const int nc = static_cast<int>(net.cameras.size());
  p->max_detections_ = options.detector.max_detections;
  p->input_.resize(nc);
  p->labels_.assign(static_cast<size_t>(nc) * p->max_detections_, kNoTarget);
  p->label_count_.assign(nc, 0);
  const int mc = options.max_new_candidates;
  Result<MultiViewMatcher> mv =
      MultiViewMatcher::Create(options.multiview, nc, mc,
                               std::max(64, 16 * options.max_new_targets), options.max_new_targets);
  if (!mv.ok()) return mv.error();
  p->multiview_ = std::move(mv).value();
  p->mv_cameras_.resize(nc);
  p->mv_uv_.resize(static_cast<size_t>(nc) * mc);
  p->mv_sigma_.resize(static_cast<size_t>(nc) * mc);
  p->mv_index_.resize(static_cast<size_t>(nc) * mc);
  p->bumped_.assign(nc, 0);
  p->matched_fraction_.assign(nc, 0.0);
  p->residual_median_.assign(nc, -1.0);
  p->residual_scratch_.resize(std::max<size_t>(p->points_, nc));
  p->loo_median_.assign(nc, -1.0);
  p->search_level_.assign(nc, -1.0);
  p->active_saved_.resize(p->points_);
  p->job_backoff_.assign(nc, Backoff{});
  p->job_control_.resize(p->control_points_.size());
  p->job_uv_.resize(p->max_detections_);
  p->predictions_.assign(net.cameras.size(), std::vector<Prediction>(p->points_));
  p->prediction_count_.assign(net.cameras.size(), 0);
  p->camera_ok_.assign(net.cameras.size(), 0);
  p->detect_status_.assign(net.cameras.size(), Status::Ok());
  if (Status s = p->adjuster_.SetOptions(options.adjustment); !s.ok()) return Error{s.message()};
  if (Status s = p->adjuster_.Prepare(net); !s.ok()) return Error{s.message()};
  p->solution_output_.Reset(net, &p->frame_);
  p->previous_xyz_.resize(net.points.size());
  p->previous_pose_.resize(net.cameras.size());

  const int workers = std::min(options.threads, static_cast<int>(net.cameras.size())) - 1;
  p->work_ = std::make_unique<std::counting_semaphore<64>>(0);
  p->done_ = std::make_unique<std::counting_semaphore<64>>(0);
  for (int w = 0; w < workers; ++w) {
    p->workers_.emplace_back([raw = p.get(), w] { raw->WorkerLoop(w); });
  }
  if (options.bump.enabled) {
    p->job_ready_ = std::make_unique<std::counting_semaphore<4>>(0);
    p->resection_thread_ = std::thread([raw = p.get()] { raw->ResectionLoop(); });
  }
  return p;
}

MeasurementPipeline::~MeasurementPipeline() {
  stop_.store(true);
  for (size_t w = 0; w < workers_.size(); ++w) work_->release();
  for (std::thread& t : workers_) t.join();
  if (resection_thread_.joinable()) {
    job_ready_->release();
    resection_thread_.join();
  }
}

void MeasurementPipeline::ResectionLoop() noexcept {
  EnterThreadRole(ThreadRole::kBackground, "resection");
  for (;;) {
    job_ready_->acquire();
    if (stop_.load()) return;
    if (mail_.load(std::memory_order_acquire) != kMailPosted) continue;
    try {
      job_result_ = RobustResection(
          job_intrinsics_, job_width_, job_height_, job_start_,
          std::span<const Eigen::Vector3d>(job_control_.data(), job_control_.size()),
          std::span<const Eigen::Vector2d>(job_uv_.data(), job_uv_count_), options_.bump.resection);
    } catch (...) {  // OpenCV throws on degenerate input
      job_result_ = ResectionResult{};
    }
    mail_.store(kMailDone, std::memory_order_release);
  }
}

Status MeasurementPipeline::SetAdjustmentOptions(const AdjustmentOptions& options) {
  PipelineOptions o = options_;
  o.adjustment = options;
  if (Status s = o.Validate(); !s.ok()) return s;
  if (Status s = adjuster_.SetOptions(options); !s.ok()) return s;
  options_.adjustment = options;
  return Status::Ok();
}

Status MeasurementPipeline::SetMatchOptions(const MatchOptions& options) {
  if (Status s = options.Validate(); !s.ok()) return s;
  for (size_t j = 0; j < matchers_.size(); ++j) {
    Result<KnownTargetMatcher> m =
        KnownTargetMatcher::Create(options, points_, options_.detector.max_detections);
    if (!m.ok()) return Error{m.error().message};
    matchers_[j] = std::move(m).value();
  }
  options_.match = options;
  return Status::Ok();
}

Result<std::vector<CentroidDetector>> MeasurementPipeline::MakeDetectors(
    const DetectorOptions& options, const std::vector<Camera>& cameras) {
  std::vector<CentroidDetector> detectors;
  for (const Camera& c : cameras) {
    Result<CentroidDetector> d = CentroidDetector::Create(options, c.width, c.height);
    if (!d.ok()) return Error{"camera " + c.id + ": " + d.error().message};
    detectors.push_back(std::move(d).value());
  }
  return detectors;
}

void MeasurementPipeline::SwapDetectors(std::vector<CentroidDetector>* detectors,
                                        DetectorOptions* options) noexcept {
  if (detectors->size() != detectors_.size()) return;  // not made for these cameras
  detectors_.swap(*detectors);
  std::swap(options_.detector, *options);
}

void MeasurementPipeline::Predict(int j) noexcept {
  const Camera& camera = network_.cameras[j];
  const double f =
      camera.intrinsics.model == CameraModel::kOpenCv
          ? camera.intrinsics[opencv_index::kFx]
          : camera.intrinsics[photogrammetric_index::kC] / camera.intrinsics.pixel_size_mm[0];
  int n = 0;
  for (int i = 0; i < points_; ++i) {
    if (!live_[i]) continue;
    const Eigen::Vector3d xc = camera.cam_from_world * known_[i].point_in_world;
    if (!(xc.z() > 0)) continue;
    const std::optional<Eigen::Vector2d> uv = Project(camera.intrinsics, xc);
    if (!uv || (*uv)[0] < -0.5 || (*uv)[1] < -0.5 || (*uv)[0] > camera.width - 0.5 ||
        (*uv)[1] > camera.height - 0.5) {
      continue;
    }
    Prediction& p = predictions_[j][n++];
    p.uv = *uv;
    p.radius_px = 0.5 * std::abs(f) * diameter_[i] / xc.z();
    p.eccentricity_px.setZero();
  }
  prediction_count_[j] = n;
}

void MeasurementPipeline::DetectCamera(int j) noexcept {
  const CameraImage& image = images_[j];
  if (!image.present) {
    camera_ok_[j] = 0;
    return;
  }
  if (options_.windowed && !bumped_[j]) {  // a bumped camera: full frame
    Predict(j);
    detect_status_[j] = detectors_[j].Track(
        image.view, std::span<const Prediction>(predictions_[j].data(), prediction_count_[j]));
  } else {
    detect_status_[j] = detectors_[j].Detect(image.view);
  }
  camera_ok_[j] = detect_status_[j].ok() ? 1 : 0;
}

void MeasurementPipeline::WorkerLoop(int worker) noexcept {
  const std::string name = "detect" + std::to_string(worker + 1);
  EnterThreadRole(ThreadRole::kPipeline, name.c_str());
  for (;;) {
    work_->acquire();
    if (stop_.load()) return;
    const int n = static_cast<int>(images_.size());
    for (int j = next_camera_.fetch_add(1); j < n; j = next_camera_.fetch_add(1)) DetectCamera(j);
    done_->release();
  }
}

const output::FrameOutput& MeasurementPipeline::Process(std::span<const CameraImage> images,
                                                        uint64_t sequence, int64_t capture_time_ns,
                                                        float sync_us) noexcept {
  const Clock::time_point t0 = Clock::now();
  const int n_cameras = cameras();
  output::FrameOutput& f = frame_;
  f.sequence = sequence;
  f.capture_time_ns = capture_time_ns;
  f.flags = 0;

  // 1. Centroiding, cameras spread over the workers and this thread.
  images_ = images.first(std::min<size_t>(images.size(), n_cameras));
  std::fill(camera_ok_.begin(), camera_ok_.end(), 0);
  next_camera_.store(0);
  for (size_t w = 0; w < workers_.size(); ++w) work_->release();
  for (int j = next_camera_.fetch_add(1); j < static_cast<int>(images_.size());
       j = next_camera_.fetch_add(1)) {
    DetectCamera(j);
  }
  for (size_t w = 0; w < workers_.size(); ++w) done_->acquire();
  const Clock::time_point t1 = Clock::now();
  for (int j = 0; j < n_cameras; ++j) {
    input_[j].present = camera_ok_[j] != 0;
    input_[j].detections =
        camera_ok_[j] ? detectors_[j].detections() : std::span<const Detection>();
  }
  return Measure(t0, t1, sync_us);
}

const output::FrameOutput& MeasurementPipeline::ProcessDetections(
    std::span<const CameraDetections> detections, uint64_t sequence, int64_t capture_time_ns,
    float sync_us) noexcept {
  const Clock::time_point t0 = Clock::now();
  output::FrameOutput& f = frame_;
  f.sequence = sequence;
  f.capture_time_ns = capture_time_ns;
  f.flags = 0;
  for (int j = 0; j < cameras(); ++j) {
    input_[j] = j < static_cast<int>(detections.size()) ? detections[j] : CameraDetections{};
    camera_ok_[j] = input_[j].present ? 1 : 0;
  }
  return Measure(t0, t0, sync_us);
}

const output::FrameOutput& MeasurementPipeline::Measure(Clock0 t0, Clock0 t1,
                                                        float sync_us) noexcept {
  const int n_cameras = cameras();
  output::FrameOutput& f = frame_;
  ++frame_count_;
  const int max_d = max_detections_;
  // 2a. A re-orientation that came back: its camera is matched with the new
  // pose in this frame set and rejoins if that fits.
  int candidate = -1;
  Rigid3 candidate_pose;
  if (options_.bump.enabled && mail_.load(std::memory_order_acquire) == kMailDone) {
    if (job_result_.ok && bumped_[job_camera_]) {
      candidate = job_camera_;
      candidate_pose = job_result_.cam_from_world;
    } else if (bumped_[job_camera_]) {
      job_backoff_[job_camera_].Refuse(frame_count_);
    }
    mail_.store(kMailIdle, std::memory_order_release);
  }
  // The live targets where they were last measured.
  int nk = 0;
  for (int i = 0; i < points_; ++i) {
    if (!live_[i]) continue;
    known_list_[nk] = known_[i];
    known_point_[nk++] = i;
  }
  const std::span<const KnownTarget> known(known_list_.data(), static_cast<size_t>(nk));

  // 2b. Known targets, per camera.
  std::fill(active_.begin(), active_.end(), 0);
  for (int j = 0; j < n_cameras; ++j) {
    matched_fraction_[j] = -1;  // not judged
    label_count_[j] = 0;
    if (!camera_ok_[j]) {
      f.flags |= output::kFrameCameraMissing;
      continue;
    }
    const std::span<const Detection> detections = input_[j].detections;
    const int n = static_cast<int>(std::min(detections.size(), uv_.size()));
    label_count_[j] = n;
    std::fill_n(labels_.begin() + static_cast<size_t>(j) * max_d, n, kNoTarget);
    if (bumped_[j] && j != candidate) continue;  // its pose is lost: nothing to match
    const Camera& camera = network_.cameras[j];
    const Rigid3& pose = j == candidate ? candidate_pose : camera.cam_from_world;
    for (int k = 0; k < n; ++k) uv_[k] = detections[k].uv;
    const Status matched =
        matchers_[j].Match(camera.intrinsics, pose, camera.width, camera.height, known,
                           std::span<const Eigen::Vector2d>(uv_.data(), n));
    if (!matched.ok()) {
      camera_ok_[j] = 0;
      label_count_[j] = 0;
      f.flags |= output::kFrameCameraMissing;
      continue;
    }
    const MatchSummary& ms = matchers_[j].summary();
    if (ms.projected >= options_.bump.min_projected) {
      matched_fraction_[j] = static_cast<double>(ms.matched) / ms.projected;
    }
  }

  // 2c. Bumped cameras: judged before their matches reach the network.
  if (options_.bump.enabled) {
    const PipelineOptions::Bump& b = options_.bump;
    for (int j = 0; j < n_cameras; ++j) {
      if (!camera_ok_[j]) continue;
      if (j == candidate) {
        const Camera& camera = network_.cameras[j];
        int control_projected = 0;
        for (int i : control_points_) {
          const std::optional<Eigen::Vector2d> uv =
              Project(camera.intrinsics, candidate_pose * known_[i].point_in_world);
          control_projected += uv && uv->x() > -0.5 && uv->y() > -0.5 &&
                                       uv->x() < camera.width - 0.5 && uv->y() < camera.height - 0.5
                                   ? 1
                                   : 0;
        }
        int control_matched = 0;
        double sum_sq = 0;
        for (const TargetMatch& m : matchers_[j].matches()) {
          if (!network_.points[known_point_[m.target]].is_control) continue;
          ++control_matched;
          sum_sq += m.distance_px * m.distance_px;
        }
        const double rms =
            control_matched > 0 ? std::sqrt(sum_sq / (2.0 * control_matched)) : 1e300;
        const double residual_limit = b.max_residual_ratio * std::max(residual_reference_, 1.0);
        if (control_matched >= b.min_control &&
            control_matched >= b.accept_fraction * control_projected &&
            rms < 0.5 * options_.match.gate_px && CandidateResidualMedian(j) <= residual_limit) {
          bumped_[j] = 0;
          job_backoff_[j].Reset();
          network_.cameras[j].cam_from_world = candidate_pose;
          ++reorientations_;
        } else {
          job_backoff_[j].Refuse(frame_count_);
        }
        continue;
      }
      if (bumped_[j] || matched_fraction_[j] < 0 ||
          matched_fraction_[j] >= b.max_matched_fraction) {
        continue;
      }
      int good_others = 0;
      for (int k = 0; k < n_cameras; ++k) {
        good_others +=
            k != j && !bumped_[k] && matched_fraction_[k] > b.min_others_fraction ? 1 : 0;
      }
      if (good_others >= 2) bumped_[j] = 1;
    }
    // A job for a bumped camera when the mailbox is free (round robin).
    if (mail_.load(std::memory_order_acquire) == kMailIdle) {
      for (int step = 1; step <= n_cameras; ++step) {
        const int j = (std::max(job_camera_, 0) + step) % n_cameras;
        if (!bumped_[j] || !camera_ok_[j] || !job_backoff_[j].Due(frame_count_)) continue;
        const Camera& camera = network_.cameras[j];
        job_camera_ = j;
        job_intrinsics_ = camera.intrinsics;
        job_width_ = camera.width;
        job_height_ = camera.height;
        job_start_ = camera.cam_from_world;
        for (size_t c = 0; c < control_points_.size(); ++c) {
          job_control_[c] = known_[control_points_[c]].point_in_world;
        }
        job_uv_count_ = label_count_[j];
        for (int k = 0; k < job_uv_count_; ++k) job_uv_[k] = input_[j].detections[k].uv;
        mail_.store(kMailPosted, std::memory_order_release);
        job_ready_->release();
        break;
      }
    }
  }
  for (int j = 0; j < n_cameras; ++j) {
    if (camera_ok_[j] && bumped_[j]) f.flags |= output::kFrameCameraMissing;
  }

  // 2d. The known targets' observations.
  for (int j = 0; j < n_cameras; ++j) {
    if (!camera_ok_[j] || bumped_[j]) continue;
    const std::span<const Detection> detections = input_[j].detections;
    for (const TargetMatch& m : matchers_[j].matches()) {
      const int i = known_point_[m.target];
      const int o = j * points_ + i;
      const Detection& d = detections[m.detection];
      Observation& obs = network_.observations[o];
      obs.uv = d.uv;
      obs.sigma_px = d.sigma_px.cwiseMax(options_.min_sigma_px);
      active_[o] = 1;
      obs_detection_[o] = m.detection;
      labels_[static_cast<size_t>(j) * max_d + m.detection] = known_[i].id;
    }
  }

  // 2e. New targets from the detections no known target claimed nor could
  // be.
  if (live_slots_ < options_.max_new_targets) {
    const int mc = options_.max_new_candidates;
    int usable = 0;
    for (int j = 0; j < n_cameras; ++j) {
      MultiViewCamera& c = mv_cameras_[j];
      c.usable = false;
      c.uv = {};
      c.sigma_px = {};
      if (!camera_ok_[j] || bumped_[j]) continue;
      const std::span<const Detection> detections = input_[j].detections;
      const size_t base = static_cast<size_t>(j) * mc;
      int m = 0;
      bool overflow = false;
      for (int k = 0; k < label_count_[j]; ++k) {
        if (labels_[static_cast<size_t>(j) * max_d + k] != kNoTarget ||
            matchers_[j].near_projection(k)) {
          continue;
        }
        if (m == mc) {
          overflow = true;
          break;
        }
        mv_uv_[base + m] = detections[k].uv;
        mv_sigma_[base + m] = detections[k].sigma_px.cwiseMax(options_.min_sigma_px);
        mv_index_[base + m] = k;
        ++m;
      }
      if (overflow || m == 0) continue;
      const Camera& camera = network_.cameras[j];
      c.intrinsics = &camera.intrinsics;
      c.cam_from_world = camera.cam_from_world;
      c.width = camera.width;
      c.height = camera.height;
      c.uv = std::span<const Eigen::Vector2d>(mv_uv_.data() + base, m);
      c.sigma_px = std::span<const Eigen::Vector2d>(mv_sigma_.data() + base, m);
      c.usable = true;
      ++usable;
    }
    if (usable >= 2 && multiview_.Match(mv_cameras_).ok()) {
      int slot = cell_points_;
      for (int t = 0; t < multiview_.targets(); ++t) {
        while (slot < points_ && live_[slot]) ++slot;
        if (slot == points_) break;
        const int64_t id = next_id_++;
        live_[slot] = 1;
        confirmed_[slot] = 0;
        ++live_slots_;
        last_seen_[slot] = frame_count_;
        known_[slot] = {id, multiview_.target_xyz(t)};
        seen_part_ok_[slot] = 0;
        rides_part_[slot] = 0;
        network_.points[slot].id = id;
        network_.points[slot].xyz = multiview_.target_xyz(t);
        for (int j = 0; j < n_cameras; ++j) {
          const int d = multiview_.detection(t, j);
          if (d < 0) continue;
          const int k = mv_index_[static_cast<size_t>(j) * mc + d];
          const Detection& det = input_[j].detections[k];
          Observation& obs = network_.observations[j * points_ + slot];
          obs.uv = det.uv;
          obs.sigma_px = det.sigma_px.cwiseMax(options_.min_sigma_px);
          active_[j * points_ + slot] = 1;
          obs_detection_[j * points_ + slot] = k;
          labels_[static_cast<size_t>(j) * max_d + k] = id;
        }
      }
    }
  }
  // A camera contributes when some target was matched in it.
  int cameras_used = CamerasUsed();
  const Clock::time_point t2 = Clock::now();

  // 3. The adjustment, warm from the previous frame set.
  for (int i = 0; i < points_; ++i) previous_xyz_[i] = network_.points[i].xyz;
  for (int j = 0; j < n_cameras; ++j) previous_pose_[j] = network_.cameras[j].cam_from_world;
  const double budget_us = options_.adjustment.time_budget_us;  // 0: none
  adjuster_.SetTimeBudget(budget_us);
  const Solution* solved = &adjuster_.Solve(&network_, active_);
  // The budget can end the solve before its first iteration (the thread
  // was preempted, the frame set came late): its residuals are those of
  // the prediction, so they are not judged, and nothing of the set is
  // measured (below).
  bool unsolved = solved->summary.iterations == 0;
  int misfits = options_.bump.enabled && !unsolved ? JudgeResiduals(*solved, true) : kResidualsFit;
  // What is left of the frame's solver budget, for the solves below.
  auto budget_left = [&] { return budget_us - Micros(t2, Clock::now()); };
  auto budget_rest = [&] { return budget_us > 0 ? std::max(budget_left(), 1.0) : 0.0; };
  // The set solved again from the state before the solve (with what is
  // left of the budget), its residuals judged.
  auto solve_again = [&] {
    RestoreStateBeforeSolve();
    adjuster_.SetTimeBudget(budget_rest());
    solved = &adjuster_.Solve(&network_, active_);
    JudgeResiduals(*solved, false);
  };
  if (misfits == kResidualsSuspect && !search_active_ && search_backoff_.Due(frame_count_)) {
    search_active_ = true;
    search_next_ = 0;
    search_all_ = residual_reference_;
    std::fill(search_level_.begin(), search_level_.end(), -1.0);
  }
  if (search_active_ && misfits != kResidualsSuspect && !unsolved) {
    search_active_ = false;  // fits again
  }
  if (search_active_ && !unsolved) {
    // A solve without each judged camera in turn, then the frame's own
    // solve again, within the budget: as many of them in this frame set as
    // can each have the time the first solve took, the rest in the next
    // sets (the misfit is still there then).
    misfits = 0;
    const double first_us = Micros(t2, Clock::now());
    bool solved_other = false;
    for (; search_next_ < n_cameras; ++search_next_) {
      const int c = search_next_;
      if (residual_median_[c] < 0) continue;
      const double share = budget_us > 0 ? budget_left() / 2 : 0;
      if (budget_us > 0 && share < first_us) break;
      adjuster_.SetTimeBudget(share);
      search_level_[c] = LeaveOneOutLevel(c);
      solved_other = true;
    }
    if (search_next_ == n_cameras) {
      search_active_ = false;
      const int misfit = DecideMisfit();
      if (misfit >= 0) {
        bumped_[misfit] = 1;
        misfits = 1;
        search_backoff_.Reset();
      } else {
        // Not one camera (the part, the light, every camera): not searched
        // again for a while.
        search_backoff_.Refuse(frame_count_);
      }
    }
    if (solved_other && misfits == 0) solve_again();  // this frame set's solve, again
  }
  if (misfits > 0) {
    // Cameras that do not fit: the set solved again without them, from the
    // state before the solve.
    for (int j = 0; j < n_cameras; ++j) {
      if (!camera_ok_[j] || !bumped_[j]) continue;
      f.flags |= output::kFrameCameraMissing;
      std::fill_n(active_.begin() + static_cast<ptrdiff_t>(j) * points_, points_, 0);
      std::fill_n(labels_.begin() + static_cast<ptrdiff_t>(j) * max_d, label_count_[j], kNoTarget);
    }
    cameras_used = CamerasUsed();
    solve_again();
  }
  // Rays that miss their targets (a label one view could not tell from
  // another): withdrawn, and the set solved again without them.
  int withdrawn = 0;
  if (options_.max_ray_residual_ratio > 0 && solved->summary.iterations > 0) {
    if (!options_.bump.enabled) JudgeResiduals(*solved, false);  // (the reference level)
    withdrawn = WithdrawGrossRays(*solved);
    if (withdrawn > 0) {
      cameras_used = CamerasUsed();
      solve_again();
    }
  }
  const Solution& s = *solved;
  unsolved = s.summary.iterations == 0;  // (a solve again, with what was left)
  for (int j = 0; j < n_cameras; ++j) {  // a bumped camera keeps its (lost) pose
    if (bumped_[j]) network_.cameras[j].cam_from_world = previous_pose_[j];
  }
  bool finite = true;
  for (const Point& p : network_.points) finite = finite && p.xyz.allFinite();
  for (const Camera& c : network_.cameras) {
    finite =
        finite && c.cam_from_world.rotation.allFinite() && c.cam_from_world.translation.allFinite();
  }
  const bool failed = !finite || s.summary.termination == Termination::kNumericalFailure;
  const Clock::time_point t3 = Clock::now();

  // 4. Output; the next frame's predictions.
  f.targets.resize(points_);  // within the reserved capacity
  solution_output_.Fill(network_, s, &f);
  f.solver.withdrawn_labels = static_cast<uint32_t>(withdrawn);
  if (withdrawn > 0) {
    // A target that lost a ray this way says so, as for a ray the solver
    // flags.
    for (const int o : gross_) f.targets[o % points_].flags |= output::kTargetOutlierRays;
  }
  if (!s.summary.converged) f.flags |= output::kFrameNotConverged;
  if (failed || cameras_used < 2 || unsolved) {
    // Nothing of this frame set is a measurement: keep the last state.
    if (failed || cameras_used < 2) f.flags |= output::kFrameDegenerate;
    RestoreStateBeforeSolve();
    for (output::TargetOutput& t : f.targets) {
      if (!(t.flags & output::kTargetMeasured)) continue;
      t.flags &= ~output::kTargetMeasured;
      t.flags |= output::kTargetIllConditioned;
      t.xyz.setZero();
      t.covariance.setZero();
      t.rms_px = 0;
    }
  }
  FitPart(f);
  for (int i = 0; i < points_; ++i) {
    if (!live_[i]) continue;
    const bool measured = (f.targets[i].flags & output::kTargetMeasured) != 0;
    const bool slot = i >= cell_points_;
    const bool on_part = !slot && !network_.points[i].is_control;
    const bool tracked_on_part = on_part || slot;  // a new target may ride it
    if (slot && !confirmed_[i] && last_seen_[i] < frame_count_ && !unsolved) {
      // Tentative: acquired in the last frame set; confirmed when measured
      // again now, else freed at once (a chance alignment of glints). Not
      // judged by a set that was not solved: it waits for the next.
      if (measured) {
        confirmed_[i] = 1;
      } else {
        last_seen_[i] = 0;
      }
    }
    if (measured) {
      const Eigen::Vector3d& xyz = network_.points[i].xyz;
      if (slot && part_ok_ && seen_part_ok_[i]) {
        // A new target rides the part when the part's motion since it was
        // last measured says where it is now better than standing still
        // does, by more than 3 of its sigma (else the last judgement
        // stands; at first, standing still).
        const double moved = (xyz - seen_xyz_[i]).norm();
        const double off = (xyz - part_from_ref_ * seen_in_part_[i]).norm();
        const double sigma = std::sqrt(f.targets[i].covariance.trace());
        if (std::abs(moved - off) > 3 * sigma) rides_part_[i] = off < moved ? 1 : 0;
      }
      known_[i].point_in_world = xyz;
      last_seen_[i] = frame_count_;
      if (tracked_on_part) {
        seen_xyz_[i] = xyz;
        seen_in_part_[i] = part_from_ref_.Inverse() * xyz;
        seen_part_ok_[i] = part_ok_ ? 1 : 0;
      }
    } else if (!network_.points[i].is_control) {
      // Not measured now: predict from where it was last measured (the
      // adjuster keeps a point it could not solve at its start value), on
      // the part as the part has moved since.
      if (part_ok_ && seen_part_ok_[i] && (on_part || rides_part_[i])) {
        known_[i].point_in_world = part_from_ref_ * seen_in_part_[i];
      } else if (part_ok_ && on_part && part_ref_state_[i] != kRefNone && last_seen_[i] == 0) {
        known_[i].point_in_world = part_from_ref_ * part_ref_[i];  // never measured
      }
      network_.points[i].xyz = known_[i].point_in_world;
    }
    if (slot && (last_seen_[i] == 0 || frame_count_ - last_seen_[i] >=
                                           static_cast<uint64_t>(options_.new_target_timeout))) {
      live_[i] = 0;  // freed; its id is retired
      --live_slots_;
      known_[i].id = kNoTarget;
      network_.points[i].id = kNoTarget;
    }
  }
  // The cell's targets, then the live new ones.
  int emitted = 0;
  for (int i = 0; i < points_; ++i) {
    if (live_[i] && confirmed_[i]) f.targets[emitted++] = f.targets[i];
  }
  f.targets.resize(emitted);
  for (int j = 0; j < n_cameras; ++j) {
    if (bumped_[j]) camera_ok_[j] = 0;
  }
  const Clock::time_point t4 = Clock::now();
  f.solver.latency.sync = sync_us;
  f.solver.latency.centroid = Micros(t0, t1);
  f.solver.latency.correspond = Micros(t1, t2);
  f.solver.latency.adjust = Micros(t2, t3);
  f.solver.latency.total = sync_us + Micros(t0, t4);
  return f;
}

void MeasurementPipeline::FitPart(const output::FrameOutput& f) noexcept {
  part_ok_ = false;
  size_t n = 0, measured = 0;
  double variance = 0;
  for (int i : part_points_) {
    const output::TargetOutput& t = f.targets[i];
    if (!(t.flags & output::kTargetMeasured)) continue;
    ++measured;
    if (part_ref_state_[i] != kRefSound) continue;
    fit_ref_[n] = part_ref_[i];
    fit_measured_[n++] = t.xyz;
    variance += t.covariance.trace();
  }
  HelmertOptions rigid;
  rigid.estimate_scale = false;
  Similarity3 s;
  const bool fitted =
      n >= 3 && TryFitHelmert({fit_ref_.data(), n}, {fit_measured_.data(), n}, {}, rigid, &s);
  if (fitted) {
    double sq = 0;
    for (size_t k = 0; k < n; ++k) sq += (s * fit_ref_[k] - fit_measured_[k]).squaredNorm();
    // Rigid: within 1 % of the part's size, or within 3 sigma of the
    // measurement (twice its variance against a measured reference).
    const double noise2 = 9.0 * (part_ref_measured_ ? 2.0 : 1.0) * variance;
    if (sq <= std::max(part_tolerance_ * part_tolerance_ * static_cast<double>(n), noise2)) {
      part_from_ref_ = {s.rotation, s.translation};
      part_ok_ = true;
      // Targets with no reference yet join it where they are measured.
      const Rigid3 ref_from_part = part_from_ref_.Inverse();
      for (int i : part_points_) {
        if (part_ref_state_[i] == kRefSound || !(f.targets[i].flags & output::kTargetMeasured)) {
          continue;
        }
        part_ref_[i] = ref_from_part * f.targets[i].xyz;
        part_ref_state_[i] = kRefSound;
      }
      return;
    }
  }
  // The references do not fit (the cell file's coordinates are rough, or
  // the part has changed): the part as measured now becomes them, when at
  // least 3 and half of its targets are measured. Poses of the part
  // relative to the old ones no longer apply.
  if (measured < 3 || 2 * measured < part_points_.size()) return;
  for (int i : part_points_) {
    const bool m = (f.targets[i].flags & output::kTargetMeasured) != 0;
    if (m) {
      part_ref_[i] = f.targets[i].xyz;
      part_ref_state_[i] = kRefSound;
    } else if (fitted && part_ref_state_[i] != kRefNone) {
      // Not measured now: where its old reference puts it, by the best
      // rigid fit of the old references onto the part as measured (as
      // rough as they were: it predicts the target, takes no part in a
      // fit, and gives way to the target's first measurement).
      part_ref_[i] = s * part_ref_[i];
      part_ref_state_[i] = kRefRough;
    } else {
      part_ref_state_[i] = kRefNone;
    }
  }
  part_ref_measured_ = true;
  part_from_ref_ = Rigid3{};
  std::fill(seen_part_ok_.begin(), seen_part_ok_.end(), 0);
  part_ok_ = true;
}

int MeasurementPipeline::CamerasUsed() const noexcept {
  int used = 0;
  for (int j = 0; j < cameras(); ++j) {
    const auto first = active_.begin() + static_cast<ptrdiff_t>(j) * points_;
    used += std::find(first, first + points_, 1) != first + points_ ? 1 : 0;
  }
  return used;
}

double MeasurementPipeline::CameraResidualMedian(const Solution& s, int j) noexcept {
  double* scratch = residual_scratch_.data();
  int n = 0;
  for (int i = 0; i < points_; ++i) {
    const int o = j * points_ + i;
    if (!active_[o] || !s.observations[o].used) continue;
    scratch[n++] =
        s.observations[o].residual_px.cwiseQuotient(network_.observations[o].sigma_px).norm();
  }
  return n >= options_.bump.min_projected ? Median(scratch, n) : -1;
}

double MeasurementPipeline::OthersReference(const double* medians, int j) noexcept {
  double* scratch = residual_scratch_.data();
  int k = 0;
  for (int q = 0; q < cameras(); ++q) {
    if (q != j && medians[q] >= 0) scratch[k++] = medians[q];
  }
  return k > 0 ? Median(scratch, k) : -1;
}

int MeasurementPipeline::JudgeResiduals(const Solution& s, bool take_out) noexcept {
  const int n_cameras = cameras();
  int judged = 0;
  for (int j = 0; j < n_cameras; ++j) {
    residual_median_[j] = camera_ok_[j] && !bumped_[j] ? CameraResidualMedian(s, j) : -1;
    judged += residual_median_[j] >= 0 ? 1 : 0;
  }
  residual_reference_ = std::max(OthersReference(residual_median_.data(), -1), 0.0);
  if (judged < 3 || !take_out) return kResidualsFit;
  const double ratio = options_.bump.max_residual_ratio;
  int out = 0;
  for (int j = 0; j < n_cameras; ++j) {
    if (residual_median_[j] < 0) continue;
    if (residual_median_[j] > ratio * std::max(OthersReference(residual_median_.data(), j), 1.0)) {
      bumped_[j] = 1;
      ++out;
    }
  }
  if (out > 0) return out;
  return residual_reference_ > ratio ? kResidualsSuspect : kResidualsFit;
}

double MeasurementPipeline::LeaveOneOutLevel(int c) noexcept {
  const int n_cameras = cameras();
  uint8_t* row = active_.data() + static_cast<ptrdiff_t>(c) * points_;
  std::copy_n(row, points_, active_saved_.data());
  std::fill_n(row, points_, 0);
  RestoreStateBeforeSolve();
  const Solution& t = adjuster_.Solve(&network_, active_);
  double level = std::numeric_limits<double>::infinity();
  if (t.summary.termination != Termination::kNumericalFailure) {
    for (int j = 0; j < n_cameras; ++j) {
      loo_median_[j] = j != c && residual_median_[j] >= 0 ? CameraResidualMedian(t, j) : -1;
    }
    const double others = OthersReference(loo_median_.data(), c);
    if (others >= 0) level = others;
  }
  std::copy_n(active_saved_.data(), points_, row);
  return level;
}

int MeasurementPipeline::DecideMisfit() const noexcept {
  int best = -1;
  double best_level = std::numeric_limits<double>::infinity();
  double second_level = best_level;
  for (int c = 0; c < cameras(); ++c) {
    const double level = search_level_[c];
    if (level < 0) continue;
    if (level < best_level) {
      second_level = best_level;
      best_level = level;
      best = c;
    } else if (level < second_level) {
      second_level = level;
    }
  }
  // One camera whose removal alone brings the others' residuals down by
  // the ratio, against the whole network and against any other removal.
  const double ratio = options_.bump.max_residual_ratio;
  if (best < 0 || !(best_level * ratio <= search_all_) || !(best_level * ratio <= second_level)) {
    return -1;
  }
  return best;
}

double MeasurementPipeline::CandidateResidualMedian(int j) noexcept {
  double* scratch = residual_scratch_.data();
  int n = 0;
  const std::span<const Detection> detections = input_[j].detections;
  for (const TargetMatch& m : matchers_[j].matches()) {
    if (!network_.points[known_point_[m.target]].is_control) continue;
    const Eigen::Vector2d sigma = detections[m.detection].sigma_px.cwiseMax(options_.min_sigma_px);
    scratch[n++] = m.distance_px / std::sqrt(0.5 * sigma.squaredNorm());
  }
  return n > 0 ? Median(scratch, n) : -1;
}

int MeasurementPipeline::WithdrawGrossRays(const Solution& s) noexcept {
  const int n_cameras = cameras();
  const double limit = options_.max_ray_residual_ratio * std::max(residual_reference_, 1.0);
  const int max_d = max_detections_;
  std::fill(gross_count_.begin(), gross_count_.end(), 0);
  std::fill(camera_rays_.begin(), camera_rays_.end(), 0);
  gross_.clear();
  // Per target its worst ray only: a wrong ray pulls the target, and with
  // it the residuals of its sound rays.
  for (int i = 0; i < points_; ++i) {
    double worst = limit;
    int worst_o = -1;
    for (int j = 0; j < n_cameras; ++j) {
      const int o = j * points_ + i;
      if (!camera_ok_[j] || bumped_[j] || !active_[o] || !s.observations[o].used) continue;
      ++camera_rays_[j];
      const double r =
          s.observations[o].residual_px.cwiseQuotient(network_.observations[o].sigma_px).norm();
      if (r > worst) {
        worst = r;
        worst_o = o;
      }
    }
    if (worst_o < 0) continue;
    gross_.push_back(worst_o);
    ++gross_count_[worst_o / points_];
  }
  int withdrawn = 0;  // gross_ keeps the withdrawn ones, in place
  for (const int o : gross_) {
    const int j = o / points_;
    // More than a slip of labelling: the camera's (judged above).
    if (gross_count_[j] > std::max(2, camera_rays_[j] / 50)) continue;
    active_[o] = 0;
    const int d = obs_detection_[o];
    if (d >= 0 && d < label_count_[j]) labels_[static_cast<size_t>(j) * max_d + d] = kNoTarget;
    gross_[withdrawn++] = o;
  }
  gross_.resize(withdrawn);
  withdrawn_labels_ += withdrawn;
  return withdrawn;
}

void MeasurementPipeline::RestoreStateBeforeSolve() noexcept {
  for (int i = 0; i < points_; ++i) network_.points[i].xyz = previous_xyz_[i];
  for (int j = 0; j < cameras(); ++j) network_.cameras[j].cam_from_world = previous_pose_[j];
}

}  // namespace sepadj
