// sepadjd: the measurement service.
//
//   sepadjd --check-config FILE     validate a cell file, print every problem, exit
//   sepadjd [--config FILE]         run (default /etc/sepadj/sepadj.yaml)
//       [--network-source NET.json [--frames N] [--rate-hz R] [--noise-px S]]
//
// The camera pipeline (frame sources -> centroiding -> correspondence, the
// acquisition and imaging work) is not in this build yet: without a
// source sepadjd says so and exits 1. --network-source is an honest bridge
// (service/network_frame_pipeline.h): each frame set is a network file's
// observations solved with the cell's solver settings, warm-started, and
// published like a camera frame set would be.
//
// Service protocol (Type=notify, sd_notify via libsystemd):
//   READY=1      once the first frame set is solved and handed to the output
//   STATUS=...   every second: frame rate, targets measured, sigma0
//   WATCHDOG=1   at half the WatchdogSec interval, only while frame sets
//                were solved within that half interval
//   RELOADING=1  on SIGHUP: the file is re-read; valid solver settings apply
//                from the next frame, an invalid file is rejected (logged)
//                and the old settings kept; then READY=1 again
//   STOPPING=1   on SIGTERM / SIGINT: the queue is drained, a final status
//                (state stopping) published, exit 0
// Signals are blocked in every thread and taken synchronously by the main
// loop (sigtimedwait), so no work happens in a signal handler.
//
// Exit codes: 0 success; 2 invalid configuration or arguments; 1 other
// failures (DDS, results file, no frame source).
#include <signal.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <memory>
#include <string>
#include <thread>

#include "daemon/config/cell_config.h"
#include "daemon/dds/cyclone_profile.h"
#include "daemon/dds/dds_publisher.h"
#include "daemon/output/output_queue.h"
#include "daemon/output/results_file.h"
#include "daemon/service/network_frame_pipeline.h"
#include "daemon/service/notifier.h"

