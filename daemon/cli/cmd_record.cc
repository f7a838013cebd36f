// sepadj record: records cameras (any FrameSource backend) into a
// recording (docs/recording-format.md).
//
//   sepadj record --camera aravis:ADDRESS_OR_SERIAL [--camera ...] --frames N -o DIR
//   sepadj record --config CELL.yaml --frames N -o DIR
//
// With --config every camera of the cell is recorded from its configured
// driver and settings (the daemon's sources, service::MakeCellSources),
// each into the folder of its id, with the cell's cameras and control
// targets as the manifest's calibration snapshot.
// Progress goes to a terminal on stderr; a camera lost during the
// recording is reported and reconnected, and the recording goes on until
// every camera has N frames. Exit 0 when done, 1 when the recording
// stopped early (the message says why; what was written stays readable),
// 2 on bad arguments or a camera that cannot be opened or configured.
#include <unistd.h>

#include <atomic>
#include <csignal>
#include <cstdio>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "core/network/network_io.h"
#include "daemon/cli/commands.h"
#include "daemon/config/cell_config.h"
#include "daemon/service/cell_runner.h"
#include "drivers/player/recorder.h"
#include "drivers/registry.h"

namespace sepadj::cli {
namespace {

std::atomic<bool> g_stop{false};
void OnSignal(int) { g_stop = true; }

struct RecordArgs {
  std::vector<std::string> cameras;
  std::string config;
  uint64_t frames = 0;
  std::string output;
  std::string pixel_format;
  double exposure_us = 0;
  double frame_rate_hz = 0;
  int buffers = 16;
};

std::string FolderName(const std::string& id, std::size_t i, std::set<std::string>& used) {
  std::string name;
  for (char c : id) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
                    c == '_' || c == '-';
    name += ok ? c : '_';
  }
  if (name.empty() || used.contains(name)) name = "cam" + std::to_string(i);
  used.insert(name);
  return name;
}

// The cameras of a cell, opened and configured.
struct OpenedSources {
  std::vector<std::unique_ptr<drivers::FrameSource>> sources;
  std::vector<std::string> ids, specs;
  nlohmann::json calibration;
};

int OpenCell(const RecordArgs& args, OpenedSources* out) {
  Result<config::CellConfig> cell = config::LoadCellConfig(args.config);
  if (!cell.ok()) {
    std::fprintf(stderr, "%s\n", cell.error().message.c_str());
    return 2;
  }
  service::RunnerOptions options;
  options.buffer_count = args.buffers;
  Result<std::vector<service::CellSource>> sources = service::MakeCellSources(*cell, options);
  if (!sources.ok()) {
    std::fprintf(stderr, "sepadj record: %s\n", sources.error().message.c_str());
    return 2;
  }
  for (size_t i = 0; i < sources->size(); ++i) {
    service::CellSource& source = (*sources)[i];
    const config::CameraConfig& camera = cell->cameras[i];
    if (Status s = service::OpenCellSource(&source, camera.camera); !s.ok()) {
      std::fprintf(stderr, "sepadj record: %s\n", s.message().c_str());
      return 2;
    }
    out->ids.push_back(camera.id);
    out->specs.push_back(std::string(config::DriverName(camera.driver)) + ":" + camera.id);
    out->sources.push_back(std::move(source.source));
  }
  out->calibration = NetworkToJson(config::CalibrationSnapshot(*cell));
  return 0;
}

int OpenCameras(const RecordArgs& args, OpenedSources* out) {
  drivers::CameraSettings settings;
  settings.buffer_count = args.buffers;
  if (!args.pixel_format.empty()) {
    if (args.pixel_format == "Mono8") {
      settings.pixel_format = drivers::CameraSettings::Format::kMono8;
    } else if (args.pixel_format == "Mono12") {
      settings.pixel_format = drivers::CameraSettings::Format::kMono12;
    } else if (args.pixel_format == "Mono16") {
      settings.pixel_format = drivers::CameraSettings::Format::kMono16;
    } else {
      std::fprintf(stderr, "sepadj record: --pixel-format %s: expected Mono8, Mono12 or Mono16\n",
                   args.pixel_format.c_str());
      return 2;
    }
  }
  if (args.exposure_us > 0) settings.exposure_us = args.exposure_us;
  if (args.frame_rate_hz > 0) settings.frame_rate_hz = args.frame_rate_hz;
  const bool only_buffers =
      !settings.pixel_format && !settings.exposure_us && !settings.frame_rate_hz;

  std::set<std::string> used;
  for (const std::string& spec : args.cameras) {
    auto source = drivers::CreateSource(spec);
    if (!source.ok()) {
      std::fprintf(stderr, "sepadj record: --camera %s\n", source.error().message.c_str());
      return 2;
    }
    if (Status s = (*source)->Open(); !s.ok()) {
      std::fprintf(stderr, "sepadj record: %s\n", s.message().c_str());
      return 2;
    }
    // A recording being re-recorded takes no camera settings.
    if (!only_buffers || spec.rfind("player:", 0) != 0) {
      auto report = (*source)->Configure(settings);
      if (!report.ok()) {
        std::fprintf(stderr, "sepadj record: %s\n", report.error().message.c_str());
        return 2;
      }
      for (const std::string& a : report->adjusted) {
        std::fprintf(stderr, "sepadj record: %s: adjusted %s\n", spec.c_str(), a.c_str());
      }
    }
    out->ids.push_back(FolderName((*source)->description().camera_id, out->ids.size(), used));
    out->specs.push_back(spec);
    out->sources.push_back(std::move(*source));
  }
  return 0;
}

int RunRecord(const RecordArgs& args) {
  if (args.config.empty() == args.cameras.empty()) {
    std::fprintf(stderr,
                 "sepadj record: give either --config CELL.yaml or at least one --camera (e.g. "
                 "aravis:192.168.1.20)\n");
    return 2;
  }
  if (args.frames == 0) {
    std::fprintf(stderr, "sepadj record: --frames must be at least 1\n");
    return 2;
  }
  OpenedSources opened;
  if (const int code = args.config.empty() ? OpenCameras(args, &opened) : OpenCell(args, &opened);
      code != 0) {
    return code;
  }
  std::vector<std::unique_ptr<drivers::FrameSource>>& sources = opened.sources;
  drivers::Recorder::Options recorder_options;
  recorder_options.calibration = opened.calibration;
  auto recorder = drivers::Recorder::Create(args.output, recorder_options);
  if (!recorder.ok()) {
    std::fprintf(stderr, "sepadj record: %s\n", recorder.error().message.c_str());
    return 2;
  }
  std::vector<drivers::FrameSource*> raw;
  for (std::size_t i = 0; i < sources.size(); ++i) {
    auto added = (*recorder)->AddCamera(opened.ids[i], opened.specs[i], sources[i]->description());
    if (!added.ok()) {
      std::fprintf(stderr, "sepadj record: %s\n", added.error().message.c_str());
      return 2;
    }
    if (Status s = sources[i]->Start(); !s.ok()) {
      std::fprintf(stderr, "sepadj record: %s\n", s.message().c_str());
      return 2;
    }
    raw.push_back(sources[i].get());
  }
  std::signal(SIGINT, OnSignal);
  std::signal(SIGTERM, OnSignal);
  const bool terminal = ::isatty(STDERR_FILENO) != 0;
  const auto started = drivers::HostClock::now();
  drivers::RecordOptions options;
  options.frames_per_camera = args.frames;
  options.stop = &g_stop;
  options.on_event = [terminal](const std::string& event) {
    std::fprintf(stderr, "%ssepadj record: %s\n", terminal ? "\r\033[K" : "", event.c_str());
  };
  if (terminal) {
    options.on_progress = [&](const drivers::RecordProgress& p) {
      const double s = std::chrono::duration<double>(drivers::HostClock::now() - started).count();
      std::string line;
      for (std::size_t i = 0; i < p.frames.size(); ++i) {
        line += "  cam" + std::to_string(i) + " " + std::to_string(p.frames[i]) + "/" +
                std::to_string(args.frames);
      }
      std::fprintf(stderr, "\r\033[Krecording%s  %.1f MB/s", line.c_str(),
                   s > 0 ? static_cast<double>(p.bytes) / s * 1e-6 : 0.0);
      std::fflush(stderr);
    };
  }
  Status s = drivers::RecordSources(raw, **recorder, options);
  if (terminal) std::fprintf(stderr, "\n");
  for (auto& source : sources) source->Close();
  const double seconds = std::chrono::duration<double>(drivers::HostClock::now() - started).count();
  if (!s.ok()) {
    std::fprintf(stderr, "sepadj record: %s\n", s.message().c_str());
    return 1;
  }
  if (g_stop) {
    std::fprintf(stderr, "sepadj record: interrupted; %s holds what was recorded\n",
                 args.output.c_str());
    return 1;
  }
  std::printf("recorded %zu camera(s) x %llu frames, %.1f MB in %.2f s -> %s\n", sources.size(),
              static_cast<unsigned long long>(args.frames),
              static_cast<double>((*recorder)->bytes_written()) * 1e-6, seconds,
              args.output.c_str());
  return 0;
}

void AddRecord(CLI::App& app) {
  auto args = std::make_shared<RecordArgs>();
  CLI::App* cmd = app.add_subcommand("record", "Record cameras into a recording folder");
  cmd->add_option("--camera", args->cameras,
                  "Camera as BACKEND:ADDRESS (aravis:ADDRESS_OR_SERIAL, aravis:fake, player:DIR); "
                  "repeat for several");
  cmd->add_option("--config", args->config,
                  "Cell file: record every camera of the cell from its configured driver");
  cmd->add_option("--frames", args->frames, "Frames per camera")->required();
  cmd->add_option("-o,--output", args->output, "Recording folder to create")->required();
  cmd->add_option("--pixel-format", args->pixel_format, "Mono8 | Mono12 | Mono16");
  cmd->add_option("--exposure-us", args->exposure_us, "Exposure time (us)");
  cmd->add_option("--frame-rate", args->frame_rate_hz, "Frame rate (Hz)");
  cmd->add_option("--buffers", args->buffers, "Driver buffers per camera")->capture_default_str();
  cmd->callback([args] { SetExitCode(RunRecord(*args)); });
}

}  // namespace

SEPADJ_REGISTER_COMMAND(AddRecord);

}  // namespace sepadj::cli
