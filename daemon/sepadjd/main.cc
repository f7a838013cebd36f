// sepadjd: the measurement service.
//
//   sepadjd --check-config FILE     validate a cell file, print every problem, exit
//   sepadjd [--config FILE]         run (default /etc/sepadj/sepadj.yaml)
//       [--recording DIR]
//       [--network-source NET.json [--frames N] [--rate-hz R] [--noise-px S]]
//
// It measures the cell of the configuration: a frame source per camera
// (the configured driver: aravis, libcamera, player, synthetic), frame-set
// sync, centroiding, correspondence, the separate adjustment, published
// (service/cell_runner.h). --recording DIR plays every camera from the
// recording's camera of the same id instead, at the recorded pace (the
// demo; validation runs `sepadj replay`). When every source has ended (a
// recording played once) it stops as on SIGTERM. --network-source is a bridge instead
// (service/network_frame_pipeline.h): each frame set is a network file's
// observations solved with the cell's solver settings, warm-started, and
// published like a camera frame set.
//
// Service protocol (Type=notify, sd_notify via libsystemd):
//   READY=1      once the first frame set is solved and handed to the output
//   STATUS=...   every second: frame rate, targets measured, sigma0
//   WATCHDOG=1   at half the WatchdogSec interval, only while frame sets
//                were solved within that half interval
//   RELOADING=1  on SIGHUP: the file is re-read; valid solver and detection
//                settings apply from the next frame set, a camera whose
//                driver settings changed is re-opened (the others go on
//                measuring); an invalid file, or one that changes what
//                needs a restart (the cameras, a calibration), is rejected
//                (logged) and the old settings kept; then READY=1 again
//   STOPPING=1   on SIGTERM / SIGINT: the queue is drained, a final status
//                (state stopping) published, exit 0
// Signals are blocked in every thread and taken synchronously by the main
// loop (sigtimedwait), so no work happens in a signal handler.
//
// Started under a real-time policy (systemd: CPUSchedulingPolicy=fifo and
// CPUSchedulingPriority=P, see systemd/sepadj.service), the camera threads
// run at P, the output thread at P - 1, the pipeline's at P - 2, and this
// thread (and re-orientation) at normal priority once the cameras stream
// (core/common/thread_role.h). Cyclone DDS's own threads inherit P.
//
// Exit codes: 0 success; 2 invalid configuration or arguments; 1 other
// failures (DDS, results file, no frame source).
#include <sched.h>
#include <signal.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "core/common/thread_role.h"
#include "daemon/config/cell_config.h"
#include "daemon/output/cell_sinks.h"
#include "daemon/output/output_queue.h"
#include "daemon/service/cell_runner.h"
#include "daemon/service/network_frame_pipeline.h"
#include "daemon/service/notifier.h"

namespace sepadj {
namespace {

using Clock = std::chrono::steady_clock;

struct Args {
  std::string config_path = "/etc/sepadj/sepadj.yaml";
  std::string check_path;
  std::string network_source;
  std::string recording;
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

// What the main loop reports, updated with every frame set on whichever
// thread produced it (real-time safe: atomics only).
struct FrameStats {
  std::atomic<uint64_t> frame_sets{0};
  std::atomic<uint64_t> not_converged{0};
  std::atomic<uint64_t> unsolved{0};      // the budget gone before the first iteration
  std::atomic<uint64_t> withdrawn{0};     // labels whose rays missed their targets
  std::atomic<int64_t> last_frame_ns{0};  // steady clock
  std::atomic<double> sigma0{0};
  std::atomic<int> measured{0};

