// sepadj replay RECORDING --config CELL.yaml [-o RESULTS.jsonl] [--publish]
//     [--pace recorded|max] [--preload] [--json]
//
// Runs the daemon's pipeline (service::CellRunner: the same sources,
// sync, centroiding, correspondence, adjustment) on a recording, every
// camera of the cell playing the recording's camera of the same id. No
// frame is dropped: the camera threads wait for the pipeline and the
// outputs for the sinks (lossless), so the figures describe every
// recorded frame set. The results file has the daemon's JSON Lines;
// --publish also sends them over DDS with the cell's settings.
// --preload reads the recording into memory first (checked once) and plays
// it from there: the latency figures are then the pipeline's, not the
// disk's.
//
// Progress on a terminal (stderr). At the end a summary: frame sets
// (complete, partial, dropped), per-stage latency (median, p99, max: sync
// is the time a set's first frame waited for the rest and for the
// pipeline — at --pace max it is the backlog; process is the pipeline
// itself, centroiding to output),
// sigma0, each camera's clock offset against its sets' mean capture time,
// and, when the recording has ground truth, the 3D error of every
// measured target (RMS and max, and normalised by its reported standard
// deviations): the cell file's targets by id, new targets (correspondence
// new_targets) by the nearest true target the cell file does not list,
// with the ids that changed target and the new targets near none. --json prints the summary as one
// JSON object instead.
//
// Exit codes: 0 done; 2 bad arguments, configuration or recording; 1 a
// failure while running.
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "daemon/cli/commands.h"
#include "daemon/config/cell_config.h"
#include "daemon/output/cell_sinks.h"
#include "daemon/output/output_queue.h"
#include "daemon/service/cell_runner.h"
#include "drivers/player/ground_truth.h"
#include "drivers/player/recording_info.h"

namespace sepadj::cli {
namespace {

struct ReplayArgs {
  std::string recording;
  std::string config;
  std::string output;
  bool publish = false;
  std::string pace = "max";
  bool preload = false;
  bool json = false;
};

// What the summary needs of each frame set; a sink on the output thread.
class SummarySink final : public output::FrameSink {
 public:
  struct Target {
    int64_t id;
    Eigen::Vector3d xyz;
    Eigen::Matrix3d covariance;
  };
  struct Frame {
    uint64_t sequence = 0;
    uint32_t flags = 0;
    bool converged = false;
    double sigma0 = 0;
    output::StageLatencyUs latency;
    int measured = 0;
    std::vector<Target> targets;  // measured ones
  };

  bool WriteFrame(const output::FrameOutput& f) override {
    Frame frame;
    frame.sequence = f.sequence;
    frame.flags = f.flags;
    frame.converged = f.solver.converged;
    frame.sigma0 = f.solver.sigma0;
    frame.latency = f.solver.latency;
    for (const output::TargetOutput& t : f.targets) {
      if (!(t.flags & output::kTargetMeasured)) continue;
      ++frame.measured;
      frame.targets.push_back({t.id, t.xyz, t.covariance});
    }
    std::lock_guard<std::mutex> lock(mutex_);
    frames_.push_back(std::move(frame));
    return true;
  }
  bool WriteStatus(const output::StatusOutput&) override { return true; }

  size_t count() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return frames_.size();
  }
  std::vector<Frame> Take() {
    std::lock_guard<std::mutex> lock(mutex_);
    return std::move(frames_);
  }

