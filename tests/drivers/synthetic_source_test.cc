// SyntheticSource: lifecycle, sequence and timestamps, end of stream,
// pacing, no allocation per frame, determinism, and that the centroid
// detector finds every rendered target where the camera model puts it.
#include "drivers/synthetic/synthetic_source.h"

#include <gtest/gtest.h>

#include <chrono>
#include <cstring>

#include "core/detect/centroid_detector.h"
#include "core/geometry/rotation.h"
#include "tests/support/allocation_counter.h"

namespace sepadj::drivers {
namespace {
using std::chrono::milliseconds;
using std::chrono::seconds;

// A 12 x 8 grid of part targets on a plate and four control targets, 1 m
// in front of the camera; 10 mm targets are ~8 px across.
std::shared_ptr<const MovingScene> TestScene() {
  std::vector<MovingTarget> targets;
  for (int row = 0; row < 8; ++row) {
    for (int col = 0; col < 12; ++col) {
      MovingTarget t;
      t.id = row * 12 + col + 1;
      t.xyz = {-330 + 60.0 * col, -210 + 60.0 * row, 20.0 * ((row + col) % 3)};
      t.normal = {0.1 * (col - 6) / 6, 0, -1};  // towards the camera (at z = -1000)
      t.diameter = 10;
      t.on_part = true;
      targets.push_back(t);
    }
  }
  for (int i = 0; i < 4; ++i) {
    targets.push_back(
        {1000 + i, {i % 2 ? 380.0 : -380.0, i / 2 ? 260.0 : -260.0, 0}, {0, 0, -1}, 12, false});
  }
  PartMotion motion;
  motion.rotation_deg_per_s = 3;
  motion.oscillation_amplitude = {20, 0, 0};
  motion.oscillation_period_s = 4;
  Result<MovingScene> scene = MovingScene::Create(std::move(targets), motion);
  EXPECT_TRUE(scene.ok()) << scene.error().message;
  return std::make_shared<const MovingScene>(std::move(*scene));
}

SyntheticOptions TestOptions(const std::string& id = "cam0") {
  SyntheticOptions o;
  o.camera.id = id;
  o.camera.width = 1024;
  o.camera.height = 768;
  using namespace opencv_index;
  o.camera.intrinsics.model = CameraModel::kOpenCv;
  o.camera.intrinsics[kFx] = 800;
  o.camera.intrinsics[kFy] = 800;
  o.camera.intrinsics[kCx] = 511.5;
  o.camera.intrinsics[kCy] = 383.5;
  o.camera.intrinsics[kK1] = -0.05;
  o.camera.cam_from_world.rotation = RotationFromVector({0.02, -0.03, 0.01});
  o.camera.cam_from_world.translation = {5, -3, 1000};
  o.scene = TestScene();
  o.render.psf_sigma_px = 0.8;
  o.render.background_e = 100;
  o.render.read_noise_e = 5;
  o.signal_e = 2500;
  o.frame_rate_hz = 50;
  o.real_time = false;
  o.start_time_ns = 1'000'000'000'000;
  return o;
}

std::unique_ptr<SyntheticSource> Streaming(SyntheticOptions o) {
  auto source = std::make_unique<SyntheticSource>(std::move(o));
  EXPECT_TRUE(source->Open().ok());
  EXPECT_TRUE(source->Start().ok());
  return source;
}

ImageView View(const Frame& f) {
  ImageView v;
  v.data = f.bytes().data();
  v.width = f.width;
  v.height = f.height;
  v.stride_bytes = f.stride_bytes;
  v.format = f.pixel_format == PixelFormat::kMono8 ? ::sepadj::PixelFormat::kMono8
                                                   : ::sepadj::PixelFormat::kMono16;
  v.bit_depth = f.significant_bits;
  return v;
}

TEST(SyntheticSource, Lifecycle) {
  SyntheticSource source(TestOptions());
  EXPECT_EQ(source.spec(), "synthetic:cam0");
  EXPECT_EQ(source.Next(DeadlineIn(milliseconds(10))).kind(), SourceErrorKind::kWrongState);
  ASSERT_TRUE(source.Open().ok());
  EXPECT_EQ(source.description().camera_id, "cam0");
  EXPECT_EQ(source.description().width, 1024);
  EXPECT_EQ(source.description().height, 768);
  EXPECT_EQ(source.description().pixel_format, PixelFormat::kMono8);
  EXPECT_DOUBLE_EQ(source.description().frame_rate_hz, 50);
  CameraSettings refused;
  refused.exposure_us = 100;
  Result<ConfigReport> r = source.Configure(refused);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().message, "synthetic:cam0: a synthetic camera cannot change: exposure_us");
  CameraSettings rate;
  rate.frame_rate_hz = 25;
  ASSERT_TRUE(source.Configure(rate).ok());
  EXPECT_DOUBLE_EQ(source.description().frame_rate_hz, 25);
  ASSERT_TRUE(source.Start().ok());
  FrameResult f = source.Next(DeadlineIn(seconds(5)));
  ASSERT_TRUE(f.ok()) << f.message();
  EXPECT_EQ(f.frame().timestamp_ns, 1'000'000'000'000);
  f.frame().Release();
  ASSERT_TRUE(source.Stop().ok());
  EXPECT_EQ(source.state(), SourceState::kOpen);
  source.Close();
  EXPECT_EQ(source.state(), SourceState::kClosed);
  EXPECT_EQ(source.stats().frames_delivered, 1u);

