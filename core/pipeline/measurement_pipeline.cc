#include "core/pipeline/measurement_pipeline.h"

#include <algorithm>
#include <chrono>
#include <set>
#include <string>

#include "core/camera/camera_model.h"

namespace sepadj {
namespace {

using Clock = std::chrono::steady_clock;

float Micros(Clock::time_point a, Clock::time_point b) {
  return static_cast<float>(std::chrono::duration<double, std::micro>(b - a).count());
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
  p->points_ = static_cast<int>(net.points.size());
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
  return p;
}

MeasurementPipeline::~MeasurementPipeline() {
  stop_.store(true);
  for (size_t w = 0; w < workers_.size(); ++w) work_->release();
  for (std::thread& t : workers_) t.join();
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
  if (options_.windowed) {
    Predict(j);
    detect_status_[j] = detectors_[j].Track(
        image.view, std::span<const Prediction>(predictions_[j].data(), prediction_count_[j]));
  } else {
    detect_status_[j] = detectors_[j].Detect(image.view);
  }
  camera_ok_[j] = detect_status_[j].ok() ? 1 : 0;
}

void MeasurementPipeline::WorkerLoop(int /*worker*/) noexcept {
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

  // 2. Correspondence: the targets where they were last measured.
  std::fill(active_.begin(), active_.end(), 0);
  int cameras_used = 0;
  for (int j = 0; j < n_cameras; ++j) {
    if (!camera_ok_[j]) {
      f.flags |= output::kFrameCameraMissing;
      continue;
    }
    const Camera& camera = network_.cameras[j];
    const std::span<const Detection> detections = detectors_[j].detections();
    const int n = static_cast<int>(std::min(detections.size(), uv_.size()));
    for (int k = 0; k < n; ++k) uv_[k] = detections[k].uv;
    const Status matched =
        matchers_[j].Match(camera.intrinsics, camera.cam_from_world, camera.width, camera.height,
                           known_, std::span<const Eigen::Vector2d>(uv_.data(), n));
    if (!matched.ok()) {
      camera_ok_[j] = 0;
      f.flags |= output::kFrameCameraMissing;
      continue;
    }
    // A camera contributes when some target was matched in it.
    cameras_used += matchers_[j].matches().empty() ? 0 : 1;
    for (const TargetMatch& m : matchers_[j].matches()) {
      const int o = j * points_ + m.target;
      const Detection& d = detections[m.detection];
      Observation& obs = network_.observations[o];
      obs.uv = d.uv;
      obs.sigma_px = d.sigma_px.cwiseMax(options_.min_sigma_px);
      active_[o] = 1;
    }
  }
  const Clock::time_point t2 = Clock::now();

  // 3. The adjustment, warm from the previous frame set.
  for (int i = 0; i < points_; ++i) previous_xyz_[i] = network_.points[i].xyz;
  for (int j = 0; j < n_cameras; ++j) previous_pose_[j] = network_.cameras[j].cam_from_world;
  const Solution& s = adjuster_.Solve(&network_, active_);
  bool finite = true;
  for (const Point& p : network_.points) finite = finite && p.xyz.allFinite();
  for (const Camera& c : network_.cameras) {
    finite =
        finite && c.cam_from_world.rotation.allFinite() && c.cam_from_world.translation.allFinite();
  }
  const bool failed = !finite || s.summary.termination == Termination::kNumericalFailure;
  const Clock::time_point t3 = Clock::now();

  // 4. Output; the next frame's predictions.
  solution_output_.Fill(network_, s, &f);
  if (!s.summary.converged) f.flags |= output::kFrameNotConverged;
  if (failed || cameras_used < 2) {
    // Nothing of this frame set is a measurement: keep the last state.
    f.flags |= output::kFrameDegenerate;
    for (int i = 0; i < points_; ++i) network_.points[i].xyz = previous_xyz_[i];
    for (int j = 0; j < n_cameras; ++j) network_.cameras[j].cam_from_world = previous_pose_[j];
    for (output::TargetOutput& t : f.targets) {
      if (!(t.flags & output::kTargetMeasured)) continue;
      t.flags &= ~output::kTargetMeasured;
      t.flags |= output::kTargetIllConditioned;
      t.xyz.setZero();
      t.covariance.setZero();
      t.rms_px = 0;
    }
  }
  for (int i = 0; i < points_; ++i) {
    if (f.targets[i].flags & output::kTargetMeasured) {
      known_[i].point_in_world = network_.points[i].xyz;
    } else if (!network_.points[i].is_control) {
      // Not measured now: predict from where it was last measured (the
      // adjuster keeps a point it could not solve at its start value).
      network_.points[i].xyz = known_[i].point_in_world;
    }
  }
  const Clock::time_point t4 = Clock::now();
  f.solver.latency.sync = sync_us;
  f.solver.latency.centroid = Micros(t0, t1);
  f.solver.latency.correspond = Micros(t1, t2);
  f.solver.latency.adjust = Micros(t2, t3);
  f.solver.latency.total = sync_us + Micros(t0, t4);
  return f;
}

}  // namespace sepadj