  void Account(const output::FrameOutput& frame) noexcept {
    int measured_now = 0;
    for (const output::TargetOutput& t : frame.targets) {
      measured_now += (t.flags & output::kTargetMeasured) ? 1 : 0;
    }
    measured.store(measured_now, std::memory_order_relaxed);
    sigma0.store(frame.solver.sigma0, std::memory_order_relaxed);
    if (!frame.solver.converged) not_converged.fetch_add(1, std::memory_order_relaxed);
    if (frame.solver.iterations == 0) unsolved.fetch_add(1, std::memory_order_relaxed);
    withdrawn.fetch_add(frame.solver.withdrawn_labels, std::memory_order_relaxed);
    last_frame_ns.store(Clock::now().time_since_epoch().count(), std::memory_order_relaxed);
    frame_sets.fetch_add(1, std::memory_order_release);
  }
};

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
  // Started real-time (the unit's CPUSchedulingPolicy): the threads made
  // below take their roles' priorities under it (core/common/thread_role.h).
  if (CaptureSchedulingPlan()) {
    const int cameras = RolePriority(ThreadRole::kCamera);
    spdlog::info("sepadjd: real-time {} priority {}: cameras {}, output {}, pipeline {}",
                 sched_getscheduler(0) == SCHED_FIFO ? "fifo" : "rr", cameras, cameras,
                 RolePriority(ThreadRole::kOutput), RolePriority(ThreadRole::kPipeline));
  }

  // The frame producer: the cell's cameras, or the network-file bridge.
  std::unique_ptr<service::NetworkFramePipeline> bridge;
  std::unique_ptr<service::CellRunner> runner;
  size_t max_targets = 0;
  std::vector<std::string> camera_ids;
  if (!args.network_source.empty()) {
    service::NetworkPipelineOptions pipeline_options;
    pipeline_options.noise_px = args.noise_px;
    Result<std::unique_ptr<service::NetworkFramePipeline>> created =
        service::NetworkFramePipeline::Create(args.network_source, cell.solver, pipeline_options);
    if (!created.ok()) {
      std::fprintf(stderr, "%s\n", created.error().message.c_str());
      return 2;
    }
    bridge = std::move(created.value());
    max_targets = bridge->network().points.size();
    camera_ids = bridge->CameraIds();
  } else {
    service::RunnerOptions runner_options;
    runner_options.replay_recording = args.recording;
    Result<std::unique_ptr<service::CellRunner>> created =
        service::CellRunner::Create(cell, runner_options);
    if (!created.ok()) {
      std::fprintf(stderr, "%s\n", created.error().message.c_str());
      notifier.SetStatus(created.error().message);
      return 2;
    }
    runner = std::move(created.value());
    max_targets = runner->max_targets();
    camera_ids = runner->camera_ids();
  }

  Result<output::CellSinks> made = output::MakeCellSinks(
      cell, cell.outputs.dds.enabled, cell.outputs.results_file, camera_ids, max_targets);
  if (!made.ok()) {
    std::fprintf(stderr, "%s\n", made.error().message.c_str());
    return 1;
  }
  const std::vector<output::FrameSink*> sinks = made->sinks();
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
  spdlog::info("sepadjd: system {}, {} cameras, {} targets, {}, DDS {} (domain {})", cell.system_id,
               camera_ids.size(), max_targets,
               bridge ? "frames from " + args.network_source : std::string("camera pipeline"),
               cell.outputs.dds.enabled ? "on" : "off", cell.outputs.dds.domain);

  FrameStats stats;
  if (runner) {
    Status started = runner->Start([&](const output::FrameOutput& frame) {
      queue.TryPush(frame);  // never blocks: a full queue drops and counts
      stats.Account(frame);
    });
    if (!started.ok()) {
      spdlog::error("sepadjd: {}", started.message());
      notifier.SetStatus(started.message());
      post_status(output::DaemonState::kStopping, started.message());
      runner->Stop();
      queue.Stop();
      return 1;
    }
    // This thread: status, watchdog, reloads (which allocate and log).
    EnterThreadRole(ThreadRole::kBackground, nullptr);
  }

  const uint64_t watchdog_us = service::Notifier::WatchdogIntervalUs();
  const auto period = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(1.0 / args.rate_hz));
  const auto watchdog_half = std::chrono::microseconds(watchdog_us / 2);
  Clock::time_point next_frame = Clock::now();
  Clock::time_point next_status = next_frame + std::chrono::seconds(1);
  Clock::time_point next_watchdog = next_frame;
  uint64_t sequence = 0, frame_sets_at_last_status = 0, unsolved_at_last_status = 0;
  // Sets published with nothing measured because the budget was gone
  // before their first iteration: said with the status (at most once a
  // second), and at the stop.
  auto report_unsolved = [&] {
    const uint64_t unsolved = stats.unsolved.load();
    if (unsolved == unsolved_at_last_status) return;
    spdlog::warn(
        "sepadjd: {} frame set(s) published with nothing measured: the solver's time budget ({} "
        "us) was gone before their first iteration (the host stalled, or solver.time_budget_us "
        "is too small for this cell)",
        unsolved - unsolved_at_last_status, cell.solver.time_budget_us);
    unsolved_at_last_status = unsolved;
  };
  bool ready = false, stopping = false;

