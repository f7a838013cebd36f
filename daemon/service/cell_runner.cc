#include "daemon/service/cell_runner.h"

#include <sched.h>
#include <spdlog/spdlog.h>
#include <sys/resource.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <limits>

#include "core/common/thread_role.h"
#include "daemon/config/scene_from_cell.h"
#include "daemon/config/synthetic_cell.h"
#include "daemon/service/network_frame_pipeline.h"
#include "drivers/aravis/aravis_source.h"
#include "drivers/host_clock.h"
#include "drivers/libcamera/libcamera_source.h"
#include "drivers/player/player_source.h"
#include "drivers/synthetic/synthetic_source.h"

namespace sepadj::service {
namespace {

using Clock = std::chrono::steady_clock;
constexpr double kPi = 3.14159265358979323846;

int64_t SteadyNs() { return drivers::HostNowNs(); }

int64_t RealtimeNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

// Frames in flight between a camera thread and the pipeline thread.
constexpr int kRingFrames = 4;

Result<drivers::CameraSettings> AravisSettings(const config::DriverSettings& s) {
  drivers::CameraSettings c;
  if (s.pixel_format == "Mono8") c.pixel_format = drivers::CameraSettings::Format::kMono8;
  if (s.pixel_format == "Mono12") c.pixel_format = drivers::CameraSettings::Format::kMono12;
  if (s.pixel_format == "Mono16") c.pixel_format = drivers::CameraSettings::Format::kMono16;
  if (s.exposure_us > 0) c.exposure_us = s.exposure_us;
  if (s.gain_db > 0) c.gain_db = s.gain_db;
  if (s.frame_rate_hz > 0) c.frame_rate_hz = s.frame_rate_hz;
  if (s.trigger == "software") {
    c.trigger = drivers::TriggerMode::kSoftware;
  } else if (s.trigger.rfind("line", 0) == 0) {
    c.trigger = drivers::TriggerMode::kHardware;
    c.trigger_line = "Line" + s.trigger.substr(4);
  }
  if (s.packet_size > 0) c.packet_size_bytes = s.packet_size;
  if (s.packet_delay_ns > 0) c.packet_delay_ns = s.packet_delay_ns;
  return c;
}

// `synthetic`: the cell's synthetic cameras (SyntheticCameras), sharing
// one scene and start time; empty when the cell has none.
Result<CellSource> MakeSource(const config::CameraConfig& camera, const RunnerOptions& options,
                              std::vector<drivers::SyntheticOptions>* synthetic, size_t index) {
  CellSource spec;
  const config::DriverSettings& s = camera.settings;
  if (!options.replay_recording.empty() || camera.driver == config::Driver::kPlayer) {
    drivers::PlayerOptions p;
    const bool replay = !options.replay_recording.empty();
    p.directory = replay ? options.replay_recording : s.recording;
    p.camera = replay || s.recording_camera.empty() ? camera.id : s.recording_camera;
    p.pace = options.max_pace || (!replay && s.pace == "max")
                 ? drivers::PlayerOptions::Pace::kFast
                 : drivers::PlayerOptions::Pace::kRecorded;
    p.loop = !replay && s.loop;
    p.buffer_count = options.buffer_count;
    p.preload = options.preload;
    if (Status st = p.Validate(); !st.ok()) return Error{st.message()};
    spec.source = std::make_unique<drivers::PlayerSource>(p);
    spec.recorded_time = true;
    return spec;
  }
  switch (camera.driver) {
    case config::Driver::kAravis: {
      const std::string& address =
          !s.address.empty() ? s.address : (!s.serial.empty() ? s.serial : s.user_id);
      Result<std::unique_ptr<drivers::FrameSource>> src = drivers::CreateAravisSource(address);
      if (!src.ok()) return src.error();
      spec.source = std::move(src.value());
      Result<drivers::CameraSettings> settings = AravisSettings(s);
      if (!settings.ok()) return settings.error();
      spec.settings = *settings;
      spec.settings->buffer_count = options.buffer_count;
      return spec;
    }
    case config::Driver::kLibcamera: {
      Result<std::unique_ptr<drivers::FrameSource>> src =
          drivers::CreateLibcameraSource(!s.camera_id.empty() ? s.camera_id : s.model);
      if (!src.ok()) return src.error();
      spec.source = std::move(src.value());
      drivers::CameraSettings c;
      if (s.exposure_us > 0) c.exposure_us = s.exposure_us;
      if (s.gain_db > 0) c.gain_db = s.gain_db;
      if (s.frame_rate_hz > 0) c.frame_rate_hz = s.frame_rate_hz;
      c.buffer_count = options.buffer_count;
      spec.settings = c;
      return spec;
    }
    case config::Driver::kSynthetic: {
      drivers::SyntheticOptions so = std::move((*synthetic)[index]);
      so.buffer_count = options.buffer_count;
      Result<std::unique_ptr<drivers::FrameSource>> src =
          drivers::MakeSyntheticSource(std::move(so));
      if (!src.ok()) return src.error();
      spec.source = std::move(src.value());
      return spec;
    }
    case config::Driver::kPlayer:
      break;
  }
  return Error{"unknown driver"};
}

ImageView ViewOf(const drivers::Frame& f) {
  ImageView v;
  v.data = f.row(0);
  v.width = f.width;
  v.height = f.height;
  v.stride_bytes = f.stride_bytes;
  v.format =
      f.pixel_format == drivers::PixelFormat::kMono8 ? PixelFormat::kMono8 : PixelFormat::kMono16;
  v.bit_depth = f.pixel_format == drivers::PixelFormat::kMono8 ? 8 : f.significant_bits;
  return v;
}

// What differs between two calibrations of one camera ("" when none).
std::string CalibrationChange(const sepadj::Camera& a, const sepadj::Camera& b) {
  if (a.width != b.width || a.height != b.height) return "image size";
  if (a.intrinsics.model != b.intrinsics.model || a.intrinsics.values != b.intrinsics.values ||
      a.intrinsics.pixel_size_mm != b.intrinsics.pixel_size_mm ||
      a.adjust_intrinsics != b.adjust_intrinsics || a.intrinsics_group != b.intrinsics_group) {
    return "calibration";
  }
  if (a.cam_from_world.rotation != b.cam_from_world.rotation ||
      a.cam_from_world.translation != b.cam_from_world.translation) {
    return "starting pose";
  }
  return "";
}

}  // namespace

Result<std::vector<CellSource>> MakeCellSources(const config::CellConfig& cell,
                                                const RunnerOptions& options) {
  // Synthetic cameras render one scene with one clock.
  std::vector<drivers::SyntheticOptions> synthetic;
  bool any_synthetic = false;
  for (const config::CameraConfig& c : cell.cameras) {
    any_synthetic = any_synthetic || c.driver == config::Driver::kSynthetic;
  }
  if (any_synthetic && options.replay_recording.empty()) {
    Result<MovingScene> scene = config::SceneFromCell(cell);
    if (!scene.ok()) return Error{cell.source + ": " + scene.error().message};
    config::SyntheticCellOptions so;
    so.start_time_ns = SteadyNs() + 200'000'000;  // after the sources have started
    synthetic = config::SyntheticCameras(
        cell, std::make_shared<const MovingScene>(std::move(scene.value())), so);
  }
  std::vector<CellSource> sources;
  for (size_t index = 0; index < cell.cameras.size(); ++index) {
    const config::CameraConfig& c = cell.cameras[index];
    Result<CellSource> source = MakeSource(c, options, &synthetic, index);
    if (!source.ok()) return Error{"camera " + c.id + ": " + source.error().message};
    source->id = c.id;
    sources.push_back(std::move(source.value()));
  }
  return sources;
}

Status OpenCellSource(CellSource* cell_source, const sepadj::Camera& model) {
  drivers::FrameSource& src = *cell_source->source;
  const std::string& id = cell_source->id;
  if (Status s = src.Open(); !s.ok()) return Error{"camera " + id + ": " + s.message()};
  if (cell_source->settings) {
    Result<drivers::ConfigReport> report = src.Configure(*cell_source->settings);
    if (!report.ok()) return Error{"camera " + id + ": " + report.error().message};
    for (const std::string& line : report->adjusted) spdlog::warn("camera {}: {}", id, line);
  }
  const drivers::StreamDescription& d = src.description();
  if (d.width != model.width || d.height != model.height) {
    return Error{"camera " + id + ": the source delivers " + std::to_string(d.width) + "x" +
                 std::to_string(d.height) + " frames, the calibration is for " +
                 std::to_string(model.width) + "x" + std::to_string(model.height)};
  }
  return Status::Ok();
}

Result<PipelineOptions> PipelineOptionsFromCell(const config::CellConfig& cell) {
  PipelineOptions o;
  Result<AdjustmentOptions> adjustment = SolverOptions(cell.solver);
  if (!adjustment.ok()) return adjustment.error();
  o.adjustment = *adjustment;
  switch (cell.solver.datum) {
    case config::Datum::kControl:
      o.datum = PipelineDatum::kControl;
      break;
    case config::Datum::kFixedCameras:
      o.datum = PipelineDatum::kFixedCameras;
      break;
    case config::Datum::kFree:
      return Error{
          "solver.datum 'free' is not available for live measurement: each frame set's "
          "coordinates would float; use control or fixed_cameras"};
  }
  // detection: threshold is the least peak above the local background a
  // target must reach (the segmentation itself thresholds at 6 noise
  // sigmas: raising that to the contrast cuts blobs down to their cores,
  // whose shape measures are noisy and whose symmetry test then rejects
  // sound targets); diameters bound the blob area; min_circularity is the
  // fill of the blob's moment ellipse.
  const config::DetectionConfig& d = cell.detection;
  o.detector.min_contrast_dn = d.threshold;
  o.detector.min_area_px =
      std::max(1, static_cast<int>(std::floor(kPi / 4 * d.min_diameter_px * d.min_diameter_px)));
  o.detector.max_area_px =
      static_cast<int>(std::ceil(kPi / 4 * d.max_diameter_px * d.max_diameter_px));
  o.detector.min_fill = d.min_circularity;
  o.detector.max_detections = d.max_targets_per_camera;
  // correspondence: the gate, and targets not in the cell file (off by
  // default: the outputs then list the cell's targets only).
  o.match.gate_px = cell.correspondence.gate_px;
  o.max_new_targets = cell.correspondence.new_targets;
  o.new_target_timeout = cell.correspondence.new_target_timeout;
  o.max_ray_residual_ratio = cell.correspondence.max_ray_residual_ratio;
  if (Status s = o.Validate(); !s.ok()) return Error{s.message()};
  return o;
}

std::vector<CellTarget> TargetsFromCell(const config::CellConfig& cell) {
  std::vector<CellTarget> targets;
  for (const config::ControlTarget& c : cell.control) {
    targets.push_back({c.id, c.xyz, true, c.sigma, cell.control_diameter});
  }
  for (const config::PartTarget& t : cell.targets) {
    targets.push_back({t.id, t.xyz, false, Eigen::Vector3d::Zero(), cell.targets_diameter});
  }
  return targets;
}

struct CellRunner::Camera {
  std::string id;
  CellSource spec;
  SpscRing<drivers::Frame> to_pipeline{kRingFrames};
  std::unique_ptr<SpscRing<drivers::Frame>> returned;
  // Lossless, ring full: the camera thread sets wants_room and waits on
  // `taken`, which the pipeline thread releases when it takes a frame.
  std::atomic<bool> wants_room{false};
  std::counting_semaphore<> taken{0};
  std::thread thread;
  // Pipeline thread: the frames it holds, by slot.
  std::vector<drivers::Frame> held;
  std::vector<int64_t> arrival_ns;
  std::vector<int> free_slots;
  // Counters (any thread).
  std::atomic<bool> ok{false}, ended{false}, out_of_network{false};
  std::atomic<uint64_t> frames{0}, dropped{0}, errors{0};
  std::atomic<int64_t> last_frame_ns{0};
  std::atomic<uint64_t> reopened{0}, reopen_failures{0};
  std::atomic<uint64_t> out_of_network_sets{0};
  int64_t last_error_log_ns = 0;
  // The running settings (SIGHUP compares with them; config_mutex).
  mutable std::mutex config_mutex;
  config::CameraConfig config;
  // A re-open waiting for the camera thread (reopen_mutex, which the camera
  // thread only try_locks).
  std::mutex reopen_mutex;
  std::unique_ptr<CellRunner::Reopen> reopen;
  std::atomic<bool> reopen_pending{false};
};

struct CellRunner::Reopen {
  CellSource next;      // the new settings
  CellSource fallback;  // the running ones, should the new fail
  config::CameraConfig config;
};

Result<std::unique_ptr<CellRunner>> CellRunner::Create(const config::CellConfig& cell,
                                                       const RunnerOptions& options) {
  Result<PipelineOptions> pipeline_options = PipelineOptionsFromCell(cell);
  if (!pipeline_options.ok()) return pipeline_options.error();
  pipeline_options->threads = options.threads;
  std::unique_ptr<CellRunner> r(new CellRunner());
  r->options_ = options;
  std::vector<sepadj::Camera> cameras;
  for (const config::CameraConfig& c : cell.cameras) {
    cameras.push_back(c.camera);
    r->camera_ids_.push_back(c.id);
  }
  r->models_ = cameras;
  r->cell_ = cell;
  const std::vector<CellTarget> targets = TargetsFromCell(cell);
  // The cell's targets and the pipeline's new-target slots.
  r->targets_ = targets.size() + static_cast<size_t>(pipeline_options->max_new_targets);
  Result<std::unique_ptr<MeasurementPipeline>> pipeline =
      MeasurementPipeline::Create(cameras, targets, *pipeline_options);
  if (!pipeline.ok()) return Error{cell.source + ": " + pipeline.error().message};
  r->pipeline_ = std::move(pipeline.value());

  SyncOptions sync;
  sync.mode = cell.sync.mode == "timestamp" ? SyncMode::kTimestamp : SyncMode::kSequence;
  sync.tolerance_ns = static_cast<int64_t>(cell.sync.tolerance_us * 1e3);
  sync.max_wait_ns = static_cast<int64_t>(cell.sync.max_wait_ms * 1e6);
  sync.partial = cell.sync.incomplete == "partial";
  sync.min_cameras = std::min<int>(cell.sync.min_cameras, static_cast<int>(cell.cameras.size()));
  // A camera without a frame in two sets in a row: the next sets wait a
  // quarter of max_wait for it (its first frame back still joins its set).
  sync.absent_wait_ns = sync.max_wait_ns / 4;
  if (options.lossless) {
    // Replay: a set waits until each of its missing cameras has moved on
    // or ended, however long the pipeline takes (no wall-clock wait).
    sync.max_wait_ns = std::numeric_limits<int64_t>::max() / 4;
    sync.absent_after = 0;
  }
  Result<FrameSetSync> s = FrameSetSync::Create(sync, static_cast<int>(cell.cameras.size()));
  if (!s.ok()) return Error{cell.source + ": " + s.error().message};
  r->sync_.emplace(std::move(s.value()));
  r->set_ = r->sync_->MakeFrameSet();
  r->images_.resize(cell.cameras.size());
  r->slots_per_camera_ = kRingFrames + sync.max_pending + 2;
  // Lossless: a camera ahead of the others may hold at most max_pending
  // frames in the sync (one per pending set), so no set is ever evicted;
  // its ring then fills and its thread waits.
  r->max_held_ = options.lossless ? sync.max_pending : r->slots_per_camera_;

  // Every frame the pipeline side may hold (ring, sync, the set being
  // processed) plus the one being filled: the source's pool never runs dry.
  r->source_options_ = options;
  r->source_options_.buffer_count = r->slots_per_camera_ + 2;
  Result<std::vector<CellSource>> sources = MakeCellSources(cell, r->source_options_);
  if (!sources.ok()) return sources.error();
  for (CellSource& source : *sources) {
    auto cam = std::make_unique<Camera>();
    cam->id = source.id;
    cam->config = cell.cameras[r->cameras_.size()];
    cam->spec = std::move(source);
    cam->returned = std::make_unique<SpscRing<drivers::Frame>>(r->slots_per_camera_);
    cam->held.resize(r->slots_per_camera_);
    cam->arrival_ns.assign(r->slots_per_camera_, 0);
    for (int k = r->slots_per_camera_ - 1; k >= 0; --k) cam->free_slots.push_back(k);
    r->cameras_.push_back(std::move(cam));
  }
  return r;
}

CellRunner::~CellRunner() { Stop(); }

Status CellRunner::Start(FrameCallback on_frame) {
  on_frame_ = std::move(on_frame);
  for (size_t j = 0; j < cameras_.size(); ++j) {
    if (Status s = OpenCellSource(&cameras_[j]->spec, models_[j]); !s.ok()) return s;
  }
  for (auto& cam : cameras_) {
    if (Status s = cam->spec.source->Start(); !s.ok()) {
      return Error{"camera " + cam->id + ": " + s.message()};
    }
    cam->last_frame_ns.store(SteadyNs());
  }
  started_ = true;
  for (size_t j = 0; j < cameras_.size(); ++j) {
    cameras_[j]->thread = std::thread([this, j] { CameraLoop(static_cast<int>(j)); });
  }
  pipeline_thread_ = std::thread([this] { PipelineLoop(); });
  return Status::Ok();
}

void CellRunner::Stop() {
  stop_pipeline_.store(true);
  if (pipeline_thread_.joinable()) pipeline_thread_.join();
  stop_cameras_.store(true);
  for (auto& cam : cameras_) {
    if (cam->thread.joinable()) cam->thread.join();
  }
  if (!started_) {
    for (auto& cam : cameras_) cam->spec.source->Close();
    return;
  }
  for (auto& cam : cameras_) cam->spec.source->Close();
  started_ = false;
}

std::vector<CameraCounters> CellRunner::Counters() const {
  std::vector<CameraCounters> out;
  for (const auto& cam : cameras_) {
    CameraCounters c;
    c.ok = cam->ok.load();
    c.ended = cam->ended.load();
    c.frames = cam->frames.load();
    c.dropped = cam->dropped.load();
    c.errors = cam->errors.load();
    c.reopened = cam->reopened.load();
    c.reopen_failures = cam->reopen_failures.load();
    c.out_of_network = cam->out_of_network.load(std::memory_order_relaxed);
    c.out_of_network_sets = cam->out_of_network_sets.load(std::memory_order_relaxed);
    out.push_back(c);
  }
  return out;
}

SyncStats CellRunner::sync_stats() const {
  std::lock_guard<std::mutex> lock(mailbox_mutex_);
  return sync_stats_;
}

Status CellRunner::SetSolver(const config::SolverConfig& solver) {
  Result<AdjustmentOptions> options = SolverOptions(solver);
  if (!options.ok()) return Status(options.error());
  if (Status s = options->Validate(); !s.ok()) return s;
  std::lock_guard<std::mutex> lock(mailbox_mutex_);
  pending_solver_ = *options;
  return Status::Ok();
}

Status CellRunner::SetDetection(const config::CellConfig& cell) {
  Result<PipelineOptions> options = PipelineOptionsFromCell(cell);
  if (!options.ok()) return Status(options.error());
  Result<std::vector<CentroidDetector>> detectors =
      MeasurementPipeline::MakeDetectors(options->detector, models_);
  if (!detectors.ok()) return Status(detectors.error());
  std::vector<CentroidDetector> old;
  {
    std::lock_guard<std::mutex> lock(mailbox_mutex_);
    old = std::move(pending_detectors_);  // the ones swapped out last time
    pending_detectors_ = std::move(detectors.value());
    pending_detector_options_ = options->detector;
    detectors_pending_ = true;
  }
  return Status::Ok();  // `old` is freed here, off the frame path
}

Result<std::vector<int>> CellRunner::ChangedCameras(const config::CellConfig& cell) const {
  std::vector<int> changed;
  std::string problems;
  if (cell.cameras.size() != cameras_.size()) {
    return Error{cell.source + ": the cell has " + std::to_string(cell.cameras.size()) +
                 " cameras, the running one " + std::to_string(cameras_.size()) +
                 ": adding or removing cameras needs a restart of the service"};
  }
  for (size_t j = 0; j < cameras_.size(); ++j) {
    const config::CameraConfig& next = cell.cameras[j];
    if (next.id != camera_ids_[j]) {
      problems += "\n  cameras[" + std::to_string(j) + "]: camera " + next.id + " where " +
                  camera_ids_[j] + " runs: renaming or reordering cameras needs a restart";
      continue;
    }
    const std::string change = CalibrationChange(next.camera, models_[j]);
    if (!change.empty()) {
      problems += "\n  camera " + next.id + ": its " + change +
                  " changed: the measurement network is built on it, restart the service "
                  "to apply it";
      continue;
    }
    std::lock_guard<std::mutex> lock(cameras_[j]->config_mutex);
    const config::CameraConfig& running = cameras_[j]->config;
    if (next.driver != running.driver || !(next.settings == running.settings)) {
      changed.push_back(static_cast<int>(j));
    }
  }
  if (!problems.empty()) return Error{cell.source + ":" + problems};
  if (!options_.replay_recording.empty()) changed.clear();  // every camera plays the recording
  return changed;
}

Status CellRunner::ReopenCameras(const config::CellConfig& cell, const std::vector<int>& cameras) {
  if (cameras.empty()) return Status::Ok();
  Result<std::vector<CellSource>> next = MakeCellSources(cell, source_options_);
  if (!next.ok()) return Status(next.error());
  config::CellConfig running = cell_;
  for (size_t j = 0; j < cameras_.size(); ++j) {
    std::lock_guard<std::mutex> lock(cameras_[j]->config_mutex);
    running.cameras[j] = cameras_[j]->config;
  }
  Result<std::vector<CellSource>> fallback = MakeCellSources(running, source_options_);
  if (!fallback.ok()) return Status(fallback.error());
  for (int j : cameras) {
    auto job = std::make_unique<Reopen>();
    job->next = std::move((*next)[j]);
    job->fallback = std::move((*fallback)[j]);
    job->config = cell.cameras[j];
    Camera& cam = *cameras_[j];
    std::lock_guard<std::mutex> lock(cam.reopen_mutex);
    cam.reopen = std::move(job);  // a re-open not yet taken is superseded
    cam.reopen_pending.store(true);
  }
  return Status::Ok();
}

bool CellRunner::ReplaceSource(Camera& cam, int j, CellSource next, bool fallback) {
  cam.spec.source->Close();
  cam.spec = std::move(next);
  cam.ended.store(false);
  cam.last_frame_ns.store(SteadyNs());
  Status s = OpenCellSource(&cam.spec, models_[j]);
  if (s.ok()) s = cam.spec.source->Start();
  if (!s.ok()) {
    cam.spec.source->Close();
    spdlog::error("camera {}: {}{}", cam.id,
                  fallback ? "cannot re-open with the running settings: "
                           : "the new settings failed, back to the running ones: ",
                  s.message());
    return false;
  }
  spdlog::info("camera {}: re-opened{}", cam.id,
               fallback ? " with the running settings" : " with the new settings");
  return true;
}

void CellRunner::CameraLoop(int j) noexcept {
  Camera& cam = *cameras_[j];
  EnterThreadRole(ThreadRole::kCamera, cam.id.c_str());
  if (options_.lossless && cam.spec.recorded_time) {
    // Replay: the recording is read (and CRC-checked) as fast as the
    // pipeline takes it; this thread yields the cores to the measurement
    // path (pipeline, output), whose latency a replay reports. Raising
    // one's own niceness needs no privilege.
    (void)::setpriority(PRIO_PROCESS, static_cast<id_t>(::gettid()), 10);
  }
  const int64_t timeout_ns = static_cast<int64_t>(options_.camera_timeout_s * 1e9);
  drivers::Frame back;
  // Frames in the pipeline's hands (pushed, not yet back): a source is
  // closed only when none is out, its pool owns their buffers.
  uint64_t outstanding = 0;
  auto release_returned = [&] {
    while (cam.returned->Pop(&back)) {
      back.Release();
      --outstanding;
    }
  };
  // Re-open (SIGHUP): off the frame path, so this may allocate and log.
  bool streaming = true;
  std::optional<CellSource> retry;  // running settings, when re-opening them failed
  int64_t next_retry_ns = 0;
  // In a second, a new source with the running settings.
  auto schedule_retry = [&] {
    next_retry_ns = SteadyNs() + 1'000'000'000;
    retry.reset();
    config::CellConfig one = cell_;
    {
      std::lock_guard<std::mutex> lock(cam.config_mutex);
      one.cameras = {cam.config};
    }
    Result<std::vector<CellSource>> s = MakeCellSources(one, source_options_);
    if (s.ok()) {
      retry.emplace(std::move(s->front()));
    } else {
      spdlog::error("camera {}: {}", cam.id, s.error().message);
    }
  };
  auto reopen = [&](std::unique_ptr<Reopen> job) {
    cam.ok.store(false);
    (void)cam.spec.source->Stop();
    const int64_t give_up = SteadyNs() + 5'000'000'000;
    while (outstanding > 0 && !stop_cameras_.load() && SteadyNs() < give_up) {
      release_returned();
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
    if (outstanding > 0) {
      spdlog::error("camera {}: re-open abandoned: {} frames still in the pipeline", cam.id,
                    outstanding);
      cam.reopen_failures.fetch_add(1);
      streaming = cam.spec.source->Start().ok();
      return;
    }
    if (ReplaceSource(cam, j, std::move(job->next), false)) {
      std::lock_guard<std::mutex> lock(cam.config_mutex);
      cam.config = job->config;
      cam.reopened.fetch_add(1);
      streaming = true;
      return;
    }
    cam.reopen_failures.fetch_add(1);
    streaming = ReplaceSource(cam, j, std::move(job->fallback), true);
    if (!streaming) schedule_retry();
  };
  while (!stop_cameras_.load(std::memory_order_relaxed)) {
    release_returned();
    if (cam.reopen_pending.load(std::memory_order_relaxed)) {
      std::unique_ptr<Reopen> job;
      if (std::unique_lock<std::mutex> lock(cam.reopen_mutex, std::try_to_lock); lock.owns_lock()) {
        job = std::move(cam.reopen);
        cam.reopen_pending.store(false);
      }
      if (job) {
        reopen(std::move(job));
        continue;
      }
    }
    if (!streaming) {
      if (SteadyNs() >= next_retry_ns) {
        if (retry) streaming = ReplaceSource(cam, j, std::move(*retry), true);
        retry.reset();
        if (!streaming) schedule_retry();
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
      continue;
    }
    if (cam.ended.load(std::memory_order_relaxed)) {
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
      continue;
    }
    // The source may be replaced (re-open): never held by reference.
    drivers::FrameResult r =
        cam.spec.source->Next(drivers::DeadlineIn(std::chrono::milliseconds(50)));
    const int64_t now = SteadyNs();
    if (r.ok()) {
      drivers::Frame frame = r.take();
      cam.frames.fetch_add(1, std::memory_order_relaxed);
      cam.last_frame_ns.store(now, std::memory_order_relaxed);
      cam.ok.store(true, std::memory_order_relaxed);
      for (bool armed = false;;) {
        if (cam.to_pipeline.Push(std::move(frame))) {
          ++outstanding;
          arrived_.release();
          break;
        }
        if (!options_.lossless || stop_cameras_.load(std::memory_order_relaxed)) {
          cam.dropped.fetch_add(1, std::memory_order_relaxed);
          break;  // `frame` is released here
        }
        release_returned();
        if (!armed) {  // ask to be woken, then one more try before waiting
          cam.wants_room.store(true);
          armed = true;
          continue;
        }
        (void)cam.taken.try_acquire_for(std::chrono::milliseconds(1));
        armed = false;
      }
      continue;
    }
    switch (r.kind()) {
      case drivers::SourceErrorKind::kTimeout:
        if (now - cam.last_frame_ns.load(std::memory_order_relaxed) > timeout_ns) {
          cam.ok.store(false, std::memory_order_relaxed);
        }
        break;
      case drivers::SourceErrorKind::kEndOfStream:
        cam.ok.store(false, std::memory_order_relaxed);
        cam.ended.store(true);
        break;
      default:
        cam.errors.fetch_add(1, std::memory_order_relaxed);
        if (r.kind() == drivers::SourceErrorKind::kDeviceLost) {
          cam.ok.store(false, std::memory_order_relaxed);
        }
        if (now - cam.last_error_log_ns > 1'000'000'000) {  // rate-limited
          cam.last_error_log_ns = now;
          spdlog::warn("camera {}: {}: {}", cam.id, drivers::SourceErrorKindName(r.kind()),
                       r.message());
        }
        if (r.kind() != drivers::SourceErrorKind::kCorruptFrame &&
            r.kind() != drivers::SourceErrorKind::kDeviceLost) {
          std::this_thread::sleep_for(std::chrono::milliseconds(50));
        }
        break;
    }
  }
  release_returned();
  // The pipeline thread has ended (Stop joins it first): frames it never
  // took are released here, before the source (and its pool) is closed.
  while (cam.to_pipeline.Pop(&back)) back.Release();
}

void CellRunner::ReturnFrame(int handle) noexcept {
  const int j = handle / slots_per_camera_, slot = handle % slots_per_camera_;
  Camera& cam = *cameras_[j];
  // The return ring holds every slot: this cannot fail.
  cam.returned->Push(std::move(cam.held[slot]));
  cam.free_slots.push_back(slot);
}

void CellRunner::ProcessSet(const FrameSet& set, int64_t now_ns) noexcept {
  int64_t first_arrival = now_ns;
  bool recorded_time = false;
  for (size_t j = 0; j < cameras_.size(); ++j) {
    const int h = set.handle[j];
    CameraImage& image = images_[j];
    image = CameraImage{};
    if (h < 0) continue;
    Camera& cam = *cameras_[j];
    const int slot = h % slots_per_camera_;
    const drivers::Frame& f = cam.held[slot];
    first_arrival = std::min(first_arrival, cam.arrival_ns[slot]);
    recorded_time = recorded_time || cam.spec.recorded_time;
    if (f.flags & drivers::kFrameIncomplete) continue;  // content unreliable: absent
    image.present = true;
    image.view = ViewOf(f);
    image.timestamp_ns = f.timestamp_ns;
  }
  // Capture time on CLOCK_REALTIME: live host timestamps are mapped;
  // recorded ones are the recording host's clock and stay as recorded.
  const int64_t capture =
      recorded_time ? set.timestamp_ns : RealtimeNs() - (SteadyNs() - set.timestamp_ns);
  const float sync_us = static_cast<float>((now_ns - first_arrival) / 1e3);
  const output::FrameOutput& out = pipeline_->Process(images_, set.sequence, capture, sync_us);
  for (size_t j = 0; j < cameras_.size(); ++j) {
    const bool out = pipeline_->camera_bumped(static_cast<int>(j));
    cameras_[j]->out_of_network.store(out, std::memory_order_relaxed);
    if (out) cameras_[j]->out_of_network_sets.fetch_add(1, std::memory_order_relaxed);
  }
  if (on_frame_) on_frame_(out);
  // The output thread, just woken by the hand-over, runs before this
  // thread starts the next set (when the cores are busy, as in a replay at
  // full speed, it would otherwise wait for a time slice: p99 from the set
  // to the DDS sample 4.4-5.5 ms -> 3.0 ms at normal priority here; under
  // the real-time roles it pre-empts anyway). One system call per set.
  sched_yield();
  frame_sets_.fetch_add(1, std::memory_order_relaxed);
  last_frame_set_ns_.store(SteadyNs(), std::memory_order_relaxed);
  for (size_t j = 0; j < cameras_.size(); ++j) {
    if (set.handle[j] >= 0) ReturnFrame(set.handle[j]);
  }
}

void CellRunner::PipelineLoop() noexcept {
  EnterThreadRole(ThreadRole::kPipeline, "pipeline");
  FrameSetSync& sync = *sync_;
  drivers::Frame frame;
  auto return_discarded = [&] {
    for (int h : sync.discarded()) ReturnFrame(h);
    sync.ClearDiscarded();
  };
  while (!stop_pipeline_.load(std::memory_order_relaxed)) {
    if (std::unique_lock<std::mutex> lock(mailbox_mutex_, std::try_to_lock); lock.owns_lock()) {
      if (pending_solver_) {
        if (Status s = pipeline_->SetAdjustmentOptions(*pending_solver_); !s.ok()) {
          spdlog::error("solver settings refused: {}", s.message());
        }
        pending_solver_.reset();
      }
      if (detectors_pending_) {
        // Swapped, not freed: the old detectors go back to the mailbox.
        pipeline_->SwapDetectors(&pending_detectors_, &pending_detector_options_);
        detectors_pending_ = false;
      }
      sync_stats_ = sync.stats();
    }
    // Read the end flags before draining: a camera sets its flag after its
    // last frame is in the ring.
    bool all_ended = true;
    for (const auto& cam : cameras_) all_ended = all_ended && cam->ended.load();
    bool got = false;
    while (arrived_.try_acquire()) {  // the frames below are all looked at
    }
    int64_t now = SteadyNs();
    for (size_t j = 0; j < cameras_.size(); ++j) {
      Camera& cam = *cameras_[j];
      while (static_cast<int>(cam.free_slots.size()) > slots_per_camera_ - max_held_ &&
             cam.to_pipeline.Pop(&frame)) {
        got = true;
        const int slot = cam.free_slots.back();
        cam.free_slots.pop_back();
        const SyncFrame sf{static_cast<int>(j), frame.sequence, frame.timestamp_ns,
                           static_cast<int>(j) * slots_per_camera_ + slot};
        cam.held[slot] = std::move(frame);
        cam.arrival_ns[slot] = now;
        (void)sync.Add(sf, now);
        return_discarded();
        if (cam.wants_room.load(std::memory_order_relaxed) && cam.wants_room.exchange(false)) {
          cam.taken.release();
        }
      }
    }
    now = SteadyNs();
    while (sync.Pop(now, &set_)) {
      ProcessSet(set_, now);
      return_discarded();
      now = SteadyNs();
    }
    return_discarded();
    if (all_ended) {
      bool empty = true;
      for (const auto& cam : cameras_) empty = empty && cam->to_pipeline.Empty();
      if (empty) {
        while (sync.Flush(&set_)) ProcessSet(set_, SteadyNs());
        return_discarded();
        std::lock_guard<std::mutex> lock(mailbox_mutex_);
        sync_stats_ = sync.stats();
        finished_.store(true);
        break;
      }
    }
    if (!got) {
      // Nothing came: wait for a camera's next frame (or 1 ms: the sync's
      // timeouts, the mailbox, Stop), unless one came since the rings were
      // looked at.
      bool can_take = false;
      for (const auto& cam : cameras_) {
        can_take =
            can_take || (static_cast<int>(cam->free_slots.size()) > slots_per_camera_ - max_held_ &&
                         !cam->to_pipeline.Empty());
      }
      if (!can_take) (void)arrived_.try_acquire_for(std::chrono::milliseconds(1));
    }
  }
  // Every frame still held goes back to its camera thread.
  while (sync.Flush(&set_)) {
    for (size_t j = 0; j < cameras_.size(); ++j) {
      if (set_.handle[j] >= 0) ReturnFrame(set_.handle[j]);
    }
  }
  return_discarded();
}

}  // namespace sepadj::service