 private:
  mutable std::mutex mutex_;
  std::vector<Frame> frames_;
};

struct Quantiles {
  double median = 0, p99 = 0, max = 0;
};

Quantiles Of(std::vector<double> v) {
  Quantiles q;
  if (v.empty()) return q;
  std::sort(v.begin(), v.end());
  auto at = [&](double p) {
    const size_t k = static_cast<size_t>(std::ceil(p * static_cast<double>(v.size()))) - 1;
    return v[std::min(k, v.size() - 1)];
  };
  q.median = at(0.5);
  q.p99 = at(0.99);
  q.max = v.back();
  return q;
}

nlohmann::json Json(const Quantiles& q) {
  return {{"median", q.median}, {"p99", q.p99}, {"max", q.max}};
}

int RunReplay(const ReplayArgs& args) {
  Result<config::CellConfig> loaded = config::LoadCellConfig(args.config);
  if (!loaded.ok()) {
    std::fprintf(stderr, "%s\n", loaded.error().message.c_str());
    return 2;
  }
  config::CellConfig cell = std::move(loaded.value());
  Result<drivers::RecordingSummary> recording = drivers::SummarizeRecording(args.recording, false);
  if (!recording.ok()) {
    std::fprintf(stderr, "sepadj replay: %s\n", recording.error().message.c_str());
    return 2;
  }
  uint64_t expected = 0;
  for (const config::CameraConfig& c : cell.cameras) {
    const drivers::CameraSummary* found = nullptr;
    for (const drivers::CameraSummary& r : recording->cameras) {
      if (r.camera.id == c.id) found = &r;
    }
    if (found == nullptr) {
      std::fprintf(stderr, "sepadj replay: %s has no camera '%s' (camera of %s)\n",
                   args.recording.c_str(), c.id.c_str(), args.config.c_str());
      return 2;
    }
    expected = std::max(expected, found->frames);
  }

  service::RunnerOptions options;
  options.replay_recording = args.recording;
  options.max_pace = args.pace == "max";
  options.lossless = true;
  options.preload = args.preload;
  Result<std::unique_ptr<service::CellRunner>> created = service::CellRunner::Create(cell, options);
  if (!created.ok()) {
    std::fprintf(stderr, "%s\n", created.error().message.c_str());
    return 2;
  }
  service::CellRunner& runner = **created;

  SummarySink summary;
  Result<output::CellSinks> made = output::MakeCellSinks(cell, args.publish, args.output,
                                                         runner.camera_ids(), runner.max_targets());
  if (!made.ok()) {
    std::fprintf(stderr, "sepadj replay: %s\n", made.error().message.c_str());
    return 2;
  }
  std::vector<output::FrameSink*> sinks = made->sinks();
  sinks.push_back(&summary);
  output::OutputQueueOptions queue_options;
  queue_options.capacity = std::max(cell.outputs.dds.queue_capacity, 16);
  queue_options.max_targets = runner.max_targets();
  queue_options.max_cameras = runner.camera_ids().size();
  output::OutputQueue queue(queue_options, sinks);

  const auto start = std::chrono::steady_clock::now();
  if (Status s = runner.Start([&](const output::FrameOutput& f) { queue.Push(f); }); !s.ok()) {
    std::fprintf(stderr, "sepadj replay: %s\n", s.message().c_str());
    return 1;
  }
  const bool terminal = ::isatty(STDERR_FILENO) != 0;
  while (!runner.finished()) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    if (terminal) {
      const uint64_t done = runner.frame_sets();
      const int width = 40;
      const int filled =
          expected > 0 ? static_cast<int>(width * std::min<double>(1.0, 1.0 * done / expected)) : 0;
      std::fprintf(stderr, "\r[%s%s] %llu / %llu frame sets", std::string(filled, '#').c_str(),
                   std::string(width - filled, ' ').c_str(), static_cast<unsigned long long>(done),
                   static_cast<unsigned long long>(expected));
    }
  }
  if (terminal) std::fprintf(stderr, "\n");
  runner.Stop();
  queue.Stop();
  const double wall_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const SyncStats sync = runner.sync_stats();
  const std::vector<SummarySink::Frame> frames = summary.Take();

  std::vector<double> sync_wait, centroid, correspond, adjust, process, total, sigma0;
  int not_converged = 0, camera_missing = 0, degenerate = 0;
  for (const SummarySink::Frame& f : frames) {
    sync_wait.push_back(f.latency.sync);
    process.push_back(f.latency.total - f.latency.sync);
    centroid.push_back(f.latency.centroid);
    correspond.push_back(f.latency.correspond);
    adjust.push_back(f.latency.adjust);
    total.push_back(f.latency.total);
    sigma0.push_back(f.sigma0);
    not_converged += f.converged ? 0 : 1;
    camera_missing += (f.flags & output::kFrameCameraMissing) ? 1 : 0;
    degenerate += (f.flags & output::kFrameDegenerate) ? 1 : 0;
  }
  nlohmann::json j;
  j["recording"] = args.recording;
  j["frame_sets"] = frames.size();
  j["complete"] = sync.complete;
  j["partial"] = sync.partial;
  j["dropped"] = sync.dropped + sync.evicted;
  j["not_converged"] = not_converged;
  j["camera_missing"] = camera_missing;
  j["degenerate"] = degenerate;
  j["wall_s"] = wall_s;
  j["latency_us"] = {{"sync", Json(Of(sync_wait))},        {"centroid", Json(Of(centroid))},
                     {"correspond", Json(Of(correspond))}, {"adjust", Json(Of(adjust))},
                     {"process", Json(Of(process))},       {"total", Json(Of(total))}};
  j["sigma0_median"] = Of(sigma0).median;
  // Each camera's capture clock against the mean of its frame sets.
  nlohmann::json offsets = nlohmann::json::object();
  for (size_t c = 0; c < runner.camera_ids().size() && c < sync.clock_offset_ns.size(); ++c) {
    offsets[runner.camera_ids()[c]] = sync.clock_offset_ns[c] * 1e-3;
  }
  j["clock_offset_us"] = offsets;
  // Frame sets in which a camera delivered but was taken out of the network
  // (moved, or its observations no longer fit its calibration).
  nlohmann::json out_of_network = nlohmann::json::object();
  const std::vector<service::CameraCounters> counters = runner.Counters();
  for (size_t c = 0; c < runner.camera_ids().size() && c < counters.size(); ++c) {
    if (counters[c].out_of_network_sets > 0) {
      out_of_network[runner.camera_ids()[c]] = counters[c].out_of_network_sets;
    }
  }
  j["out_of_network"] = out_of_network;
  j["sequence_restarts"] = sync.restarts;
  const output::OutputCounters c = queue.counters();
  j["write_failures"] = c.write_failures;

