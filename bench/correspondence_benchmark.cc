// Correspondence per frame set (core/match): 4 cameras (2048 x 1536,
// f 1500-2500 px, ring of 2.2-3 m) x 100 targets in a 0.9 m volume, each
// camera's detections the projections + 0.03 px noise + 10 distractors,
// shuffled.
//
//   BM_CopyDetections          reference: copying the 4 cameras' detections
//                              (440 Detection structs, 76 kB) once
//   BM_KnownTargets            tracking: KnownTargetMatcher::Match in the 4
//                              cameras, the 100 targets at their coordinates
//   BM_NewTargets              acquisition: MultiViewMatcher::Match of the
//                              4 cameras' 110 detections each (100 new
//                              targets found), gates 0.5 px
//   BM_PipelineTracked         ProcessDetections of the measurement pipeline
//                              (known-target matching, the new-target search
//                              on the unused detections, accelerated
//                              adjustment, output); correspond_us and
//                              adjust_us counters: its correspondence and
//                              adjustment stages (medians); argument: bump
//                              detection on (1: the residual judgement after
//                              the solve is in adjust_us) or off (0)
// Counters: targets (matched / found per set), ratio_to_memcpy in the
// matcher benchmarks is computed by hand from the medians (README).
//
//   build/release/bench/correspondence_benchmark --benchmark_repetitions=5
//       --benchmark_report_aggregates_only=true
#include <benchmark/benchmark.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <numeric>
#include <vector>

#include "core/match/known_target_matcher.h"
#include "core/match/multiview_matcher.h"
#include "core/pipeline/measurement_pipeline.h"
#include "core/sim/rng.h"
#include "tests/support/rendered_cell.h"

