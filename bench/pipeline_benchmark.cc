// The frame-set pipeline (core/pipeline/measurement_pipeline.h) end to end:
// 4 cameras x 1 MPix (1024 x 1024 Mono8) x 102 targets (6 control, 96 on a
// moving part), rendered beforehand (tests/support/rendered_cell.h), one
// frame set per iteration: centroiding on 2 threads, correspondence,
// accelerated separate adjustment warm from the previous set (tolerance
// 1e-7, at most 30 iterations, no time budget), covariances, output.
//
// BM_FrameSet/windowed:W: manual time = Process() per frame set; W = 1:
// tracking (centroiding in windows around the predicted targets, a full
// frame every 10th set), W = 0: every frame in full. Counters:
//   p50_us, p99_us, max_us   latency of Process() over the iterations
//   centroid_us, correspond_us, adjust_us   medians of the stages
//   allocations_per_set      heap allocations inside Process() (goal 0)
//   memcpy_us                copying the 4 frames once (the same run)
//   ratio_to_memcpy          p50 / memcpy
//   measured                 targets measured per set (of 96 on the part)
//
// The DESIGN.md goal (frame set to DDS sample, p99 <= 3 ms on 2 cores)
// adds the sync and the output queue hand-over to this; the publication
// itself runs on the output thread.
//
//   build/release/bench/pipeline_benchmark --benchmark_repetitions=3
//       --benchmark_report_aggregates_only=true
#include <benchmark/benchmark.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <vector>

#include "core/pipeline/measurement_pipeline.h"
#include "tests/support/allocation_counter.h"
#include "tests/support/rendered_cell.h"

namespace sepadj {
namespace {

constexpr int kSets = 24;

struct Scene {
  testing::Cell cell;
  std::vector<testing::FrameSetImages> sets;
};

const Scene& GetScene() {
  static const Scene scene = [] {
    Scene s;
    const testing::CellOptions o = testing::BenchmarkCellOptions();
    s.cell = testing::MakeCell(o);
    for (int k = 0; k < kSets; ++k) s.sets.push_back(testing::RenderCell(s.cell, k, 500 + k));
    return s;
  }();
  return scene;
}

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0 : v[v.size() / 2];
}

void BM_FrameSet(benchmark::State& state) {
  const Scene& scene = GetScene();
  PipelineOptions options;
  options.adjustment.method = Method::kAccelerated;
  options.adjustment.phi_tolerance = 1e-7;
  options.adjustment.max_iterations = 30;
  options.match.gate_px = 4;
  options.threads = 2;
  options.windowed = state.range(0) != 0;
  auto created = MeasurementPipeline::Create(scene.cell.cameras, scene.cell.targets, options);
  if (!created.ok()) {
    state.SkipWithError(created.error().message.c_str());
    return;
  }
  MeasurementPipeline& pipeline = **created;
  std::vector<std::vector<CameraImage>> images(kSets);
  for (int k = 0; k < kSets; ++k) {
    for (const RenderedFrame& f : scene.sets[k].frames) images[k].push_back({true, f.view(), 0});
  }
  // Warm-up: the first set starts from the nominal coordinates; then the
  // sequence is played forwards and backwards so that the part keeps
  // moving by one step per set.
  pipeline.Process(images[0], 0, 0);
  const long withdrawn_before = pipeline.withdrawn_labels();
  std::vector<double> total, centroid, correspond, adjust;
  long allocations = 0;
  int measured = 0;
  uint64_t n = 0;
  for (auto _ : state) {
    const int period = 2 * (kSets - 1);
    const int phase = static_cast<int>((n + 1) % period);
    const int k = phase < kSets ? phase : period - phase;
    const auto t0 = std::chrono::steady_clock::now();
    test_support::AllocationScope scope;
    const output::FrameOutput& out = pipeline.Process(images[k], n, 0);
    const long allocated = scope.count();
    const auto t1 = std::chrono::steady_clock::now();
    const double us = std::chrono::duration<double, std::micro>(t1 - t0).count();
    state.SetIterationTime(us * 1e-6);
    allocations += allocated;
    total.push_back(us);
    centroid.push_back(out.solver.latency.centroid);
    correspond.push_back(out.solver.latency.correspond);
    adjust.push_back(out.solver.latency.adjust);
    measured = 0;
    for (const output::TargetOutput& t : out.targets) {
      measured += (t.flags & output::kTargetMeasured) && !(t.flags & output::kTargetControl);
    }
    ++n;
  }
  // The reference in the same run: copying the 4 frames.
  std::vector<uint8_t> copy(1024 * 1024);
  std::vector<double> memcpy_us;
  for (int r = 0; r < 50; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    for (const RenderedFrame& f : scene.sets[r % kSets].frames) {
      std::memcpy(copy.data(), f.mono8.data(), f.mono8.size());
    }
    benchmark::DoNotOptimize(copy.data());
    memcpy_us.push_back(
        std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count());
  }
  std::vector<double> sorted = total;
  std::sort(sorted.begin(), sorted.end());
  const auto at = [&](double p) {
    return sorted[std::min(sorted.size() - 1, static_cast<size_t>(p * sorted.size()))];
  };
  state.counters["p50_us"] = at(0.5);
  state.counters["p99_us"] = at(0.99);
  state.counters["max_us"] = sorted.back();
  state.counters["centroid_us"] = Median(centroid);
  state.counters["correspond_us"] = Median(correspond);
  state.counters["adjust_us"] = Median(adjust);
  state.counters["allocations_per_set"] = static_cast<double>(allocations) / n;
  state.counters["memcpy_us"] = Median(memcpy_us);
  state.counters["ratio_to_memcpy"] = at(0.5) / Median(memcpy_us);
  state.counters["measured"] = measured;
  // Labels whose rays missed their targets (each costs the set a second
  // solve; MeasurementPipeline, max_ray_residual_ratio).
  state.counters["withdrawn_per_set"] =
      static_cast<double>(pipeline.withdrawn_labels() - withdrawn_before) / n;
}
BENCHMARK(BM_FrameSet)
    ->ArgName("windowed")
    ->Arg(0)
    ->Arg(1)
    ->UseManualTime()
    ->Unit(benchmark::kMicrosecond)
    ->Iterations(400);

}  // namespace
}  // namespace sepadj

BENCHMARK_MAIN();
