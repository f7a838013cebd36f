// sepadj listen [--config CELL.yaml] [--domain D] [--prefix P] [--profile XML]
//   [--topic targets|camera_poses|status] [--format table|csv|jsonl]
//   [--reliability reliable|best-effort] [--count N] [--timeout S]
//
// Subscribes to a running daemon's topics and prints what arrives: a live
// table on a terminal (redrawn per frame), or one CSV row per target, or
// one JSON object per sample (output/frame_json.h, the results file's
// format). The DDS settings come from the cell file's outputs.dds when
// --config is given; the flags override them. A profile (from the file or
// --profile) is set as CYCLONEDDS_URI before the participant is created.
//
// Exit codes: 0 when --count samples arrived, or when --timeout ended a run
// without --count; 3 when --timeout expired before --count samples; 2 bad
// arguments or configuration; 1 DDS errors.
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <string>

#include "daemon/cli/commands.h"
#include "daemon/config/cell_config.h"
#include "daemon/dds/cyclone_profile.h"
#include "daemon/dds/dds_subscriber.h"
#include "daemon/output/frame_json.h"

namespace sepadj::cli {
namespace {

struct ListenArgs {
  std::string config_path;
  int domain = -1;
  std::string prefix;
  std::string profile;
  std::string topic = "targets";
  std::string format;  // default: table on a terminal, jsonl otherwise
  std::string reliability;
  int count = 0;         // 0: unlimited
  double timeout_s = 0;  // 0: none
};

void PrintTable(const dds::ReceivedFrame& r, bool terminal) {
  const output::FrameOutput& f = r.frame;
  if (terminal) std::printf("\x1b[H\x1b[2J");
  int measured = 0;
  for (const output::TargetOutput& t : f.targets)
    measured += (t.flags & output::kTargetMeasured) ? 1 : 0;
  std::printf(
      "%s  frame %llu  targets %zu (%d measured)  %s after %u iterations  sigma0 %.4f  "
      "latency %.0f us%s\n",
      r.system_id.c_str(), static_cast<unsigned long long>(f.sequence), f.targets.size(), measured,
      f.solver.converged ? "converged" : "NOT converged", f.solver.iterations, f.solver.sigma0,
      f.solver.latency.total, (f.flags & output::kFrameCameraMissing) ? "  [camera missing]" : "");
  std::printf("%10s %14s %14s %14s %9s %9s %9s %5s %8s %6s\n", "id", "x", "y", "z", "sx", "sy",
              "sz", "rays", "rms_px", "flags");
  for (const output::TargetOutput& t : f.targets) {
    if (t.flags & output::kTargetMeasured) {
      std::printf("%10lld %14.4f %14.4f %14.4f %9.4f %9.4f %9.4f %5u %8.4f %#6x\n",
                  static_cast<long long>(t.id), t.xyz.x(), t.xyz.y(), t.xyz.z(),
                  std::sqrt(t.covariance(0, 0)), std::sqrt(t.covariance(1, 1)),
                  std::sqrt(t.covariance(2, 2)), t.rays, t.rms_px, t.flags);
    } else {
      std::printf("%10lld %14s %14s %14s %9s %9s %9s %5u %8s %#6x\n", static_cast<long long>(t.id),
                  "-", "-", "-", "-", "-", "-", t.rays, "-", t.flags);
    }
  }
  std::printf("\n");
}

void PrintCsvHeader(dds::Topic topic) {
  if (topic == dds::Topic::kTargets) {
    std::printf(
        "system_id,sequence,capture_time_ns,target_id,x,y,z,sx,sy,sz,rays,rms_px,flags,"
        "iterations,converged,sigma0\n");
  } else if (topic == dds::Topic::kCameraPoses) {
    std::printf(
        "system_id,camera_id,sequence,center_x,center_y,center_z,omega_deg,phi_deg,"
        "kappa_deg,sigma_x,sigma_y,sigma_z\n");
  } else {
    std::printf(
        "system_id,time_ns,state,frame_rate_hz,cameras_ok,cameras_lost,frame_sets,"
        "frames_published,frames_dropped,frames_not_converged\n");
  }
}

int RunListen(const ListenArgs& args) {
  config::DdsConfig dds_config;
  if (!args.config_path.empty()) {
    Result<config::CellConfig> cell = config::LoadCellConfig(args.config_path);
    if (!cell.ok()) {
      std::cerr << cell.error().message << "\n";
      return 2;
    }
    dds_config = cell->outputs.dds;
  }
  if (args.domain >= 0) dds_config.domain = args.domain;
  if (!args.prefix.empty()) dds_config.topic_prefix = args.prefix;
  if (!args.profile.empty()) dds_config.profile = args.profile;
  if (!args.reliability.empty()) dds_config.reliability = args.reliability;
  if (Status s = dds::UseCycloneProfile(dds_config.profile); !s.ok()) {
    std::cerr << "sepadj listen: " << s.message() << "\n";
    return 2;
  }
  const dds::Topic topic = args.topic == "targets"        ? dds::Topic::kTargets
                           : args.topic == "camera_poses" ? dds::Topic::kCameraPoses
                                                          : dds::Topic::kStatus;
  Result<std::unique_ptr<dds::DdsSubscriber>> sub = dds::DdsSubscriber::Create(dds_config, topic);
  if (!sub.ok()) {
    std::cerr << "sepadj listen: " << sub.error().message << "\n";
    return 1;
  }
  const bool terminal = ::isatty(STDOUT_FILENO) != 0;
  const std::string format = !args.format.empty() ? args.format : terminal ? "table" : "jsonl";
  if (format == "csv") PrintCsvHeader(topic);
  if (format == "table" && topic != dds::Topic::kTargets) PrintCsvHeader(topic);

  using Clock = std::chrono::steady_clock;
  const Clock::time_point end =
      Clock::now() + std::chrono::microseconds(static_cast<int64_t>(args.timeout_s * 1e6));
  int received = 0;
  std::vector<dds::ReceivedFrame> frames;
  std::vector<dds::ReceivedPose> poses;
  std::vector<dds::ReceivedStatus> statuses;
  while (args.count == 0 || received < args.count) {
    int64_t wait_ns = DDS_SECS(1);
    if (args.timeout_s > 0) {
      const auto left = std::chrono::duration_cast<std::chrono::nanoseconds>(end - Clock::now());
      if (left.count() <= 0) break;
      wait_ns = std::min<int64_t>(wait_ns, left.count());
    }
    frames.clear();
    poses.clear();
    statuses.clear();
    Result<int> n = (*sub)->Take(wait_ns, &frames, &poses, &statuses);
    if (!n.ok()) {
      std::cerr << "sepadj listen: " << n.error().message << "\n";
      return 1;
    }
    auto room = [&] { return args.count == 0 || received < args.count; };
    for (const dds::ReceivedFrame& r : frames) {
      if (!room()) break;
      ++received;
      if (format == "jsonl") {
        std::printf("%s\n", output::FrameToJson(r.system_id, r.frame).dump().c_str());
      } else if (format == "csv") {
        const output::FrameOutput& f = r.frame;
        for (const output::TargetOutput& t : f.targets) {
          std::printf(
              "%s,%llu,%lld,%lld,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%u,%.9g,%u,%u,%d,%.17g\n",
              r.system_id.c_str(), static_cast<unsigned long long>(f.sequence),
              static_cast<long long>(f.capture_time_ns), static_cast<long long>(t.id), t.xyz.x(),
              t.xyz.y(), t.xyz.z(), std::sqrt(t.covariance(0, 0)), std::sqrt(t.covariance(1, 1)),
              std::sqrt(t.covariance(2, 2)), t.rays, t.rms_px, t.flags, f.solver.iterations,
              f.solver.converged ? 1 : 0, f.solver.sigma0);
        }
      } else {
        PrintTable(r, terminal);
      }
    }
    for (const dds::ReceivedPose& r : poses) {
      if (!room()) break;
      ++received;
      if (format == "jsonl") {
        std::printf("%s\n", output::PoseToJson(r.system_id, r.camera_id, r.sequence,
                                               r.capture_time_ns, r.pose)
                                .dump()
                                .c_str());
      } else {
        const output::CameraPoseOutput& p = r.pose;
        std::printf("%s,%s,%llu,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g\n",
                    r.system_id.c_str(), r.camera_id.c_str(),
                    static_cast<unsigned long long>(r.sequence), p.center.x(), p.center.y(),
                    p.center.z(), p.omega_phi_kappa_deg.x(), p.omega_phi_kappa_deg.y(),
                    p.omega_phi_kappa_deg.z(), p.sigma_center.x(), p.sigma_center.y(),
                    p.sigma_center.z());
      }
    }
    for (const dds::ReceivedStatus& r : statuses) {
      if (!room()) break;
      ++received;
      if (format == "jsonl") {
        std::printf("%s\n", output::StatusToJson(r.system_id, r.status).dump().c_str());
      } else {
        const output::StatusOutput& s = r.status;
        std::printf("%s,%lld,%s,%.3f,%u,%u,%llu,%llu,%llu,%llu\n", r.system_id.c_str(),
                    static_cast<long long>(s.time_ns),
                    std::string(output::StateName(s.state)).c_str(), s.frame_rate_hz, r.cameras_ok,
                    r.cameras_lost, static_cast<unsigned long long>(s.frame_sets),
                    static_cast<unsigned long long>(s.frames_published),
                    static_cast<unsigned long long>(s.frames_dropped),
                    static_cast<unsigned long long>(s.frames_not_converged));
      }
    }
    std::fflush(stdout);
  }
  if (args.count > 0 && received < args.count) {
    std::fprintf(stderr, "sepadj listen: timed out after %g s with %d of %d samples\n",
                 args.timeout_s, received, args.count);
    return 3;
  }
  return 0;
}

void AddListen(CLI::App& app) {
  auto args = std::make_shared<ListenArgs>();
  CLI::App* cmd = app.add_subcommand("listen", "Subscribe to a daemon's DDS topics and print them");
  cmd->add_option("--config", args->config_path, "cell file whose outputs.dds to use")
      ->check(CLI::ExistingFile);
  cmd->add_option("--domain", args->domain, "DDS domain id")->check(CLI::Range(0, 232));
  cmd->add_option("--prefix", args->prefix, "topic prefix (default sepadj_)");
  cmd->add_option("--profile", args->profile, "Cyclone DDS XML profile (sets CYCLONEDDS_URI)")
      ->check(CLI::ExistingFile);
  cmd->add_option("--topic", args->topic, "targets | camera_poses | status")
      ->check(CLI::IsMember({"targets", "camera_poses", "status"}))
      ->capture_default_str();
  cmd->add_option("--format", args->format, "table | csv | jsonl (default: table on a terminal)")
      ->check(CLI::IsMember({"table", "csv", "jsonl"}));
  cmd->add_option("--reliability", args->reliability, "reliable | best-effort")
      ->check(CLI::IsMember({"reliable", "best-effort"}));
  cmd->add_option("--count", args->count, "exit after N samples")->check(CLI::NonNegativeNumber);
  cmd->add_option("--timeout", args->timeout_s, "exit after S seconds")
      ->check(CLI::NonNegativeNumber);
  cmd->callback([args] { SetExitCode(RunListen(*args)); });
}

SEPADJ_REGISTER_COMMAND(AddListen);

}  // namespace
}  // namespace sepadj::cli
