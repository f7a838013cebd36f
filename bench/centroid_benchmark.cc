// Benchmarks of the centroiding stage (core/detect/centroid_detector.h).
//
// BM_Detect/W/H/TARGETS: a full-frame pass (background, runs, components,
//   filters, centres) over a Mono8 frame of W x H with TARGETS 6-12 px
//   targets (6-10 px for 1000 on 1 MPix; core/sim target field, peak SNR
//   ~ 50), single thread. Manual time: the Detect() call alone, from the
//   frame in memory ("cold"). Each iteration also times, apart and never as
//   Time, a memcpy of the same frame and cv::threshold +
//   cv::connectedComponentsWithStats on it, and every timed operation
//   starts from the same state of the caches, so that the ratios compare
//   like with like: cold, everything evicted just before by reading a
//   buffer larger than the last-level cache (the frame in memory, as a
//   driver's DMA leaves it, and the detector's own workspace and code out
//   of the caches, as after the rest of a frame set's work); warm, the
//   frame read just before (in the caches, as a frame the kernel has just
//   copied out of a socket). The copy's destination is read with it.
//   (Not clflush: on the machine of 2026-12-22 a flush of 1 MB, even of an
//   unrelated buffer, slowed the next Detect on a cached frame by ~60 % for
//   milliseconds.)
//     memcpy_us          cold copy of the same frame (mean)
//     ratio_to_memcpy    Detect / memcpy, both cold; the DESIGN.md goal is <= 3
//     warm_us, warm_memcpy_us, warm_ratio_to_memcpy: the same, both warm
//     opencv_us          OpenCV's threshold + labelling, cold (mean)
//     ratio_to_opencv    Detect / OpenCV (which does no sub-pixel measurement)
//     targets            detections per frame (must equal TARGETS)
//     cpu_us, cpu_ratio_to_memcpy, cpu_ratio_to_opencv, warm_cpu_ratio_to_memcpy:
//                        the same from this thread's CPU time (each interval
//                        holds only its own operation's CPU time, so robust
//                        to a loaded machine)
//   OpenCV runs single-threaded (cv::setNumThreads(0)), like the detector.
//   (Until 2026-12-22 the copy ran cold and Detect right after it, on the
//   frame the copy had just brought into the caches: ratios from before
//   then favour the detector.)
// BM_Detect16/W/H/TARGETS: the same frame field in Mono16 (12 bits),
//   memcpy of the 16-bit frame (OpenCV's labelling needs an 8-bit image:
//   not timed here).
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
#include <ctime>
#include <map>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgproc.hpp>
#include <tuple>
#include <type_traits>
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

const Frame& GetFrame(int width, int height, int targets, bool mono16 = false) {
  static std::map<std::tuple<int, int, int, bool>, Frame> cache;
  auto key = std::make_tuple(width, height, targets, mono16);
  auto it = cache.find(key);
  if (it != cache.end()) return it->second;
  TargetFieldOptions fo;
  fo.width = width;
  fo.height = height;
  fo.targets = targets;
  fo.seed = 7;
  // 1000 targets of up to 12 px do not fit 1 MPix with the field's margins:
  // 6-10 px there.
  if (targets >= 1000 && static_cast<double>(width) * height < 2e6) fo.max_diameter_px = 10;
  Result<TargetField> field = MakeTargetField(fo);
  if (!field.ok()) {
    std::fprintf(stderr, "%s\n", field.error().message.c_str());
    std::abort();
  }
  RenderOptions o;
  o.background_e = 100;
  o.full_well_e = 4000;
  if (mono16) {
    o.format = PixelFormat::kMono16;
    o.bit_depth = 12;
  }
  Result<RenderedScene> r = Render(field->camera, field->scene, o);
  if (!r.ok()) std::abort();
  Frame f{std::move(r->frame), std::move(r->truth), targets};
  return cache.emplace(key, std::move(f)).first->second;
}

using Clock = std::chrono::steady_clock;

double Seconds(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double>(b - a).count();
}

// This thread's CPU time (s): not inflated when the thread waits for a core
// on a loaded machine, unlike the wall time.
double ThreadCpuSeconds() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) + 1e-9 * static_cast<double>(t.tv_nsec);
}

struct NoReference {};

// Every line of [p, p + bytes) read: in the caches, as far as they hold it.
void Touch(const void* p, size_t bytes) {
  const volatile unsigned char* c = static_cast<const volatile unsigned char*>(p);
  unsigned sum = 0;
  for (size_t i = 0; i < bytes; i += 64) sum += c[i];
  benchmark::DoNotOptimize(sum);
}

// The caches emptied of everything else: a buffer larger than the
// last-level cache (64 MiB; 48 MiB L3 on the machines measured) read.
void EvictCaches() {
  static const std::vector<uint8_t> traffic(64u << 20, 1);
  Touch(traffic.data(), traffic.size());
}

// One timed operation: wall and thread CPU seconds added to `wall`, `cpu`.
template <class F>
auto Timed(double* wall, double* cpu, F&& f) {
  const double ta = ThreadCpuSeconds();
  const auto a = Clock::now();
  auto r = f();
  benchmark::ClobberMemory();
  const auto b = Clock::now();
  *cpu += ThreadCpuSeconds() - ta;
  *wall += Seconds(a, b);
  return r;
}