  // Accuracy against the ground truth of a synthetic recording. Targets of
  // the cell file by their id; new targets (ids the pipeline gave) by the
  // nearest true target that the cell file does not list, if within 6
  // reported standard deviations (3D), else counted as unmatched.
  Result<drivers::GroundTruth> truth = drivers::ReadGroundTruth(args.recording);
  if (truth.ok()) {
    std::set<int64_t> cell_ids;
    for (const CellTarget& t : service::TargetsFromCell(cell)) cell_ids.insert(t.id);
    struct Score {
      double sum_sq = 0, worst = 0, chi2 = 0;
      int64_t points = 0, coordinates = 0, beyond3 = 0;
      void Add(const Eigen::Vector3d& e, const Eigen::Matrix3d& covariance) {
        sum_sq += e.squaredNorm();
        worst = std::max(worst, e.norm());
        ++points;
        for (int a = 0; a < 3; ++a) {
          const double sigma = std::sqrt(covariance(a, a));
          if (!(sigma > 0)) continue;
          const double z = e[a] / sigma;
          chi2 += z * z;
          beyond3 += std::abs(z) > 3 ? 1 : 0;
          ++coordinates;
        }
      }
      nlohmann::json Json() const {
        return {{"points", points},
                {"rms_3d", points > 0 ? std::sqrt(sum_sq / points) : 0.0},
                {"max_3d", worst},
                {"normalised_rms", coordinates > 0 ? std::sqrt(chi2 / coordinates) : 0.0},
                {"beyond_3_sigma", beyond3},
                {"coordinates", coordinates}};
      }
    };
    Score known, found;
    int64_t unmatched_frames = 0, unmatched_new = 0, id_changes = 0;
    std::map<int64_t, int64_t> truth_of_new;  // new id -> the true target it was first
    std::set<int64_t> true_targets_found;
    for (const SummarySink::Frame& f : frames) {
      const drivers::GroundTruthFrame* gt = truth->FindSequence(f.sequence);
      if (gt == nullptr) {
        ++unmatched_frames;
        continue;
      }
      for (const SummarySink::Target& t : f.targets) {
        if (cell_ids.count(t.id) != 0) {
          if (const drivers::GroundTruthPoint* p = gt->Find(t.id))
            known.Add(t.xyz - p->xyz, t.covariance);
          continue;
        }
        const drivers::GroundTruthPoint* nearest = nullptr;
        for (const drivers::GroundTruthPoint& p : gt->points) {
          if (cell_ids.count(p.id) != 0) continue;
          if (nearest == nullptr || (p.xyz - t.xyz).norm() < (nearest->xyz - t.xyz).norm()) {
            nearest = &p;
          }
        }
        const double gate = 6 * std::sqrt(t.covariance.trace());
        if (nearest == nullptr || !((nearest->xyz - t.xyz).norm() <= gate)) {
          ++unmatched_new;
          continue;
        }
        found.Add(t.xyz - nearest->xyz, t.covariance);
        true_targets_found.insert(nearest->id);
        auto [it, first] = truth_of_new.emplace(t.id, nearest->id);
        if (!first && it->second != nearest->id) {
          ++id_changes;
          it->second = nearest->id;
        }
      }
    }
    int64_t not_in_cell = 0;
    for (const drivers::GroundTruthTarget& t : truth->targets)
      not_in_cell += cell_ids.count(t.id) == 0;
    j["truth"] = known.Json();
    j["truth"]["frames_without_truth"] = unmatched_frames;
    nlohmann::json n = found.Json();
    n["ids"] = truth_of_new.size();
    n["true_targets"] = true_targets_found.size();
    n["true_targets_not_in_cell"] = not_in_cell;
    n["unmatched"] = unmatched_new;
    n["id_changes"] = id_changes;
    j["truth"]["new_targets"] = n;
  }