  SyntheticOptions bad = TestOptions();
  bad.scene = nullptr;
  Result<std::unique_ptr<FrameSource>> made = MakeSyntheticSource(bad);
  ASSERT_FALSE(made.ok());
  EXPECT_EQ(made.error().message, "synthetic camera 'cam0': no scene");
  bad = TestOptions();
  bad.frame_rate_hz = 0;
  EXPECT_EQ(MakeSyntheticSource(bad).error().message,
            "synthetic camera 'cam0': frame_rate_hz 0: must be > 0");
  EXPECT_TRUE(MakeSyntheticSource(TestOptions()).ok());
}

TEST(SyntheticSource, SequencesAndTimestampsAgreeAcrossCameras) {
  SyntheticOptions o1 = TestOptions("cam1");
  o1.camera.cam_from_world.translation.x() += 200;
  o1.seed = 7;
  auto a = Streaming(TestOptions("cam0"));
  auto b = Streaming(o1);
  for (uint64_t k = 0; k < 5; ++k) {
    FrameResult fa = a->Next(DeadlineIn(seconds(5)));
    FrameResult fb = b->Next(DeadlineIn(seconds(5)));
    ASSERT_TRUE(fa.ok() && fb.ok());
    EXPECT_EQ(fa.frame().sequence, k);
    EXPECT_EQ(fb.frame().sequence, k);
    EXPECT_EQ(fa.frame().timestamp_ns, 1'000'000'000'000 + static_cast<int64_t>(k) * 20'000'000);
    EXPECT_EQ(fa.frame().timestamp_ns, fb.frame().timestamp_ns);
    EXPECT_EQ(fa.frame().camera_id, "cam0");
    EXPECT_EQ(fb.frame().camera_id, "cam1");
    EXPECT_EQ(a->last_truth().sequence, k);
    EXPECT_DOUBLE_EQ(a->last_truth().time_s, k / 50.0);
    // The truth is the scene at the frame's time.
    std::vector<SceneTargetState> expected;
    a->options().scene->TargetsAt(k / 50.0, &expected);
    ASSERT_EQ(a->last_truth().targets.size(), expected.size());
    EXPECT_EQ(a->last_truth().targets[7].xyz, expected[7].xyz);
  }
}

TEST(SyntheticSource, EndOfStreamAfterFrames) {
  SyntheticOptions o = TestOptions();
  o.frames = 3;
  auto source = Streaming(o);
  for (int k = 0; k < 3; ++k) ASSERT_TRUE(source->Next(DeadlineIn(seconds(5))).ok());
  FrameResult end = source->Next(DeadlineIn(seconds(5)));
  EXPECT_EQ(end.kind(), SourceErrorKind::kEndOfStream);
  EXPECT_EQ(end.message(), "synthetic:cam0: end of stream after 3 frames");
}

TEST(SyntheticSource, RealTimePacesAndTimesOut) {
  SyntheticOptions o = TestOptions();
  o.real_time = true;
  // Frame 0 due in 3 s: later than the start-up (pre-rendering the noise
  // frames takes ~0.6 s under ASan, more on a loaded machine), checked.
  o.start_time_ns = HostNowNs() + 3'000'000'000;
  auto source = Streaming(o);
  const int64_t before = HostNowNs();
  ASSERT_GT(o.start_time_ns - before, 100'000'000) << "the start-up took longer than the lead";
  FrameResult early = source->Next(DeadlineIn(milliseconds(20)));
  EXPECT_EQ(early.kind(), SourceErrorKind::kTimeout);
  EXPECT_GE(HostNowNs() - before, 19'000'000);
  FrameResult f = source->Next(DeadlineIn(seconds(5)));
  ASSERT_TRUE(f.ok());
  EXPECT_GE(HostNowNs(), o.start_time_ns);
  EXPECT_EQ(f.frame().sequence, 0u);  // the timeout did not skip a frame
  EXPECT_EQ(source->stats().timeouts, 1u);
}

// A consumer far behind a real-time camera gets the newest buffer_count
// frames; the older ones are lost, as with a free-running camera. So is a
// frame for which every buffer is held.
TEST(SyntheticSource, SlowConsumerLosesOldFrames) {
  SyntheticOptions o = TestOptions();
  o.real_time = true;
  o.buffer_count = 4;
  o.start_time_ns = HostNowNs() - 1'000'000'000;  // 50 frames are due
  auto source = Streaming(o);
  FrameResult f = source->Next(DeadlineIn(seconds(5)));
  ASSERT_TRUE(f.ok());
  EXPECT_GE(f.frame().sequence, 47u);
  EXPECT_LE(f.frame().sequence,
            static_cast<uint64_t>((HostNowNs() - o.start_time_ns) / 20'000'000));  // due by now
  EXPECT_EQ(source->stats().frames_lost, f.frame().sequence);
  EXPECT_EQ(f.frame().timestamp_ns,
            o.start_time_ns + static_cast<int64_t>(f.frame().sequence) * 20'000'000);

  SyntheticOptions fast = TestOptions();
  fast.buffer_count = 2;
  auto held = Streaming(fast);
  FrameResult a = held->Next(DeadlineIn(seconds(5)));
  FrameResult b = held->Next(DeadlineIn(seconds(5)));
  ASSERT_TRUE(a.ok() && b.ok());
  FrameResult none = held->Next(DeadlineIn(seconds(5)));
  EXPECT_EQ(none.kind(), SourceErrorKind::kWrongState);
  EXPECT_EQ(none.message(),
            "synthetic:cam0: all 2 frame buffers are held by the consumer; release frames");
  a.frame().Release();
  FrameResult c = held->Next(DeadlineIn(seconds(5)));
  ASSERT_TRUE(c.ok());
  EXPECT_EQ(c.frame().sequence, 3u);  // frame 2 was lost
  EXPECT_EQ(held->stats().frames_lost, 1u);
}

TEST(SyntheticSource, SteadyStreamingAllocatesNothing) {
  auto source = Streaming(TestOptions());
  { FrameResult warm = source->Next(DeadlineIn(seconds(5))); }
  test_support::AllocationScope scope;
  for (int i = 0; i < 20; ++i) {
    FrameResult r = source->Next(DeadlineIn(seconds(5)));
    ASSERT_TRUE(r.ok());
  }
  EXPECT_EQ(scope.count(), 0);
}

TEST(SyntheticSource, SameFrameSameImage) {
  SyntheticSource a(TestOptions()), b(TestOptions());
  ASSERT_TRUE(a.Open().ok() && b.Open().ok());
  const std::size_t bytes = 1024 * 768;
  std::vector<std::byte> x(bytes), y(bytes), z(bytes);
  SyntheticTruth truth;
  a.RenderFrame(6, x.data(), &truth);
  b.RenderFrame(6, y.data(), &truth);
  b.RenderFrame(7, z.data(), &truth);
  EXPECT_EQ(std::memcmp(x.data(), y.data(), bytes), 0);
  EXPECT_NE(std::memcmp(x.data(), z.data(), bytes), 0);
}

// The fast path against the slow obvious reference: without noise, a frame
// equals the full renderer's (core/sim Render(), rim edges 0.05 px), in
// 16-bit, to within 0.3% of the peak (measured: 79 DN of ~41000 at this
// source's 0.25 px rim edges, 3 DN at 0.05: the midpoint rule's O(edge^2)
// error, spread evenly around each rim), and the centroids of the two
// frames agree to 0.001 px (measured: 0.0002). A window misplaced by a
// pixel, a lost target or a wrong gain fails both by far.
TEST(SyntheticSource, NoiseFreeFrameMatchesTheFullRenderer) {
  SyntheticOptions o = TestOptions();
  o.render.format = ::sepadj::PixelFormat::kMono16;
  o.render.bit_depth = 16;
  o.render.shot_noise = false;
  o.render.read_noise_e = 0;
  o.render.background_gradient_e_per_px = {0.05, -0.02};
  SyntheticSource source(o);
  ASSERT_TRUE(source.Open().ok());
  std::vector<uint16_t> fast(1024 * 768);
  SyntheticTruth truth;
  source.RenderFrame(4, reinterpret_cast<std::byte*>(fast.data()), &truth);

  RenderScene scene;
  for (const SceneTargetState& t : truth.targets) {
    scene.targets.push_back({t.id, {t.xyz, t.normal, t.diameter}, o.signal_e, std::nullopt});
  }
  RenderOptions reference_options = o.render;
  reference_options.max_edge_px = 0.05;
  const RenderCamera camera{o.camera.intrinsics, o.camera.cam_from_world, 1024, 768};
  Result<RenderedScene> reference = Render(camera, scene, reference_options);
  ASSERT_TRUE(reference.ok()) << reference.error().message;
  int worst = 0;
  double peak = 0;
  for (std::size_t i = 0; i < fast.size(); ++i) {
    worst = std::max(worst, std::abs(static_cast<int>(fast[i]) - reference->frame.mono16[i]));
    peak = std::max(peak, static_cast<double>(reference->frame.mono16[i]));
  }
  EXPECT_GT(peak, 30000);
  EXPECT_LE(worst, 0.003 * peak);

  ImageView fast_view;
  fast_view.data = reinterpret_cast<const std::byte*>(fast.data());
  fast_view.width = 1024;
  fast_view.height = 768;
  fast_view.stride_bytes = 2048;
  fast_view.format = ::sepadj::PixelFormat::kMono16;
  fast_view.bit_depth = 16;
  Result<CentroidDetector> a = CentroidDetector::Create(DetectorOptions(), 1024, 768);
  Result<CentroidDetector> b = CentroidDetector::Create(DetectorOptions(), 1024, 768);
  ASSERT_TRUE(a.ok() && b.ok());
  ASSERT_TRUE(a->Detect(fast_view).ok());
  ASSERT_TRUE(b->Detect(reference->frame.view()).ok());
  ASSERT_EQ(a->detections().size(), 100u);
  ASSERT_EQ(b->detections().size(), 100u);
  for (const Detection& da : a->detections()) {
    double nearest = 1e9;
    for (const Detection& db : b->detections()) nearest = std::min(nearest, (da.uv - db.uv).norm());
    EXPECT_LT(nearest, 0.001) << "at " << da.uv.transpose();
  }
  // And the truth is the renderer's.
  ASSERT_EQ(truth.images.size(), reference->truth.size());
  for (std::size_t i = 0; i < truth.images.size(); ++i) {
    EXPECT_EQ(truth.images[i].rendered, reference->truth[i].visible);
    EXPECT_LT(
        (truth.images[i].projected_center_px - reference->truth[i].projected_center_px).norm(),
        1e-9);
    EXPECT_NEAR(truth.images[i].diameter_px, reference->truth[i].diameter_px, 0.01);
  }
}

// The detector finds every rendered target within 0.1 px of the projection
// of its centre, and nothing else; Mono8 and 12-bit Mono16.
TEST(SyntheticSource, DetectorFindsEveryTargetAtItsProjection) {
  for (const bool mono16 : {false, true}) {
    SyntheticOptions o = TestOptions();
    if (mono16) {
      o.render.format = ::sepadj::PixelFormat::kMono16;
      o.render.bit_depth = 12;
    }
    auto source = Streaming(o);
    Result<CentroidDetector> detector = CentroidDetector::Create(DetectorOptions(), 1024, 768);
    ASSERT_TRUE(detector.ok()) << detector.error().message;
    for (int k = 0; k < 3; ++k) {
      FrameResult f = source->Next(DeadlineIn(seconds(5)));
      ASSERT_TRUE(f.ok());
      ASSERT_TRUE(detector->Detect(View(f.frame())).ok());
      const SyntheticTruth& truth = source->last_truth();
      int rendered = 0;
      double worst = 0;
      for (std::size_t i = 0; i < truth.images.size(); ++i) {
        const SyntheticTargetImage& image = truth.images[i];
        if (!image.rendered) continue;
        ++rendered;
        EXPECT_GT(image.diameter_px, 6);
        double best = 1e9;
        for (const Detection& d : detector->detections()) {
          best = std::min(best, (d.uv - image.projected_center_px).norm());
        }
        EXPECT_LT(best, 0.1) << "target " << truth.targets[i].id << " frame " << k;
        worst = std::max(worst, best);
      }
      EXPECT_EQ(rendered, 100) << "every target is in view";
      EXPECT_EQ(static_cast<int>(detector->detections().size()), rendered);
      if (k == 2) std::printf("mono16 %d: worst centre error %.4f px\n", mono16, worst);
    }
  }
}

}  // namespace
}  // namespace sepadj::drivers