namespace sepadj {
namespace {

using Clock = std::chrono::steady_clock;

struct Args {
  std::string config_path = "/etc/sepadj/sepadj.yaml";
  std::string check_path;
  std::string network_source;
  uint64_t frames = 0;  // 0: until stopped
  double rate_hz = 30;
  double noise_px = 0;
};

int64_t RealtimeNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

int CheckConfig(const std::string& path) {
  Result<config::CellConfig> cell = config::LoadCellConfig(path);
  if (!cell.ok()) {
    std::fprintf(stderr, "%s\n", cell.error().message.c_str());
    return 2;
  }
  std::printf("%s: valid (system %s, %zu cameras, %zu control targets)\n", path.c_str(),
              cell->system_id.c_str(), cell->cameras.size(), cell->control.size());
  return 0;
}

void SetLogLevel(const std::string& level) { spdlog::set_level(spdlog::level::from_str(level)); }

int Run(const Args& args) {
  // Block before any thread exists so that every thread inherits the mask.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGHUP);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  Result<config::CellConfig> loaded = config::LoadCellConfig(args.config_path);
  if (!loaded.ok()) {
    std::fprintf(stderr, "%s\n", loaded.error().message.c_str());
    return 2;
  }
  config::CellConfig cell = std::move(loaded.value());
  SetLogLevel(cell.logging.level);
  service::Notifier notifier;

  if (args.network_source.empty()) {
    const std::string message =
        "no frame source: the camera pipeline (frame sources, centroiding, correspondence) is "
        "not part of this build yet; run with --network-source NET.json to solve a network "
        "file per frame";
    spdlog::error("{}", message);
    notifier.SetStatus(message);
    return 1;
  }
  service::NetworkPipelineOptions pipeline_options;
  pipeline_options.noise_px = args.noise_px;
  Result<std::unique_ptr<service::NetworkFramePipeline>> created =
      service::NetworkFramePipeline::Create(args.network_source, cell.solver, pipeline_options);
  if (!created.ok()) {
    std::fprintf(stderr, "%s\n", created.error().message.c_str());
    return 2;
  }
  service::NetworkFramePipeline& pipeline = **created;
  const size_t max_targets = pipeline.network().points.size();
  const std::vector<std::string> camera_ids = pipeline.CameraIds();

  std::vector<output::FrameSink*> sinks;
  std::unique_ptr<dds::DdsPublisher> publisher;
  if (cell.outputs.dds.enabled) {
    if (Status s = dds::UseCycloneProfile(cell.outputs.dds.profile); !s.ok()) {
      std::fprintf(stderr, "%s\n", s.message().c_str());
      return 1;
    }
    Result<std::unique_ptr<dds::DdsPublisher>> p =
        dds::DdsPublisher::Create(cell.outputs.dds, cell.system_id, camera_ids, max_targets);
    if (!p.ok()) {
      std::fprintf(stderr, "%s\n", p.error().message.c_str());
      return 1;
    }
    publisher = std::move(p.value());
    sinks.push_back(publisher.get());
  }
  std::unique_ptr<output::ResultsFile> results;
  if (!cell.outputs.results_file.empty()) {
    Result<std::unique_ptr<output::ResultsFile>> r =
        output::ResultsFile::Create(cell.outputs.results_file, cell.system_id);
    if (!r.ok()) {
      std::fprintf(stderr, "%s\n", r.error().message.c_str());
      return 1;
    }
    results = std::move(r.value());
    sinks.push_back(results.get());
  }
  output::OutputQueueOptions queue_options;
  queue_options.capacity = cell.outputs.dds.queue_capacity;
  queue_options.max_targets = max_targets;
  queue_options.max_cameras = camera_ids.size();
  output::OutputQueue queue(queue_options, sinks);

  output::StatusOutput status;
  for (const std::string& id : camera_ids) status.cameras.push_back({id, true, 0, 0});
  auto post_status = [&](output::DaemonState state, const std::string& message) {
    status.time_ns = RealtimeNs();
    status.state = state;
    status.message = message;
    queue.PostStatus(status);
  };
  post_status(output::DaemonState::kStarting, "starting");
  spdlog::info("sepadjd: system {}, {} cameras, {} targets from {}, DDS {} (domain {})",
               cell.system_id, camera_ids.size(), max_targets, args.network_source,
               cell.outputs.dds.enabled ? "on" : "off", cell.outputs.dds.domain);

  const uint64_t watchdog_us = service::Notifier::WatchdogIntervalUs();
  const auto period = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(1.0 / args.rate_hz));
  const auto watchdog_half = std::chrono::microseconds(watchdog_us / 2);
  Clock::time_point next_frame = Clock::now();
  Clock::time_point next_status = next_frame + std::chrono::seconds(1);
  Clock::time_point next_watchdog = next_frame;
  Clock::time_point last_frame_time{};
  uint64_t sequence = 0, frames_in_second = 0;
  bool ready = false, stopping = false;
  double last_sigma0 = 0;
  int last_measured = 0;

