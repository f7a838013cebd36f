// The measurement pipeline on rendered frame sets: four cameras see six
// control targets and twelve targets on a part that moves between frames.
// Checked against the renderer's ground truth: every target measured, the
// 3D errors consistent with the reported covariances, degraded frames
// (a camera missing, a target seen once) flagged as such, and no
// allocation per frame set.
#include "core/pipeline/measurement_pipeline.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <vector>

#include "core/sim/target_renderer.h"
#include "tests/support/allocation_counter.h"

namespace sepadj {
namespace {

Rigid3 LookAt(const Eigen::Vector3d& center, const Eigen::Vector3d& target) {
  const Eigen::Vector3d z = (target - center).normalized();
  Eigen::Vector3d x = Eigen::Vector3d::UnitZ().cross(z);
  if (x.norm() < 1e-6) x = Eigen::Vector3d::UnitX();
  x.normalize();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d r;  // rows: camera axes in world
  r.row(0) = x;
  r.row(1) = y;
  r.row(2) = z;
  Rigid3 t;
  t.rotation = r;
  t.translation = -r * center;
  return t;
}

struct Cell {
  std::vector<Camera> cameras;        // true poses
  std::vector<CellTarget> targets;    // control exact; part targets at t = 0
  std::vector<Eigen::Vector3d> part;  // part targets in the part's frame
};

Cell MakeCell() {
  Cell cell;
  const Eigen::Vector3d centers[] = {
      {-900, -300, 1400}, {900, -300, 1400}, {300, 900, 1400}, {-300, -900, 1300}};
  for (int j = 0; j < 4; ++j) {
    Camera c;
    c.id = "cam" + std::to_string(j);
    c.width = 640;
    c.height = 480;
    c.intrinsics.model = CameraModel::kOpenCv;
    c.intrinsics[opencv_index::kFx] = 900;
    c.intrinsics[opencv_index::kFy] = 900;
    c.intrinsics[opencv_index::kCx] = 319.5;
    c.intrinsics[opencv_index::kCy] = 239.5;
    c.intrinsics[opencv_index::kK1] = -0.05;
    c.cam_from_world = LookAt(centers[j], Eigen::Vector3d(0, 0, 60));
    cell.cameras.push_back(c);
  }
  const Eigen::Vector3d control[] = {{-300, -250, 0}, {300, -250, 0}, {300, 250, 0},
                                     {-300, 250, 0},  {0, -250, 80},  {0, 250, 80}};
  for (int k = 0; k < 6; ++k)
    cell.targets.push_back({1001 + k, control[k], true, Eigen::Vector3d::Zero()});
  for (int a = 0; a < 4; ++a) {
    for (int b = 0; b < 3; ++b) {
      const Eigen::Vector3d p(-120 + 80 * a, -70 + 70 * b, 60 + 15 * ((a + b) % 3));
      cell.part.push_back(p);
      cell.targets.push_back(
          {static_cast<int64_t>(1 + cell.part.size()), p, false, Eigen::Vector3d::Zero()});
    }
  }
  return cell;
}

// The part at frame k: shifted 0.4 mm along x and turned 0.05 deg per frame.
Eigen::Vector3d PartPoint(const Eigen::Vector3d& p, int k) {
  const Eigen::AngleAxisd turn(0.05 * k * M_PI / 180.0, Eigen::Vector3d::UnitZ());
  return turn * p + Eigen::Vector3d(0.4 * k, 0, 0);
}

struct FrameSetImages {
  std::vector<RenderedFrame> frames;
  std::vector<Eigen::Vector3d> truth;  // per target, in the cell's order
};

FrameSetImages Render(const Cell& cell, int k, uint64_t seed) {
  FrameSetImages out;
  RenderScene scene;
  for (size_t t = 0; t < cell.targets.size(); ++t) {
    const bool part = !cell.targets[t].control;
    const Eigen::Vector3d xyz = part ? PartPoint(cell.part[t - 6], k) : cell.targets[t].xyz;
    out.truth.push_back(xyz);
    SceneTarget st;
    st.id = cell.targets[t].id;
    st.disc.center_in_world = xyz;
    st.disc.normal_in_world = Eigen::Vector3d(0, 0, 1);
    st.disc.diameter = 10;
    st.signal_e = 2600;
    scene.targets.push_back(st);
  }
  RenderOptions ro;
  ro.psf_sigma_px = 0.8;
  ro.background_e = 200;
  for (size_t j = 0; j < cell.cameras.size(); ++j) {
    const Camera& c = cell.cameras[j];
    ro.seed = seed * 31 + j;
    auto r = sepadj::Render({c.intrinsics, c.cam_from_world, c.width, c.height}, scene, ro);
    EXPECT_TRUE(r.ok()) << (r.ok() ? "" : r.error().message);
    out.frames.push_back(std::move(r->frame));
  }
  return out;
}

PipelineOptions Options() {
  PipelineOptions o;
  o.adjustment.method = Method::kAccelerated;
  o.adjustment.max_iterations = 50;
  o.adjustment.phi_tolerance = 1e-10;
  o.match.gate_px = 4;
  return o;
}

std::unique_ptr<MeasurementPipeline> MakePipeline(const Cell& cell, const PipelineOptions& o) {
  // Start poses a little off the truth (a calibration from last week).
  std::vector<Camera> start = cell.cameras;
  for (size_t j = 0; j < start.size(); ++j) {
    start[j].cam_from_world.translation += Eigen::Vector3d(0.3, -0.2, 0.25) * (1.0 + j);
  }
  auto p = MeasurementPipeline::Create(start, cell.targets, o);
  EXPECT_TRUE(p.ok()) << (p.ok() ? "" : p.error().message);
  return std::move(p).value();
}

std::vector<CameraImage> Images(const FrameSetImages& f) {
  std::vector<CameraImage> images;
  for (const RenderedFrame& r : f.frames) images.push_back({true, r.view(), 0});
  return images;
}

TEST(MeasurementPipeline, MovingPartIsMeasuredWithinItsReportedPrecision) {
  const Cell cell = MakeCell();
  auto pipeline = MakePipeline(cell, Options());
  double sum_sq_normalised = 0;
  int n = 0;
  double worst_mm = 0;
  int rays = 0;
  for (int k = 0; k < 6; ++k) {
    const FrameSetImages f = Render(cell, k, 100 + k);
    const std::vector<CameraImage> images = Images(f);
    const output::FrameOutput& out = pipeline->Process(images, k, 1000 * k);
    EXPECT_EQ(out.flags & (output::kFrameCameraMissing | output::kFrameDegenerate), 0u) << k;
    EXPECT_TRUE(out.solver.converged) << k;
    ASSERT_EQ(out.targets.size(), cell.targets.size());
    for (size_t t = 0; t < out.targets.size(); ++t) {
      const output::TargetOutput& target = out.targets[t];
      EXPECT_EQ(target.id, cell.targets[t].id);
      if (cell.targets[t].control) {
        EXPECT_EQ(target.flags & output::kTargetControl, output::kTargetControl);
        EXPECT_GE(target.rays, 3) << "control " << target.id << " frame " << k;
        rays += target.rays;
        continue;
      }
      ASSERT_TRUE(target.flags & output::kTargetMeasured) << "target " << target.id;
      EXPECT_GE(target.rays, 3) << "target " << target.id << " frame " << k;
      rays += target.rays;
      const Eigen::Vector3d e = target.xyz - f.truth[t];
      worst_mm = std::max(worst_mm, e.norm());
      sum_sq_normalised += e.dot(target.covariance.inverse() * e);
      n += 3;
    }
    for (int j = 0; j < 4; ++j) {
      EXPECT_TRUE(pipeline->camera_used(j));
      EXPECT_EQ(pipeline->match_summary(j).ambiguous, 0);
    }
  }
  // Every target is in view of every camera; the centroiding's symmetry
  // test rejects a sound target now and then (noise), which costs that
  // ray, never the measurement.
  std::printf("rays: %d of %d\n", rays, 4 * 18 * 6);
  EXPECT_GE(rays, 4 * 18 * 6 * 97 / 100);
  // The poses re-oriented from the control: near the truth.
  for (int j = 0; j < 4; ++j) {
    const Eigen::Vector3d c = pipeline->network().cameras[j].cam_from_world.Center();
    EXPECT_LT((c - cell.cameras[j].cam_from_world.Center()).norm(), 0.5) << j;
  }
  const double chi2_per_dof = sum_sq_normalised / n;
  std::printf("3D error: worst %.4f mm, chi^2 per coordinate %.2f (%d coordinates)\n", worst_mm,
              chi2_per_dof, n);
  // The block covariance omits correlations with the cameras, so it is
  // optimistic; by more than a factor 3 in variance would be a bug.
  EXPECT_LT(chi2_per_dof, 3.0);
  EXPECT_GT(chi2_per_dof, 0.1);  // nor absurdly pessimistic
  EXPECT_LT(worst_mm, 0.1);
}

TEST(MeasurementPipeline, MissingCameraAndSingleRayTargetsAreFlagged) {
  const Cell cell = MakeCell();
  auto pipeline = MakePipeline(cell, Options());
  const FrameSetImages f0 = Render(cell, 0, 1);
  pipeline->Process(Images(f0), 0, 0);
  const FrameSetImages f1 = Render(cell, 1, 2);
  std::vector<CameraImage> images = Images(f1);
  images[3].present = false;
  const output::FrameOutput& out = pipeline->Process(images, 1, 0);
  EXPECT_TRUE(out.flags & output::kFrameCameraMissing);
  EXPECT_FALSE(pipeline->camera_used(3));
  for (const output::TargetOutput& t : out.targets) {
    if (t.flags & output::kTargetControl) continue;
    EXPECT_TRUE(t.flags & output::kTargetMeasured) << t.id;
    EXPECT_LE(t.rays, 3) << t.id;
    EXPECT_GE(t.rays, 2) << t.id;
  }
  // Only one camera: nothing is measured, nothing pretends to be.
  images = Images(Render(cell, 2, 3));
  for (int j = 1; j < 4; ++j) images[j].present = false;
  const output::FrameOutput& lone = pipeline->Process(images, 2, 0);
  EXPECT_TRUE(lone.flags & output::kFrameDegenerate);
  for (const output::TargetOutput& t : lone.targets) {
    if (t.flags & output::kTargetControl) continue;
    EXPECT_FALSE(t.flags & output::kTargetMeasured) << t.id;
    EXPECT_TRUE(t.xyz.isZero());
    EXPECT_TRUE(t.covariance.isZero());
  }
  // And the next full set is measured again from the held state.
  const FrameSetImages f3 = Render(cell, 3, 4);
  const output::FrameOutput& back = pipeline->Process(Images(f3), 3, 0);
  EXPECT_EQ(back.flags & (output::kFrameCameraMissing | output::kFrameDegenerate), 0u);
  for (size_t t = 6; t < back.targets.size(); ++t) {
    ASSERT_TRUE(back.targets[t].flags & output::kTargetMeasured) << t;
    EXPECT_LT((back.targets[t].xyz - f3.truth[t]).norm(), 0.1) << t;
  }
}

TEST(MeasurementPipeline, SteadyStateAllocatesNothing) {
  const Cell cell = MakeCell();
  auto pipeline = MakePipeline(cell, Options());
  std::vector<FrameSetImages> sets;
  for (int k = 0; k < 4; ++k) sets.push_back(Render(cell, k, 50 + k));
  std::vector<std::vector<CameraImage>> images;
  for (const FrameSetImages& s : sets) images.push_back(Images(s));
  pipeline->Process(images[0], 0, 0);  // warm-up
  for (int k = 1; k < 4; ++k) {
    test_support::AllocationScope allocations;
    const output::FrameOutput& out = pipeline->Process(images[k], k, 0);
    EXPECT_EQ(allocations.count(), 0) << "frame set " << k;
    EXPECT_TRUE(out.targets[10].flags & output::kTargetMeasured);
  }
}

TEST(MeasurementPipeline, RefusesCellsItCannotMeasure) {
  Cell cell = MakeCell();
  std::vector<CellTarget> two_control(cell.targets.begin() + 4, cell.targets.end());
  auto p = MeasurementPipeline::Create(cell.cameras, two_control, Options());
  ASSERT_FALSE(p.ok());
  EXPECT_EQ(p.error().message, "datum 'control' needs at least 3 control targets, the cell has 2");
  std::vector<CellTarget> twice = cell.targets;
  twice.push_back(twice.front());
  p = MeasurementPipeline::Create(cell.cameras, twice, Options());
  ASSERT_FALSE(p.ok());
  EXPECT_EQ(p.error().message, "target id 1001 twice");
}

}  // namespace
}  // namespace sepadj