  if (args.json) {
    std::printf("%s\n", j.dump().c_str());
  } else {
    std::printf(
        "replayed %zu frame sets from %s in %.2f s (%llu complete, %llu partial, %llu dropped)\n",
        frames.size(), args.recording.c_str(), wall_s,
        static_cast<unsigned long long>(sync.complete),
        static_cast<unsigned long long>(sync.partial),
        static_cast<unsigned long long>(sync.dropped + sync.evicted));
    std::printf("  not converged %d, camera missing %d, degenerate %d\n", not_converged,
                camera_missing, degenerate);
    std::printf("  latency us        median      p99      max\n");
    for (const char* stage : {"sync", "centroid", "correspond", "adjust", "process", "total"}) {
      const nlohmann::json& q = j["latency_us"][stage];
      std::printf("  %-12s %10.1f %8.1f %8.1f\n", stage, q["median"].get<double>(),
                  q["p99"].get<double>(), q["max"].get<double>());
    }
    std::printf("  sigma0 (median) %.3f\n", j["sigma0_median"].get<double>());
    std::printf("  clock offsets (us, against each set's mean):");
    for (const auto& [id, us] : j["clock_offset_us"].items()) {
      std::printf(" %s %+.1f", id.c_str(), us.get<double>());
    }
    std::printf("\n");
    if (!j["out_of_network"].empty()) {
      std::printf("  taken out of the network (moved, or not fitting its calibration):");
      for (const auto& [id, sets] : j["out_of_network"].items()) {
        std::printf(" %s in %llu frame sets", id.c_str(), sets.get<unsigned long long>());
      }
      std::printf("\n");
    }
    if (j.contains("truth")) {
      const nlohmann::json& t = j["truth"];
      std::printf(
          "  against the ground truth: %lld measured points, 3D error RMS %.4f, max %.4f (cell "
          "unit);\n  error / reported sigma: RMS %.2f per coordinate, %lld of %lld beyond 3 "
          "sigma\n",
          static_cast<long long>(t["points"].get<int64_t>()), t["rms_3d"].get<double>(),
          t["max_3d"].get<double>(), t["normalised_rms"].get<double>(),
          static_cast<long long>(t["beyond_3_sigma"].get<int64_t>()),
          static_cast<long long>(t["coordinates"].get<int64_t>()));
      const nlohmann::json& n = t["new_targets"];
      if (n["points"].get<int64_t>() > 0 || n["unmatched"].get<int64_t>() > 0) {
        std::printf(
            "  new targets (not in the cell file): %lld ids on %lld of %lld true targets, %lld "
            "measured points, 3D error RMS %.4f, max %.4f;\n  error / reported sigma: RMS %.2f; "
            "%lld not near a true target, %lld id changes\n",
            static_cast<long long>(n["ids"].get<int64_t>()),
            static_cast<long long>(n["true_targets"].get<int64_t>()),
            static_cast<long long>(n["true_targets_not_in_cell"].get<int64_t>()),
            static_cast<long long>(n["points"].get<int64_t>()), n["rms_3d"].get<double>(),
            n["max_3d"].get<double>(), n["normalised_rms"].get<double>(),
            static_cast<long long>(n["unmatched"].get<int64_t>()),
            static_cast<long long>(n["id_changes"].get<int64_t>()));
      }
    } else {
      std::printf("  no ground truth in this recording: accuracy not scored\n");
    }
  }
  return c.write_failures > 0 ? 1 : 0;
}

void AddReplay(CLI::App& app) {
  auto args = std::make_shared<ReplayArgs>();
  CLI::App* cmd = app.add_subcommand(
      "replay", "Run the daemon's pipeline on a recording and summarise latency and accuracy");
  cmd->add_option("recording", args->recording, "Recording folder")
      ->required()
      ->check(CLI::ExistingDirectory);
  cmd->add_option("--config", args->config, "Cell file (its cameras play the recording)")
      ->required();
  cmd->add_option("-o,--output", args->output, "Results file (JSON Lines, as the daemon's)");
  cmd->add_flag("--publish", args->publish, "Also publish over DDS (the cell's outputs.dds)");
  cmd->add_option("--pace", args->pace, "recorded: at the recorded rate; max: as fast as possible")
      ->check(CLI::IsMember({"recorded", "max"}))
      ->capture_default_str();
  cmd->add_flag("--preload", args->preload,
                "Read the recording into memory first and play it from there (no disk reads "
                "while measuring)");
  cmd->add_flag("--json", args->json, "Print the summary as one JSON object");
  cmd->callback([args] { SetExitCode(RunReplay(*args)); });
}

}  // namespace

SEPADJ_REGISTER_COMMAND(AddReplay);

}  // namespace sepadj::cli
