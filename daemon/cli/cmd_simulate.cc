// sepadj simulate: writes a simulated network (start values, noisy
// observations) and, optionally, its truth (core/sim/network_sim.h); or,
// with --config and --recording, renders every camera of a cell through
// the synthetic source into a recording with its ground truth.
//
//   sepadj simulate [options] -o NET.json [--truth TRUTH.json]
//   sepadj simulate --config CELL.yaml --recording DIR --frames N [--rate HZ]
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "core/network/network_io.h"
#include "core/network/validate.h"
#include "core/sim/network_sim.h"
#include "daemon/cli/commands.h"
#include "daemon/config/cell_config.h"
#include "daemon/config/scene_from_cell.h"
#include "daemon/config/synthetic_cell.h"
#include "drivers/player/ground_truth.h"
#include "drivers/player/recorder.h"

namespace sepadj::cli {
namespace {

struct SimulateArgs {
  SimOptions options;
  std::string output_path;
  std::string truth_path;
  std::string layout = "convergent";
  std::string model = "opencv";
  std::string datum = "free";
  std::string start = "exact";
  bool no_distortion = false;
  // Explicit start errors override the preset.
  CLI::Option* point_error = nullptr;
  CLI::Option* position_error = nullptr;
  CLI::Option* angle_error = nullptr;
  double point_error_value = 0, position_error_value = 0, angle_error_value = 0;
  // Recording mode.
  std::string config_path;
  std::string recording_dir;
  int64_t frames = 0;
  double rate_hz = 0;
};

int RunSimulateRecording(const SimulateArgs& args) {
  if (args.frames <= 0) {
    std::fprintf(stderr, "sepadj simulate: --frames: give the number of frames per camera (> 0)\n");
    return 2;
  }
  if (args.rate_hz < 0) {
    std::fprintf(stderr, "sepadj simulate: --rate: must be > 0 Hz\n");
    return 2;
  }
  Result<config::CellConfig> cell = config::LoadCellConfig(args.config_path);
  if (!cell.ok()) {
    std::fprintf(stderr, "%s\n", cell.error().message.c_str());
    return 2;
  }
  Result<MovingScene> scene = config::SceneFromCell(*cell);
  if (!scene.ok()) {
    std::fprintf(stderr, "sepadj simulate: %s\n", scene.error().message.c_str());
    return 2;
  }
  auto shared_scene = std::make_shared<const MovingScene>(std::move(*scene));
  config::SyntheticCellOptions cell_options;
  cell_options.frame_rate_hz = args.rate_hz > 0 ? args.rate_hz
                               : cell->cameras[0].settings.frame_rate_hz > 0
                                   ? cell->cameras[0].settings.frame_rate_hz
                                   : 30.0;
  cell_options.real_time = false;
  cell_options.frames = args.frames;
  cell_options.start_time_ns = drivers::HostNowNs();
  std::vector<std::unique_ptr<drivers::FrameSource>> sources;
  for (drivers::SyntheticOptions& o : config::SyntheticCameras(*cell, shared_scene, cell_options)) {
    Result<std::unique_ptr<drivers::FrameSource>> source =
        drivers::MakeSyntheticSource(std::move(o));
    if (!source.ok()) {
      std::fprintf(stderr, "sepadj simulate: %s\n", source.error().message.c_str());
      return 2;
    }
    if (Status st = (*source)->Open(); !st.ok()) {
      std::fprintf(stderr, "sepadj simulate: %s\n", st.message().c_str());
      return 2;
    }
    sources.push_back(std::move(*source));
  }
  const drivers::GroundTruth truth = drivers::GroundTruthOfScene(
      *shared_scene, cell_options.frame_rate_hz, static_cast<uint64_t>(args.frames));
  drivers::Recorder::Options recorder_options;
  recorder_options.calibration = NetworkToJson(config::CalibrationSnapshot(*cell));
  recorder_options.ground_truth = drivers::GroundTruthToJson(truth);
  auto recorder = drivers::Recorder::Create(args.recording_dir, std::move(recorder_options));
  if (!recorder.ok()) {
    std::fprintf(stderr, "sepadj simulate: %s\n", recorder.error().message.c_str());
    return 2;
  }
  std::vector<drivers::FrameSource*> raw;
  for (std::size_t i = 0; i < sources.size(); ++i) {
    auto added =
        (*recorder)->AddCamera(cell->cameras[i].id, sources[i]->spec(), sources[i]->description());
    if (!added.ok()) {
      std::fprintf(stderr, "sepadj simulate: %s\n", added.error().message.c_str());
      return 2;
    }
    if (Status st = sources[i]->Start(); !st.ok()) {
      std::fprintf(stderr, "sepadj simulate: %s\n", st.message().c_str());
      return 2;
    }
    raw.push_back(sources[i].get());
  }
  const bool terminal = ::isatty(STDERR_FILENO) != 0;
  const auto started = drivers::HostClock::now();
  drivers::RecordOptions options;
  options.frames_per_camera = static_cast<uint64_t>(args.frames);
  options.on_event = [terminal](const std::string& event) {
    std::fprintf(stderr, "%ssepadj simulate: %s\n", terminal ? "\r\033[K" : "", event.c_str());
  };
  if (terminal) {
    options.on_progress = [&](const drivers::RecordProgress& p) {
      uint64_t done = 0;
      for (uint64_t f : p.frames) done += f;
      std::fprintf(stderr, "\r\033[Krendering %llu/%llu frames",
                   static_cast<unsigned long long>(done),
                   static_cast<unsigned long long>(args.frames) * p.frames.size());
      std::fflush(stderr);
    };
  }
  Status recorded = drivers::RecordSources(raw, **recorder, options);
  if (terminal) std::fprintf(stderr, "\n");
  std::vector<drivers::SourceStats> stats;
  for (auto& source : sources) {
    stats.push_back(source->stats());
    source->Close();
  }
  if (!recorded.ok()) {
    std::fprintf(stderr, "sepadj simulate: %s\n", recorded.message().c_str());
    return 1;
  }
  if (Status st = (*recorder)->Finish(stats); !st.ok()) {
    std::fprintf(stderr, "sepadj simulate: %s\n", st.message().c_str());
    return 1;
  }
  const double seconds = std::chrono::duration<double>(drivers::HostClock::now() - started).count();
  std::printf(
      "rendered %zu camera(s) x %lld frames at %g Hz (%zu targets), %.1f MB in %.2f s -> %s\n",
      sources.size(), static_cast<long long>(args.frames), cell_options.frame_rate_hz,
      shared_scene->size(), static_cast<double>((*recorder)->bytes_written()) * 1e-6, seconds,
      args.recording_dir.c_str());
  return 0;
}

int RunSimulate(SimulateArgs& args) {
  const bool recording = !args.config_path.empty() || !args.recording_dir.empty();
  if (recording) {
    if (args.config_path.empty() || args.recording_dir.empty()) {
      std::fprintf(stderr,
                   "sepadj simulate: --config and --recording go together (a cell rendered into a "
                   "recording)\n");
      return 2;
    }
    if (!args.output_path.empty() || !args.truth_path.empty()) {
      std::fprintf(stderr,
                   "sepadj simulate: -o/--truth write a network; not with --config/--recording\n");
      return 2;
    }
    return RunSimulateRecording(args);
  }
  if (args.output_path.empty()) {
    std::fprintf(stderr,
                 "sepadj simulate: -o NET.json is required (or --config CELL.yaml --recording "
                 "DIR --frames N)\n");
    return 2;
  }
  SimOptions& o = args.options;
  const auto layout = LayoutFromName(args.layout);
  const auto model = ModelFromName(args.model);
  const auto datum = DatumFromName(args.datum);
  if (!layout) {
    std::fprintf(
        stderr,
        "sepadj simulate: --layout: unknown layout \"%s\" (valid: ring, convergent, overhead)\n",
        args.layout.c_str());
    return 2;
  }
  if (!model) {
    std::fprintf(
        stderr, "sepadj simulate: --model: unknown model \"%s\" (valid: opencv, photogrammetric)\n",
        args.model.c_str());
    return 2;
  }
  if (!datum) {
    std::fprintf(stderr,
                 "sepadj simulate: --datum: unknown datum \"%s\" (valid: free, fixed-control, "
                 "weighted-control, fixed-cameras)\n",
                 args.datum.c_str());
    return 2;
  }
  o.layout = *layout;
  o.model = *model;
  o.datum = *datum;
  o.distortion = !args.no_distortion;
  if (Status s = ApplyStartPreset(args.start, &o); !s.ok()) {
    std::fprintf(stderr, "sepadj simulate: --start: %s\n", s.message().c_str());
    return 2;
  }
  if (args.point_error->count() > 0) o.start_point_error = args.point_error_value;
  if (args.position_error->count() > 0) o.start_position_error = args.position_error_value;
  if (args.angle_error->count() > 0) o.start_angle_error_deg = args.angle_error_value;

  Result<SimulatedNetwork> sim = SimulateNetwork(o);
  if (!sim.ok()) {
    std::fprintf(stderr, "sepadj simulate: %s\n", sim.error().message.c_str());
    return 2;
  }
  // The simulation is meant to always pass; a failure here is our bug or an
  // option combination it cannot honour, and no file is written then.
  for (const auto& [network, path] :
       {std::pair{&sim->network, &args.output_path}, std::pair{&sim->truth, &args.truth_path}}) {
    if (Status s = ValidateNetwork(*network, path->empty() ? "truth" : *path); !s.ok()) {
      std::fprintf(stderr, "sepadj simulate: the simulated network is invalid:\n%s\n",
                   s.message().c_str());
      return 1;
    }
  }
  if (Status s = WriteNetworkFile(args.output_path, sim->network); !s.ok()) {
    std::fprintf(stderr, "sepadj simulate: %s\n", s.message().c_str());
    return 1;
  }
  if (!args.truth_path.empty()) {
    if (Status s = WriteNetworkFile(args.truth_path, sim->truth); !s.ok()) {
      std::fprintf(stderr, "sepadj simulate: %s\n", s.message().c_str());
      return 1;
    }
  }
  int gross = 0;
  for (bool g : sim->gross_error) gross += g;
  int control = 0;
  for (const Point& p : sim->network.points) control += p.is_control;
  std::printf(
      "simulated %zu cameras, %zu points, %zu observations (%s, %s, %s datum, "
      "%d control, %d gross errors, seed %llu) -> %s%s%s\n",
      sim->network.cameras.size(), sim->network.points.size(), sim->network.observations.size(),
      std::string(LayoutName(o.layout)).c_str(), std::string(ModelName(o.model)).c_str(),
      std::string(DatumName(o.datum)).c_str(), control, gross,
      static_cast<unsigned long long>(o.seed), args.output_path.c_str(),
      args.truth_path.empty() ? "" : ", truth ", args.truth_path.c_str());
  return 0;
}

void AddSimulate(CLI::App& app) {
  auto args = std::make_shared<SimulateArgs>();
  SimOptions& o = args->options;
  CLI::App* cmd = app.add_subcommand(
      "simulate",
      "Write a simulated network (start values, noisy observations) and its truth; or render a "
      "cell into a recording with its ground truth (--config, --recording)");
  cmd->add_option("-o,--output", args->output_path, "Network file to write (sepadj.network/1)");
  cmd->add_option("--config", args->config_path,
                  "Cell file: render every camera of the cell, whatever its driver (its "
                  "calibration and pose are what matter), looking at the cell's control and part "
                  "targets moving as its scene: section says; needs --recording and --frames");
  cmd->add_option("--recording", args->recording_dir,
                  "Recording folder to create (sepadj.recording/1, with calibration snapshot and "
                  "ground truth; docs/recording-format.md)");
  cmd->add_option("--frames", args->frames, "Frames per camera (with --recording)");
  cmd->add_option("--rate", args->rate_hz,
                  "Frame rate (Hz) of the scene time (with --recording; default: the first "
                  "camera's frame_rate_hz, else 30); frames are rendered as fast as possible");
  cmd->add_option(
      "--truth", args->truth_path,
      "Truth file to write: true values, exact observations, meta.gross_error_observations");
  cmd->add_option("--cameras", o.cameras, "Number of cameras (2..16)")->capture_default_str();
  cmd->add_option("--points", o.points, "Number of targets (10..10000)")->capture_default_str();
  cmd->add_option("--layout", args->layout, "ring | convergent | overhead")->capture_default_str();
  cmd->add_option("--model", args->model, "opencv | photogrammetric")->capture_default_str();
  cmd->add_flag("--no-distortion", args->no_distortion, "All distortion coefficients zero");
  cmd->add_option("--width", o.width, "Image width (px)")->capture_default_str();
  cmd->add_option("--height", o.height, "Image height (px)")->capture_default_str();
  cmd->add_option("--object-size", o.object_size, "Extent of the target field (mm)")
      ->capture_default_str();
  cmd->add_option("--distance", o.distance, "Camera-to-centre distance (mm)")
      ->capture_default_str();
  cmd->add_option("--visibility", o.visibility,
                  "Probability that a camera sees a point, (0, 1]; every point keeps >= 2 rays")
      ->capture_default_str();
  cmd->add_option("--noise-px", o.image_noise_px, "Std dev of the image noise (px)")
      ->capture_default_str();
  cmd->add_option("--sigma-px", o.sigma_px, "sigma_px written for each observation")
      ->capture_default_str();
  cmd->add_option("--datum", args->datum, "free | fixed-control | weighted-control | fixed-cameras")
      ->capture_default_str();
  cmd->add_option("--control-points", o.control_points, "Control points (control datums)")
      ->capture_default_str();
  cmd->add_option("--control-sigma", o.control_sigma, "Sigma of weighted control (mm)")
      ->capture_default_str();
  cmd->add_option("--fixed-cameras", o.fixed_cameras, "Fixed cameras (fixed-cameras datum)")
      ->capture_default_str();
  cmd->add_option("--camera-groups", o.camera_groups,
                  "Weakly linked camera groups (1..cameras/2): each sees its own region of the "
                  "field, only link targets are seen across groups")
      ->capture_default_str();
  cmd->add_option("--group-link-points", o.group_link_points,
                  "Targets seen by two consecutive groups, per pair (>= 3; with --camera-groups)")
      ->capture_default_str();
  cmd->add_option("--control-group", o.control_group,
                  "Control points only in this group's region (-1: the whole field)")
      ->capture_default_str();
  cmd->add_option("--start", args->start,
                  "Start-value preset: exact | warm (0.05 mm, 0.002 deg) | cold (20/50 mm, 2 deg)")
      ->capture_default_str();
  args->point_error = cmd->add_option("--point-error", args->point_error_value,
                                      "Start error of unknown points, std dev per coordinate (mm)");
  args->position_error = cmd->add_option("--position-error", args->position_error_value,
                                         "Start error of camera centres, per coordinate (mm)");
  args->angle_error = cmd->add_option("--angle-error-deg", args->angle_error_value,
                                      "Start error of camera orientation, per axis (deg)");
  cmd->add_option("--gross-fraction", o.gross_error_fraction,
                  "Fraction of observations with a gross error (0..0.5)")
      ->capture_default_str();
  cmd->add_option("--gross-px", o.gross_error_px, "Size of the gross errors (px)")
      ->capture_default_str();
  cmd->add_option("--adjust-intrinsics", o.adjust_intrinsics,
                  "Intrinsics adjusted in all cameras (self-calibration), e.g. k1,k2")
      ->delimiter(',');
  cmd->add_flag("--shared-intrinsics", o.shared_intrinsics,
                "All cameras in intrinsics group g0 (one physical camera)");
  cmd->add_option("--seed", o.seed, "Random seed")->capture_default_str();
  cmd->callback([args] { SetExitCode(RunSimulate(*args)); });
}

}  // namespace

SEPADJ_REGISTER_COMMAND(AddSimulate);

}  // namespace sepadj::cli