  while (!stopping) {
    const Clock::time_point now = Clock::now();
    const bool more_frames = bridge && (args.frames == 0 || sequence < args.frames);
    if (more_frames && now >= next_frame) {
      const output::FrameOutput& frame = bridge->SolveFrame(++sequence, RealtimeNs());
      queue.TryPush(frame);
      stats.Account(frame);
      next_frame += period;
      if (next_frame < Clock::now()) next_frame = Clock::now();  // overrun: no burst
    }
    const uint64_t frame_sets = stats.frame_sets.load(std::memory_order_acquire);
    const Clock::time_point last_frame_time{
        Clock::duration(stats.last_frame_ns.load(std::memory_order_relaxed))};
    // The cameras into the status; the state and message they make.
    const auto camera_state = [&](std::string* message) {
      output::DaemonState state =
          ready ? output::DaemonState::kRunning : output::DaemonState::kStarting;
      *message = ready ? "running" : "starting";
      if (runner) {
        const std::vector<service::CameraCounters> counters = runner->Counters();
        // A recording that has played to its end is not a lost camera: it
        // delivered every frame, and the pipeline may still be solving them.
        // Only one that ended before the others leaves the network short.
        const auto sound = [&](size_t j) { return counters[j].ok || counters[j].ended; };
        const size_t ended_count = static_cast<size_t>(
            std::count_if(counters.begin(), counters.end(), [](const auto& c) { return c.ended; }));
        const bool all_ended = ended_count == counters.size();
        int lost = 0, out = 0;
        for (size_t j = 0; j < counters.size(); ++j) {
          status.cameras[j].ok = sound(j);
          status.cameras[j].frames = counters[j].frames;
          status.cameras[j].frames_lost = counters[j].dropped + counters[j].errors;
          status.cameras[j].in_network =
              sound(j) && !counters[j].out_of_network && (!counters[j].ended || all_ended);
          if (!sound(j)) {
            ++lost;
            *message += (lost == 1 ? "; camera lost: " : ", ") + status.cameras[j].camera_id;
          }
        }
        for (size_t j = 0; j < counters.size(); ++j) {
          if (!sound(j) || !counters[j].out_of_network) continue;
          ++out;
          *message += (out == 1 ? "; camera out of the network (moved, or its observations no "
                                  "longer fit; re-orienting): "
                                : ", ") +
                      status.cameras[j].camera_id;
        }
        const char* separator = "; recording ended: ";
        for (size_t j = 0; j < counters.size(); ++j) {
          if (!counters[j].ended) continue;
          *message += separator + status.cameras[j].camera_id;
          separator = ", ";
        }
        if (ready && (lost + out > 0 || (ended_count > 0 && !all_ended))) {
          state = output::DaemonState::kDegraded;
        }
      } else {
        for (output::CameraStatusOutput& c : status.cameras) c.frames = frame_sets;
      }
      return state;
    };
    if (!ready && frame_sets > 0) {
      ready = true;
      // With the cameras' state: one may be out of the network from the
      // first set on.
      std::string message;
      const output::DaemonState state = camera_state(&message);
      post_status(state, message);
      notifier.Ready();
      spdlog::info("sepadjd: first frame set solved, ready");
    }
    if (now >= next_status) {
      status.frame_rate_hz = static_cast<double>(frame_sets - frame_sets_at_last_status);
      frame_sets_at_last_status = frame_sets;
      status.frame_sets = frame_sets;
      status.frames_not_converged = stats.not_converged.load();
      next_status += std::chrono::seconds(1);
      report_unsolved();
      std::string message;
      output::DaemonState state = camera_state(&message);
      if (ready && now - last_frame_time > std::chrono::seconds(1)) {
        state = output::DaemonState::kStalled;
      }
      post_status(state, message);
      char text[160];
      std::snprintf(text, sizeof text, "%.1f frame sets/s, %d targets measured, sigma0 %.3f",
                    status.frame_rate_hz, stats.measured.load(), stats.sigma0.load());
      // The lost, taken-out and ended cameras too, where `systemctl status`
      // shows it.
      const size_t cameras_at = message.find("; ");
      notifier.SetStatus(cameras_at == std::string::npos ? std::string(text)
                                                         : text + message.substr(cameras_at));
    }
    if (watchdog_us > 0 && now >= next_watchdog) {
      // Only while frame sets really flow: a stalled pipeline gets restarted.
      if (ready && now - last_frame_time < watchdog_half) notifier.Watchdog();
      next_watchdog += watchdog_half;
    }

    Clock::time_point wake = next_status;
    if (more_frames && next_frame < wake) wake = next_frame;
    if (watchdog_us > 0 && next_watchdog < wake) wake = next_watchdog;
    if (runner) wake = std::min(wake, now + std::chrono::milliseconds(20));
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
      Status applied = Status::Ok();
      std::vector<int> changed;  // cameras to re-open
      if (!reloaded.ok()) {
        applied = Status(reloaded.error());
      } else {
        // Checked first: a change that needs a restart rejects the whole file.
        if (!(reloaded->correspondence == cell.correspondence)) {
          applied = Error{args.config_path +
                          ": correspondence changed: the new-target slots are reserved at "
                          "start, restart the service to apply it"};
        }
        if (runner && applied.ok()) {
          Result<std::vector<int>> c = runner->ChangedCameras(*reloaded);
          if (c.ok()) {
            changed = std::move(c.value());
          } else {
            applied = Status(c.error());
          }
        }
        if (applied.ok()) {
          applied =
              bridge ? bridge->SetSolver(reloaded->solver) : runner->SetSolver(reloaded->solver);
        }
        if (applied.ok() && runner) applied = runner->SetDetection(*reloaded);
        if (applied.ok() && runner) applied = runner->ReopenCameras(*reloaded, changed);
      }
      if (!applied.ok()) {
        spdlog::error("sepadjd: reload rejected, keeping the running configuration:\n{}",
                      applied.message());
      } else {
        cell.solver = reloaded->solver;
        cell.logging = reloaded->logging;
        SetLogLevel(cell.logging.level);
        std::string reopened;
        for (int j : changed) reopened += (reopened.empty() ? "" : ", ") + camera_ids[j];
        spdlog::info("sepadjd: configuration reloaded (solver, detection, logging{}{})",
                     reopened.empty() ? "" : "; re-opening cameras ", reopened);
      }
      notifier.Ready();
    }
    if (bridge && !more_frames && !stopping) {
      // All requested frame sets are solved: stop as on SIGTERM.
      stopping = true;
    }
    if (runner && runner->finished() && !stopping) {
      spdlog::info("sepadjd: every frame source has ended");
      stopping = true;
    }
  }
  if (runner) runner->Stop();
  report_unsolved();
  status.frame_sets = stats.frame_sets.load();
  notifier.Stopping();
  spdlog::info("sepadjd: stopping after {} frame sets", status.frame_sets);
  if (const uint64_t w = stats.withdrawn.load(); w > 0) {
    spdlog::info(
        "sepadjd: {} label(s) withdrawn: rays that missed their targets by more than "
        "correspondence.max_ray_residual_ratio ({}) x the median (a target or a glint standing "
        "in for one whose own image was missing); those sets were solved without them",
        w, cell.correspondence.max_ray_residual_ratio);
  }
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
  // Logs go to stderr, which systemd gives to the journal.
  spdlog::set_default_logger(spdlog::stderr_color_mt("sepadjd"));
  CLI::App app{"sepadjd: real-time 3D measurement service"};
  sepadj::Args args;
  app.add_option("--config", args.config_path, "cell file")->capture_default_str();
  app.add_option("--check-config", args.check_path, "validate FILE and exit");
  app.add_option("--recording", args.recording,
                 "play every camera from this recording (camera of the same id)")
      ->check(CLI::ExistingDirectory);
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
