// The daemon's whole path, replayed as fast as it goes: a recording of 4
// cameras x 1 MPix (1024 x 1024 Mono8) x 102 targets (6 control, 96 on a
// moving part) played by the player sources (looping, timestamps keep
// increasing), frame-set sync, the measurement pipeline (centroiding on 2
// threads, correspondence, accelerated separate adjustment warm-started),
// the output queue and the DDS publisher (Cyclone, loopback profile), and
// a DDS subscriber in this process that takes every TargetFrame sample.
// service::CellRunner as sepadjd runs it, with the cameras waiting rather
// than dropping (lossless) so that every frame set goes through.
//
// BM_EndToEnd/dds:D/preload:P (one iteration = kSets frame sets after
// kWarmup). D = 1: published over DDS and taken by the subscriber; D = 0:
// the output thread's sink only notes the time (the path without DDS).
// P = 0: the players read each frame from its file and check its CRC
// (sepadj replay); P = 1: each player reads its pass into memory at start
// and lends the frames from there without a copy (sepadj replay
// --preload), as a camera driver lends its buffers: the cores are then the
// pipeline's, as with cameras. Counters:
//   sets_per_s               frame sets processed per second (wall)
//   p50_ms, p99_ms, max_ms   latency from the complete frame set (the sync
//                            hands it to the pipeline) to the DDS sample
//                            taken by the subscriber (D = 0: to the sink)
//   process_p50_ms, process_p99_ms   of that, the pipeline's Process()
//   received, dropped        samples taken; frames the output queue dropped
//   allocations_per_set      heap allocations of the whole process per set
//                            (every thread: players, pipeline, output,
//                            Cyclone's writer and its threads, which in this
//                            process also serve the reader), less the
//                            subscriber's own decoding on this thread
//   subscriber_allocations_per_set   that decoding (the harness)
//   pipeline_allocations_per_set   those made on the pipeline thread (the
//                            sync, Process, the hand-over to the queue)
//   memcpy_ms                copying the 4 frames of a set once, same run
//   measured                 part targets measured per set (of 96)
//
// The latency is measured in this process on one steady clock: complete
// set = the pipeline thread's time when the output is handed over minus the
// pipeline's own time for it; sample = when Take() returned it.
//
//   build/release/bench/end_to_end_benchmark --benchmark_repetitions=3
//       --benchmark_report_aggregates_only=true
// and as sepadjd runs under the unit's real-time drop-in:
//   chrt -f 20 build/release/bench/end_to_end_benchmark ...
#include <benchmark/benchmark.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <thread>
#include <vector>

#include "core/common/thread_role.h"
#include "daemon/config/cell_config.h"
#include "daemon/dds/cyclone_profile.h"
#include "daemon/dds/dds_subscriber.h"
#include "daemon/output/cell_sinks.h"
#include "daemon/output/output_queue.h"
#include "daemon/service/cell_runner.h"
#include "tests/support/allocation_counter.h"
#include "tests/support/rendered_recording.h"

namespace sepadj {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

constexpr int kDistinct = 24;  // rendered part positions
constexpr int kWarmup = 30;
constexpr int kSets = 1000;
constexpr int kMaxSequence = 1 << 16;

int64_t NowNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now().time_since_epoch())
      .count();
}

// The recording's directory once written (removed at exit).
std::filesystem::path g_recording_dir;

struct Recording {
  testing::Cell cell;
  fs::path dir;
  std::string yaml;
};

const Recording& GetRecording() {
  static const Recording r = [] {
    Recording rec;
    const testing::CellOptions o = testing::BenchmarkCellOptions();
    rec.cell = testing::MakeCell(o);
    rec.dir = fs::temp_directory_path() / ("sepadj_e2e_bench_" + std::to_string(::getpid()));
    g_recording_dir = rec.dir;
    testing::RecordingOptions ro;
    ro.rate_hz = 30;
    ro.distinct = kDistinct;
    // One ping-pong period: looped, the part keeps moving one step per set.
    testing::WriteCellRecording(rec.cell, 2 * (kDistinct - 1), rec.dir.string(), ro);
    std::string y = testing::CellYaml(
        rec.cell, rec.dir.string(), "max", 0.01, nullptr,
        "detection: {max_diameter_px: 30}\n"
        "solver: {method: accelerated, max_iterations: 30, time_budget_us: 0, tolerance: 1.0e-7, "
        "datum: control}\n"
        "sync: {mode: timestamp, tolerance_us: 1000, max_wait_ms: 100, incomplete: partial, "
        "min_cameras: 2}\n"
        "outputs:\n"
        "  dds: {enabled: true, domain: 88, topic_prefix: sepadjbench_, profile: " +
            dds::LoopbackProfilePath(SEPADJ_SOURCE_DIR) + ", queue_capacity: 64}\n");
    // The part's targets, at their nominal (t = 0) coordinates, as the cell
    // file lists them (CellYaml writes the control only).
    y += "targets:\n  diameter: " + std::to_string(rec.cell.targets.back().diameter) +
         "\n  points:\n";
    for (const CellTarget& t : rec.cell.targets) {
      if (t.control) continue;
      char line[160];
      std::snprintf(line, sizeof line, "    - {id: %lld, xyz: [%.17g, %.17g, %.17g]}\n",
                    static_cast<long long>(t.id), t.xyz[0], t.xyz[1], t.xyz[2]);
      y += line;
    }
    // Every camera plays its recording in a loop.
    for (size_t at = 0; (at = y.find(", pace: max}", at)) != std::string::npos;) {
      y.replace(at, 12, ", pace: max, loop: true}");
      at += 12;
    }
    rec.yaml = y;
    return rec;
  }();
  return r;
}

