// Benchmarks of the centroiding stage (core/detect/centroid_detector.h).
//
// BM_Detect/W/H/TARGETS: a full-frame pass (background, runs, components,
//   filters, centres) over a Mono8 frame of W x H with TARGETS 6-12 px
//   targets (core/sim target field, peak SNR ~ 50), single thread. Manual
//   time: the Detect() call alone. Interleaved with it, each iteration also
//   copies the frame with memcpy (timed apart, never counted as Time):
//     memcpy_us          mean time of the copy of the same frame
//     ratio_to_memcpy    Detect / memcpy, the DESIGN.md goal is <= 3
//     targets            detections per frame (must equal TARGETS)
// BM_DetectWindows/W/H/TARGETS: the windowed (tracking) pass with every
//   target predicted, same counters.
// BM_OpenCvThresholdComponents/W/H/TARGETS: cv::threshold at the same
//   threshold + cv::connectedComponentsWithStats (8-connectivity) on the
//   same frame: blob labels and centroids of thresholded blobs only, no
//   sub-pixel measurement (for scale), same counters.
//
//   build/release/bench/centroid_benchmark --benchmark_repetitions=5
//       --benchmark_report_aggregates_only=true  (one command line)
#include <benchmark/benchmark.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <map>
#include <opencv2/imgproc.hpp>
#include <tuple>
#include <vector>

#include "core/detect/centroid_detector.h"
#include "core/sim/target_renderer.h"

namespace sepadj {
namespace {

struct Frame {
  RenderedFrame frame;
  std::vector<TargetTruth> truth;
  int targets = 0;
};

const Frame& GetFrame(int width, int height, int targets) {
  static std::map<std::tuple<int, int, int>, Frame> cache;
  auto key = std::make_tuple(width, height, targets);
  auto it = cache.find(key);
  if (it != cache.end()) return it->second;
  TargetFieldOptions fo;
  fo.width = width;
  fo.height = height;
  fo.targets = targets;
  fo.seed = 7;
  Result<TargetField> field = MakeTargetField(fo);
  if (!field.ok()) {
    std::fprintf(stderr, "%s\n", field.error().message.c_str());
    std::abort();
  }
  RenderOptions o;
  o.background_e = 100;
  o.full_well_e = 4000;
  Result<RenderedScene> r = Render(field->camera, field->scene, o);
  if (!r.ok()) std::abort();
  Frame f{std::move(r->frame), std::move(r->truth), targets};
  return cache.emplace(key, std::move(f)).first->second;
}

using Clock = std::chrono::steady_clock;

double Seconds(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double>(b - a).count();
}

// Runs `work` per iteration (manual time) with an interleaved, separately
// timed memcpy of the frame, and reports the ratio.
template <class Work>
void Measure(benchmark::State& state, const Frame& f, Work&& work) {
  const size_t bytes = f.frame.mono8.size();
  std::vector<uint8_t> copy(bytes, 1);
  double memcpy_s = 0, work_s = 0;
  int detected = 0;
  for (auto _ : state) {
    const auto a = Clock::now();
    std::memcpy(copy.data(), f.frame.mono8.data(), bytes);
    benchmark::ClobberMemory();
    const auto b = Clock::now();
    detected = work();
    const auto c = Clock::now();
    memcpy_s += Seconds(a, b);
    work_s += Seconds(b, c);
    state.SetIterationTime(Seconds(b, c));
  }
  benchmark::DoNotOptimize(copy.data());
  const double n = static_cast<double>(state.iterations());
  state.counters["memcpy_us"] = 1e6 * memcpy_s / n;
  state.counters["ratio_to_memcpy"] = work_s / memcpy_s;
  state.counters["targets"] = detected;
}

CentroidDetector MakeDetector(const Frame& f) {
  Result<CentroidDetector> d =
      CentroidDetector::Create(DetectorOptions{}, f.frame.width, f.frame.height);
  if (!d.ok()) std::abort();
  return std::move(d).value();
}

void BM_Detect(benchmark::State& state) {
  const Frame& f = GetFrame(state.range(0), state.range(1), state.range(2));
  CentroidDetector detector = MakeDetector(f);
  const ImageView view = f.frame.view();
  Measure(state, f, [&] {
    (void)detector.Detect(view);
    return detector.summary().accepted;
  });
}

void BM_DetectWindows(benchmark::State& state) {
  const Frame& f = GetFrame(state.range(0), state.range(1), state.range(2));
  CentroidDetector detector = MakeDetector(f);
  const ImageView view = f.frame.view();
  (void)detector.Detect(view);  // the background of a full-frame pass
  std::vector<Prediction> predictions;
  for (int t = 0; t < f.targets; ++t) {
    Prediction p;
    p.uv = f.truth[t].region_centroid_px;
    p.radius_px = f.truth[t].diameter_px / 2;
    predictions.push_back(p);
  }
  Measure(state, f, [&] {
    (void)detector.DetectWindows(view, predictions);
    return detector.summary().accepted;
  });
}

void BM_OpenCvThresholdComponents(benchmark::State& state) {
  const Frame& f = GetFrame(state.range(0), state.range(1), state.range(2));
  CentroidDetector detector = MakeDetector(f);
  (void)detector.Detect(f.frame.view());
  const double threshold = detector.summary().threshold_dn;
  const cv::Mat image(f.frame.height, f.frame.width, CV_8UC1,
                      const_cast<uint8_t*>(f.frame.mono8.data()));
  cv::Mat binary, labels, stats, centroids;
  Measure(state, f, [&] {
    cv::threshold(image, binary, threshold, 255, cv::THRESH_BINARY);
    return cv::connectedComponentsWithStats(binary, labels, stats, centroids, 8, CV_32S) - 1;
  });
}

void Sizes(benchmark::internal::Benchmark* b) {
  b->Args({1024, 1024, 100})->Args({2448, 2048, 100})->Args({2448, 2048, 1000});
  b->UseManualTime()->Unit(benchmark::kMicrosecond);
}

BENCHMARK(BM_Detect)->Apply(Sizes);
BENCHMARK(BM_DetectWindows)->Apply(Sizes);
BENCHMARK(BM_OpenCvThresholdComponents)->Apply(Sizes);

}  // namespace
}  // namespace sepadj

BENCHMARK_MAIN();
