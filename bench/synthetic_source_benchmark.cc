// Render time of one synthetic frame, beside what it replaces and what it
// cannot beat, in the same run (DESIGN.md):
//   FullRender      core/sim Render(): the whole frame through the renderer
//                   (every pixel's noise, max_edge_px 0.05)
//   SyntheticFrame  SyntheticSource::RenderFrame: a copy of a pre-exposed
//                   background + the target windows (max_edge_px 0.25)
//   FrameCopy       memcpy of the frame's bytes
// The scene is the demo cell's geometry (config/demo.yaml): 1024 x 1024,
// fx 1400, 3 m away, 30 targets of 7-12 px.
//
//   build/release/bench/synthetic_source_benchmark
#include <benchmark/benchmark.h>

#include <cstring>
#include <memory>
#include <vector>

#include "core/geometry/rotation.h"
#include "drivers/synthetic/synthetic_source.h"

namespace sepadj::drivers {
namespace {

SyntheticOptions DemoLikeOptions() {
  SyntheticOptions o;
  o.camera.id = "cam0";
  o.camera.width = 1024;
  o.camera.height = 1024;
  using namespace opencv_index;
  o.camera.intrinsics.model = CameraModel::kOpenCv;
  o.camera.intrinsics[kFx] = 1400;
  o.camera.intrinsics[kFy] = 1400;
  o.camera.intrinsics[kCx] = 511.5;
  o.camera.intrinsics[kCy] = 511.5;
  o.camera.cam_from_world.rotation = RotationFromVector({0, 0.5, 0});
  o.camera.cam_from_world.translation = {0, 0, 3000};
  const Eigen::Vector3d center = o.camera.cam_from_world.Center();
  std::vector<MovingTarget> targets;
  for (int i = 0; i < 30; ++i) {
    const Eigen::Vector3d xyz(-400 + 160.0 * (i % 6), -300 + 150.0 * (i / 6), 50.0 * (i % 3));
    targets.push_back({i + 1, xyz, center - xyz, i < 6 ? 25.0 : 16.0, i >= 6});
  }
  PartMotion motion;
  motion.rotation_deg_per_s = 6;
  motion.oscillation_amplitude = {40, 0, 0};
  motion.oscillation_period_s = 8;
  o.scene = std::make_shared<const MovingScene>(*MovingScene::Create(targets, motion));
  o.signal_e = 2500;
  o.real_time = false;
  return o;
}

void FullRender(benchmark::State& state) {
  const SyntheticOptions o = DemoLikeOptions();
  RenderScene scene;
  std::vector<SceneTargetState> states;
  o.scene->TargetsAt(0, &states);
  for (const SceneTargetState& s : states) {
    scene.targets.push_back({s.id, {s.xyz, s.normal, s.diameter}, o.signal_e, std::nullopt});
  }
  const RenderCamera camera{o.camera.intrinsics, o.camera.cam_from_world, 1024, 1024};
  for (auto _ : state) {
    Result<RenderedScene> r = Render(camera, scene, o.render);
    benchmark::DoNotOptimize(r.ok());
  }
}
BENCHMARK(FullRender)->Unit(benchmark::kMillisecond);

void SyntheticFrame(benchmark::State& state) {
  SyntheticSource source(DemoLikeOptions());
  if (!source.Open().ok()) {
    state.SkipWithError("open failed");
    return;
  }
  std::vector<std::byte> pixels(1024 * 1024);
  SyntheticTruth truth;
  int64_t k = 0;
  for (auto _ : state) {
    source.RenderFrame(k++, pixels.data(), &truth);
    benchmark::DoNotOptimize(pixels.data());
  }
  int rendered = 0;
  for (const SyntheticTargetImage& i : truth.images) rendered += i.rendered;
  state.counters["targets"] = rendered;
}
BENCHMARK(SyntheticFrame)->Unit(benchmark::kMillisecond);

void FrameCopy(benchmark::State& state) {
  std::vector<std::byte> a(1024 * 1024, std::byte{7}), b(1024 * 1024);
  for (auto _ : state) {
    std::memcpy(b.data(), a.data(), a.size());
    benchmark::DoNotOptimize(b.data());
  }
}
BENCHMARK(FrameCopy)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace sepadj::drivers

BENCHMARK_MAIN();