  while (!stopping) {
    const Clock::time_point now = Clock::now();
    const bool more_frames = args.frames == 0 || sequence < args.frames;
    if (more_frames && now >= next_frame) {
      const output::FrameOutput& frame = pipeline.SolveFrame(++sequence, RealtimeNs());
      queue.TryPush(frame);
      ++status.frame_sets;
      ++frames_in_second;
      if (!frame.solver.converged) ++status.frames_not_converged;
      last_sigma0 = frame.solver.sigma0;
      last_measured = 0;
      for (const output::TargetOutput& t : frame.targets) {
        last_measured += (t.flags & output::kTargetMeasured) ? 1 : 0;
      }
      last_frame_time = Clock::now();
      for (output::CameraStatusOutput& c : status.cameras) ++c.frames;
      next_frame += period;
      if (next_frame < last_frame_time) next_frame = last_frame_time;  // overrun: no burst
      if (!ready) {
        ready = true;
        post_status(output::DaemonState::kRunning, "running");
        notifier.Ready();
        spdlog::info("sepadjd: first frame solved, ready");
      }
    }
    if (now >= next_status) {
      status.frame_rate_hz = static_cast<double>(frames_in_second);
      frames_in_second = 0;
      next_status += std::chrono::seconds(1);
      post_status(ready ? output::DaemonState::kRunning : output::DaemonState::kStarting,
                  ready ? "running" : "starting");
      char text[160];
      std::snprintf(text, sizeof text, "%.1f frame sets/s, %d targets measured, sigma0 %.3f",
                    status.frame_rate_hz, last_measured, last_sigma0);
      notifier.SetStatus(text);
    }
    if (watchdog_us > 0 && now >= next_watchdog) {
      // Only while frame sets really flow: a stalled pipeline gets restarted.
      if (ready && now - last_frame_time < watchdog_half) notifier.Watchdog();
      next_watchdog += watchdog_half;
    }

    Clock::time_point wake = next_status;
    if (more_frames && next_frame < wake) wake = next_frame;
    if (watchdog_us > 0 && next_watchdog < wake) wake = next_watchdog;
    const auto wait = std::max(Clock::duration::zero(), wake - Clock::now());
    const auto wait_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(wait).count();
    timespec timeout{static_cast<time_t>(wait_ns / 1000000000),
                     static_cast<long>(wait_ns % 1000000000)};
    const int sig = sigtimedwait(&signals, nullptr, &timeout);
    if (sig == SIGTERM || sig == SIGINT) {
      stopping = true;
    } else if (sig == SIGHUP) {
      notifier.Reloading();
      Result<config::CellConfig> reloaded = config::LoadCellConfig(args.config_path);
      if (!reloaded.ok()) {
        spdlog::error("sepadjd: reload rejected, keeping the running configuration:\n{}",
                      reloaded.error().message);
      } else if (Status s = pipeline.SetSolver(reloaded->solver); !s.ok()) {
        spdlog::error("sepadjd: reload rejected, keeping the running configuration: {}",
                      s.message());
      } else {
        cell.solver = reloaded->solver;
        cell.logging = reloaded->logging;
        SetLogLevel(cell.logging.level);
        spdlog::info("sepadjd: configuration reloaded (solver, logging)");
      }
      notifier.Ready();
    }
    if (!more_frames && args.frames > 0 && !stopping) {
      // All requested frame sets are solved: stop as on SIGTERM.
      stopping = true;
    }
  }
  notifier.Stopping();
  spdlog::info("sepadjd: stopping after {} frame sets", status.frame_sets);
  post_status(output::DaemonState::kStopping, "stopping");
  queue.Stop();
  const output::OutputCounters c = queue.counters();
  spdlog::info("sepadjd: {} frames written, {} dropped from the output queue, {} write failures",
               c.written, c.dropped, c.write_failures);
  return 0;
}

}  // namespace
}  // namespace sepadj

int main(int argc, char** argv) {
  CLI::App app{"sepadjd: real-time 3D measurement service"};
  sepadj::Args args;
  app.add_option("--config", args.config_path, "cell file")->capture_default_str();
  app.add_option("--check-config", args.check_path, "validate FILE and exit");
  app.add_option("--network-source", args.network_source,
                 "bridge: solve this network file as every frame set")
      ->check(CLI::ExistingFile);
  app.add_option("--frames", args.frames, "with --network-source: stop after N frame sets");
  app.add_option("--rate-hz", args.rate_hz, "with --network-source: frame sets per second")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--noise-px", args.noise_px,
                 "with --network-source: image noise added per frame set (px)")
      ->check(CLI::NonNegativeNumber);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int code = app.exit(e);
    return code == 0 ? 0 : 2;
  }
  if (!args.check_path.empty()) return sepadj::CheckConfig(args.check_path);
  return sepadj::Run(args);
}