// Runs `work` per iteration (manual time: cold) beside a copy of the frame
// and, when given, `reference` (OpenCV), each from the same state of the
// frame (see the top of the file), and reports the ratios.
template <class Work, class Reference>
void Measure(benchmark::State& state, const Frame& f, Work&& work, Reference&& reference) {
  constexpr bool kReference = !std::is_same_v<std::decay_t<Reference>, NoReference>;
  const bool mono16 = f.frame.format == PixelFormat::kMono16;
  const size_t bytes = mono16 ? f.frame.mono16.size() * 2 : f.frame.mono8.size();
  const void* source = mono16 ? static_cast<const void*>(f.frame.mono16.data())
                              : static_cast<const void*>(f.frame.mono8.data());
  std::vector<uint8_t> copy(bytes, 1);
  const auto copy_frame = [&] {
    std::memcpy(copy.data(), source, bytes);
    return 0;
  };
  double memcpy_s = 0, work_s = 0, reference_s = 0, warm_memcpy_s = 0, warm_work_s = 0;
  double memcpy_cpu = 0, work_cpu = 0, reference_cpu = 0, warm_memcpy_cpu = 0, warm_work_cpu = 0;
  int detected = 0;
  for (auto _ : state) {
    EvictCaches();
    Timed(&memcpy_s, &memcpy_cpu, copy_frame);
    EvictCaches();
    const double before = work_s;
    detected = Timed(&work_s, &work_cpu, work);
    state.SetIterationTime(work_s - before);
    Touch(source, bytes), Touch(copy.data(), bytes);
    Timed(&warm_memcpy_s, &warm_memcpy_cpu, copy_frame);
    Touch(source, bytes);
    Timed(&warm_work_s, &warm_work_cpu, work);
    if constexpr (kReference) {
      EvictCaches();
      Timed(&reference_s, &reference_cpu, reference);
    }
  }
  benchmark::DoNotOptimize(copy.data());
  const double n = static_cast<double>(state.iterations());
  state.counters["memcpy_us"] = 1e6 * memcpy_s / n;
  state.counters["ratio_to_memcpy"] = work_s / memcpy_s;
  state.counters["cpu_us"] = 1e6 * work_cpu / n;
  state.counters["cpu_ratio_to_memcpy"] = work_cpu / memcpy_cpu;
  state.counters["warm_us"] = 1e6 * warm_work_s / n;
  state.counters["warm_memcpy_us"] = 1e6 * warm_memcpy_s / n;
  state.counters["warm_ratio_to_memcpy"] = warm_work_s / warm_memcpy_s;
  state.counters["warm_cpu_ratio_to_memcpy"] = warm_work_cpu / warm_memcpy_cpu;
  if (kReference) {
    state.counters["opencv_us"] = 1e6 * reference_s / n;
    state.counters["ratio_to_opencv"] = work_s / reference_s;
    state.counters["cpu_ratio_to_opencv"] = work_cpu / reference_cpu;
  }
  state.counters["targets"] = detected;
}

// OpenCV's threshold + connected components with statistics on the Mono8
// frame at the detector's median threshold; returns the blob count.
class OpenCvLabelling {
 public:
  OpenCvLabelling(const Frame& f, double threshold)
      : image_(f.frame.height, f.frame.width, CV_8UC1, const_cast<uint8_t*>(f.frame.mono8.data())),
        threshold_(threshold) {}
  int operator()() {
    cv::threshold(image_, binary_, threshold_, 255, cv::THRESH_BINARY);
    return cv::connectedComponentsWithStats(binary_, labels_, stats_, centroids_, 8, CV_32S) - 1;
  }

 private:
  cv::Mat image_, binary_, labels_, stats_, centroids_;
  double threshold_;
};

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
  (void)detector.Detect(view);
  OpenCvLabelling opencv(f, detector.summary().threshold_dn);
  Measure(
      state, f,
      [&] {
        (void)detector.Detect(view);
        return detector.summary().accepted;
      },
      opencv);
}

void BM_Detect16(benchmark::State& state) {
  const Frame& f = GetFrame(state.range(0), state.range(1), state.range(2), true);
  CentroidDetector detector = MakeDetector(f);
  const ImageView view = f.frame.view();
  Measure(
      state, f,
      [&] {
        (void)detector.Detect(view);
        return detector.summary().accepted;
      },
      NoReference{});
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
  Measure(
      state, f,
      [&] {
        (void)detector.DetectWindows(view, predictions);
        return detector.summary().accepted;
      },
      NoReference{});
}

void BM_OpenCvThresholdComponents(benchmark::State& state) {
  const Frame& f = GetFrame(state.range(0), state.range(1), state.range(2));
  CentroidDetector detector = MakeDetector(f);
  (void)detector.Detect(f.frame.view());
  OpenCvLabelling opencv(f, detector.summary().threshold_dn);
  Measure(state, f, opencv, NoReference{});
}

void Sizes(benchmark::internal::Benchmark* b) {
  b->Args({1024, 1024, 100})->Args({1024, 1024, 1000});
  b->Args({2448, 2048, 100})->Args({2448, 2048, 1000});
  // A fixed count: each iteration also reads 64 MiB three times to empty
  // the caches (~20 ms), which the manual time does not see.
  b->UseManualTime()->Iterations(100)->Unit(benchmark::kMicrosecond);
}

BENCHMARK(BM_Detect)->Apply(Sizes);
BENCHMARK(BM_Detect16)->Apply(Sizes);
BENCHMARK(BM_DetectWindows)->Apply(Sizes);
BENCHMARK(BM_OpenCvThresholdComponents)->Apply(Sizes);

}  // namespace
}  // namespace sepadj

int main(int argc, char** argv) {
  cv::setNumThreads(0);  // single thread, like the detector
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