namespace sepadj {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr int kCameras = 4, kTargets = 100, kControl = 12;

// Looking at the origin, x = z x Z (testing::LookAt with up = -Z).
Rigid3 LookAt(const Eigen::Vector3d& center) {
  return testing::LookAt(center, Eigen::Vector3d::Zero(), -Eigen::Vector3d::UnitZ());
}

struct Scene {
  std::vector<Camera> cameras;
  std::vector<KnownTarget> targets;
  std::vector<std::vector<Detection>> detections;
  std::vector<std::vector<Eigen::Vector2d>> uv;
};

const Scene& GetScene() {
  static const Scene scene = [] {
    Scene s;
    Rng rng(7);
    for (int j = 0; j < kCameras; ++j) {
      Camera c;
      c.id = "cam" + std::to_string(j);
      c.width = 2048;
      c.height = 1536;
      const double f = 1500 + 1000.0 * j / (kCameras - 1);
      c.intrinsics[opencv_index::kFx] = f;
      c.intrinsics[opencv_index::kFy] = f;
      c.intrinsics[opencv_index::kCx] = 1023.5;
      c.intrinsics[opencv_index::kCy] = 767.5;
      c.intrinsics[opencv_index::kK1] = -0.04;
      const double a = 2 * kPi * j / kCameras, r = 2200 + 800.0 * j / (kCameras - 1);
      c.cam_from_world = LookAt(Eigen::Vector3d(r * std::cos(a), r * std::sin(a), 900));
      s.cameras.push_back(c);
    }
    for (int i = 0; i < kTargets + kControl; ++i) {
      const double z = rng.Uniform(-250, 250);  // (z, y, x: core/sim/rng.h)
      const double y = rng.Uniform(-450, 450);
      const double x = rng.Uniform(-450, 450);
      s.targets.push_back({1000 + i, Eigen::Vector3d(x, y, z)});
    }
    for (const Camera& c : s.cameras) {
      std::vector<Detection> d;
      for (const KnownTarget& t : s.targets) {
        Detection det;
        const double nv = rng.Normal(), nu = rng.Normal();  // (rng.h)
        det.uv = *Project(c.intrinsics, c.cam_from_world * t.point_in_world) +
                 Eigen::Vector2d(nu, nv) * 0.03;
        det.sigma_px = Eigen::Vector2d::Constant(0.03);
        d.push_back(det);
      }
      for (int x = 0; x < 10; ++x) {
        Detection det;
        const double v = rng.Uniform(2, c.height - 3), u = rng.Uniform(2, c.width - 3);
        det.uv = Eigen::Vector2d(u, v);
        det.sigma_px = Eigen::Vector2d::Constant(0.03);
        d.push_back(det);
      }
      for (size_t a = d.size(); a > 1; --a) {
        std::swap(d[a - 1], d[static_cast<size_t>(rng.Uniform() * a)]);
      }
      std::vector<Eigen::Vector2d> uv;
      for (const Detection& det : d) uv.push_back(det.uv);
      s.detections.push_back(d);
      s.uv.push_back(uv);
    }
    return s;
  }();
  return scene;
}

void BM_CopyDetections(benchmark::State& state) {
  const Scene& s = GetScene();
  std::vector<std::vector<Detection>> copy = s.detections;
  for (auto _ : state) {
    for (int j = 0; j < kCameras; ++j) {
      std::copy(s.detections[j].begin(), s.detections[j].end(), copy[j].begin());
    }
    benchmark::DoNotOptimize(copy[0].data());
    benchmark::ClobberMemory();
  }
}
BENCHMARK(BM_CopyDetections);

void BM_KnownTargets(benchmark::State& state) {
  const Scene& s = GetScene();
  MatchOptions o;
  o.gate_px = 2;
  std::vector<KnownTargetMatcher> m;
  for (int j = 0; j < kCameras; ++j) {
    m.push_back(KnownTargetMatcher::Create(o, kTargets + kControl, 1024).value());
  }
  int matched = 0;
  for (auto _ : state) {
    matched = 0;
    for (int j = 0; j < kCameras; ++j) {
      const Camera& c = s.cameras[j];
      (void)m[j].Match(c.intrinsics, c.cam_from_world, c.width, c.height, s.targets, s.uv[j]);
      matched += static_cast<int>(m[j].matches().size());
    }
    benchmark::DoNotOptimize(matched);
  }
  state.counters["targets"] = matched;
}
BENCHMARK(BM_KnownTargets);

void BM_NewTargets(benchmark::State& state) {
  const Scene& s = GetScene();
  MultiViewOptions o;
  o.epipolar_gate_px = 0.5;
  o.reprojection_gate_px = 0.5;
  MultiViewMatcher m = MultiViewMatcher::Create(o, kCameras, 1024, 4096, 256).value();
  std::vector<MultiViewCamera> cams(kCameras);
  std::vector<std::vector<Eigen::Vector2d>> sigma(kCameras);
  for (int j = 0; j < kCameras; ++j) {
    const Camera& c = s.cameras[j];
    sigma[j].assign(s.uv[j].size(), Eigen::Vector2d::Constant(0.03));
    cams[j] = {&c.intrinsics, c.cam_from_world, c.width, c.height, true, s.uv[j], sigma[j]};
  }
  for (auto _ : state) {
    (void)m.Match(cams);
    benchmark::DoNotOptimize(m.targets());
  }
  state.counters["targets"] = m.targets();
  state.counters["hypotheses"] = m.summary().hypotheses;
}
BENCHMARK(BM_NewTargets);

void BM_PipelineTracked(benchmark::State& state) {
  const Scene& s = GetScene();
  std::vector<CellTarget> cell;
  for (int i = 0; i < kTargets + kControl; ++i) {
    CellTarget t;
    t.id = s.targets[i].id;
    t.xyz = s.targets[i].point_in_world;
    t.control = i < kControl;
    cell.push_back(t);
  }
  PipelineOptions o;
  o.adjustment.method = Method::kAccelerated;
  o.adjustment.max_iterations = 30;
  o.adjustment.phi_tolerance = 1e-7;
  o.match.gate_px = 2;
  o.multiview.epipolar_gate_px = 0.5;
  o.multiview.reprojection_gate_px = 0.5;
  o.threads = 1;
  o.bump.enabled = state.range(0) != 0;
  auto p = MeasurementPipeline::Create(s.cameras, cell, o).value();
  std::vector<CameraDetections> in;
  for (int j = 0; j < kCameras; ++j) in.push_back({true, s.detections[j]});
  for (int k = 0; k < 3; ++k) p->ProcessDetections(in, k, 0);
  std::vector<double> correspond, adjust;
  correspond.reserve(static_cast<size_t>(state.max_iterations));
  adjust.reserve(static_cast<size_t>(state.max_iterations));
  uint64_t k = 3;
  for (auto _ : state) {
    const output::FrameOutput& f = p->ProcessDetections(in, k++, 0);
    correspond.push_back(f.solver.latency.correspond);
    adjust.push_back(f.solver.latency.adjust);
  }
  for (auto* v : {&correspond, &adjust}) {
    std::nth_element(v->begin(), v->begin() + v->size() / 2, v->end());
  }
  state.counters["correspond_us"] = correspond[correspond.size() / 2];
  state.counters["adjust_us"] = adjust[adjust.size() / 2];
}
BENCHMARK(BM_PipelineTracked)->Arg(1)->Arg(0);

}  // namespace
}  // namespace sepadj

BENCHMARK_MAIN();