// dds:0: the output thread's sink, noting when each frame reached it.
class TimingSink final : public output::FrameSink {
 public:
  explicit TimingSink(std::vector<int64_t>* received_ns) : received_ns_(received_ns) {}
  bool WriteFrame(const output::FrameOutput& frame) override {
    if (frame.sequence < received_ns_->size()) (*received_ns_)[frame.sequence] = NowNs();
    count_.fetch_add(1, std::memory_order_release);
    return true;
  }
  bool WriteStatus(const output::StatusOutput&) override { return true; }
  int count() const { return count_.load(std::memory_order_acquire); }

 private:
  std::vector<int64_t>* received_ns_;
  std::atomic<int> count_{0};
};

double At(std::vector<double> v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(p * static_cast<double>(v.size())))];
}

void BM_EndToEnd(benchmark::State& state) {
  const Recording& rec = GetRecording();
  auto cell = config::ParseCellConfig(rec.yaml, "bench.yaml", rec.dir.string());
  if (!cell.ok()) {
    state.SkipWithError(cell.error().message.c_str());
    return;
  }
  if (Status s = dds::UseCycloneProfile(cell->outputs.dds.profile); !s.ok()) {
    state.SkipWithError(s.message().c_str());
    return;
  }
  const bool with_dds = state.range(0) != 0;
  // By processing index n (the recording's sequence numbers repeat with
  // the loop): when set n was complete, when its sample was taken.
  std::vector<int64_t> complete_ns(kMaxSequence, 0), received_ns(kMaxSequence, 0);
  std::vector<float> process_us(kMaxSequence, 0);

  // The subscriber first, so that it has matched before the first sample.
  std::unique_ptr<dds::DdsSubscriber> subscriber;
  if (with_dds) {
    auto created = dds::DdsSubscriber::Create(cell->outputs.dds, dds::Topic::kTargets);
    if (!created.ok()) {
      state.SkipWithError(created.error().message.c_str());
      return;
    }
    subscriber = std::move(created.value());
  }
  std::vector<std::string> ids;
  for (const config::CameraConfig& c : cell->cameras) ids.push_back(c.id);
  auto sinks = output::MakeCellSinks(*cell, with_dds, "", ids, rec.cell.targets.size());
  if (!sinks.ok()) {
    state.SkipWithError(sinks.error().message.c_str());
    return;
  }
  TimingSink timing(&received_ns);
  std::vector<output::FrameSink*> sink_list = sinks->sinks();
  if (!with_dds) sink_list = {&timing};
  output::OutputQueueOptions qo;
  qo.capacity = cell->outputs.dds.queue_capacity;
  qo.max_targets = rec.cell.targets.size();
  qo.max_cameras = ids.size();
  output::OutputQueue queue(qo, sink_list);
  const auto matched_by = Clock::now() + std::chrono::seconds(10);
  while (subscriber && subscriber->MatchedWriters() == 0 && Clock::now() < matched_by) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }

  service::RunnerOptions ro;
  ro.max_pace = true;
  ro.lossless = true;
  ro.preload = state.range(1) != 0;
  auto runner = service::CellRunner::Create(*cell, ro);
  if (!runner.ok()) {
    state.SkipWithError(runner.error().message.c_str());
    return;
  }

  std::atomic<int> processed{0};
  std::atomic<long> measured_sum{0};  // part targets measured, after the warm-up
  std::atomic<long> pipeline_allocations{0};
  long allocations_at_warmup = 0, pipeline_at_warmup = 0;
  int64_t warm_start_ns = 0;
  test_support::AllocationScope all_threads;

  // The output's sequence is rewritten to the processing index, so that
  // the subscriber can match each sample to its set across loop passes.
  output::FrameOutput renumbered;
  // Allocations on the pipeline thread from one hand-over to the next:
  // the sync, Process and the hand-over itself.
  long thread_count_at_last = 0;
  Status started = (*runner)->Start([&](const output::FrameOutput& frame) {
    const int n = processed.load(std::memory_order_relaxed);
    const long now_thread = test_support::ThreadAllocations();
    if (n > kWarmup) pipeline_allocations += now_thread - thread_count_at_last;
    thread_count_at_last = now_thread;
    if (n < kMaxSequence) {
      const float own_us = frame.solver.latency.total - frame.solver.latency.sync;
      complete_ns[n] = NowNs() - static_cast<int64_t>(own_us * 1e3f);
      process_us[n] = own_us;
    }
    int part_measured = 0;
    for (const output::TargetOutput& t : frame.targets) {
      part_measured += (t.flags & output::kTargetMeasured) && !(t.flags & output::kTargetControl);
    }
    if (n >= kWarmup) measured_sum.fetch_add(part_measured, std::memory_order_relaxed);
    renumbered = frame;  // within the reserved sizes after the first set
    renumbered.sequence = static_cast<uint64_t>(n);
    queue.TryPush(renumbered);
    processed.store(n + 1, std::memory_order_release);
  });
  if (!started.ok()) {
    state.SkipWithError(started.message().c_str());
    return;
  }

  std::vector<dds::ReceivedFrame> frames;
  frames.reserve(256);
  int received = 0;
  long main_thread_at_warmup = 0;
  for (auto _ : state) {
    // Until kWarmup + kSets sets are processed and received.
    while (received < kWarmup + kSets) {
      if (subscriber) {
        frames.clear();
        auto taken = subscriber->Take(200'000'000, &frames, nullptr, nullptr);
        const int64_t now = NowNs();
        if (!taken.ok()) {
          state.SkipWithError(taken.error().message.c_str());
          break;
        }
        for (const dds::ReceivedFrame& f : frames) {
          if (f.frame.sequence < static_cast<uint64_t>(kMaxSequence)) {
            received_ns[f.frame.sequence] = now;
          }
          ++received;
        }
        if (*taken == 0 && processed.load() >= kWarmup + kSets + 50) break;  // samples lost
      } else {
        std::this_thread::sleep_for(std::chrono::milliseconds(1));
        received = timing.count();
      }
      if (warm_start_ns == 0 && processed.load() >= kWarmup) {
        warm_start_ns = NowNs();
        allocations_at_warmup = all_threads.count();
        pipeline_at_warmup = pipeline_allocations.load();
        main_thread_at_warmup = test_support::ThreadAllocations();
      }
    }
  }
  const int64_t end_ns = NowNs();
  const int sets_done = processed.load() - kWarmup;
  // The subscriber's (this thread's) decoding is the harness, not the path.
  const long subscriber_allocations = test_support::ThreadAllocations() - main_thread_at_warmup;
  const long allocations = all_threads.count() - allocations_at_warmup - subscriber_allocations;
  const long pipeline = pipeline_allocations.load() - pipeline_at_warmup;
  (*runner)->Stop();
  queue.Stop();

  std::vector<double> latency_ms, own_ms;
  int lost = 0;
  for (int n = kWarmup; n < kWarmup + kSets; ++n) {
    if (received_ns[n] == 0) {
      ++lost;
      continue;
    }
    latency_ms.push_back(static_cast<double>(received_ns[n] - complete_ns[n]) * 1e-6);
    own_ms.push_back(process_us[n] * 1e-3);
  }

  // The reference in the same run: copying a set's 4 frames once.
  const testing::FrameSetImages images = testing::RenderCell(rec.cell, 0, 1);
  std::vector<uint8_t> copy(1024 * 1024);
  std::vector<double> memcpy_ms;
  for (int r = 0; r < 50; ++r) {
    const auto t0 = Clock::now();
    for (const RenderedFrame& f : images.frames) {
      std::memcpy(copy.data(), f.mono8.data(), f.mono8.size());
    }
    benchmark::DoNotOptimize(copy.data());
    memcpy_ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
  }

  state.counters["sets_per_s"] = sets_done / (static_cast<double>(end_ns - warm_start_ns) * 1e-9);
  state.counters["p50_ms"] = At(latency_ms, 0.5);
  state.counters["p99_ms"] = At(latency_ms, 0.99);
  state.counters["max_ms"] = At(latency_ms, 1.0);
  state.counters["process_p50_ms"] = At(own_ms, 0.5);
  state.counters["process_p99_ms"] = At(own_ms, 0.99);
  state.counters["received"] = static_cast<double>(latency_ms.size());
  state.counters["lost"] = lost;
  state.counters["dropped"] = static_cast<double>(queue.counters().dropped);
  state.counters["allocations_per_set"] = static_cast<double>(allocations) / sets_done;
  state.counters["pipeline_allocations_per_set"] = static_cast<double>(pipeline) / sets_done;
  state.counters["subscriber_allocations_per_set"] =
      static_cast<double>(subscriber_allocations) / sets_done;
  state.counters["memcpy_ms"] = At(memcpy_ms, 0.5);
  state.counters["measured"] = static_cast<double>(measured_sum.load()) / sets_done;
}
BENCHMARK(BM_EndToEnd)
    ->ArgNames({"dds", "preload"})
    ->Args({1, 0})
    ->Args({1, 1})
    ->Args({0, 1})
    ->Iterations(1)
    ->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace sepadj

int main(int argc, char** argv) {
  // Under `chrt -f P`: the runner's threads take sepadjd's real-time roles
  // (core/common/thread_role.h); the subscriber (this thread) stays at P.
  sepadj::CaptureSchedulingPlan();
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  std::error_code ignored;
  if (!sepadj::g_recording_dir.empty())
    std::filesystem::remove_all(sepadj::g_recording_dir, ignored);
  return 0;
}
