// The measurement pipeline on rendered frame sets: four cameras see six
// control targets and twelve targets on a part that moves between frames.
// Checked against the renderer's ground truth: every target measured, the
// 3D errors consistent with the reported covariances, degraded frames
// (a camera missing, a target seen once) flagged as such, and no
// allocation per frame set.
#include "core/pipeline/measurement_pipeline.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <vector>

#include "core/sim/rng.h"
#include "tests/support/allocation_counter.h"
#include "tests/support/draws.h"
#include "tests/support/rendered_cell.h"

namespace sepadj {
namespace {

using testing::Cell;
using testing::FrameSetImages;
using testing::MakeCell;
using testing::RenderCell;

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

// The cell with its part targets' coordinates 3-4 mm off each (beyond 1 %
// of the part's size: they do not fit the measured part).
Cell Rough(const Cell& cell) {
  Cell rough = cell;
  for (size_t t = 6; t < rough.targets.size(); ++t) {
    const double sign = t % 2 == 0 ? 1.0 : -1.0;
    rough.targets[t].xyz += sign * Eigen::Vector3d(3.0, -2.0, 2.0 * (t % 3 == 0 ? -1 : 1));
  }
  return rough;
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
    const FrameSetImages f = RenderCell(cell, k, 100 + k);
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

// A part target's own image missing in one camera, and something else 1.5
// px from where it projects there (a new target not yet known, a glint):
// to the one-view matcher that is the target. Its ray misses the target
// the other three intersect by ~50 sigma: the label is withdrawn and the
// set solved again without it, so the target is measured from its three
// sound rays. With the check off, the label stays and the ray pulls the
// published coordinates.
TEST(MeasurementPipeline, RayThatMissesItsTargetLosesItsLabel) {
  const Cell cell = MakeCell();
  const Eigen::Vector2d kStandIn(1.5, 0.0);
  constexpr int kCamera = 1;
  constexpr size_t kTarget = 6 + 4;  // a part target
  const int64_t id = cell.targets[kTarget].id;
  struct Run {
    bool labelled = true;
    long withdrawn = 0;
    double error_mm = 0, sigma_mm = 0;
    int rays = 0;
    bool outlier_rays = false;  // its kTargetOutlierRays
    int others_outlier_rays = 0;
  };
  auto run = [&](double ratio) {
    PipelineOptions o = Options();
    o.max_ray_residual_ratio = ratio;
    auto pipeline = MakePipeline(cell, o);
    Rng rng(5);
    std::vector<std::vector<Detection>> dets(cell.cameras.size());
    size_t stand_in = 0;
    Run r;
    for (int k = 0; k < 4; ++k) {
      const bool last = k == 3;
      for (size_t j = 0; j < cell.cameras.size(); ++j) {
        const Camera& c = cell.cameras[j];
        dets[j].clear();
        for (size_t t = 0; t < cell.targets.size(); ++t) {
          const auto uv = Project(c.intrinsics, c.cam_from_world * cell.targets[t].xyz);
          EXPECT_TRUE(uv.has_value());
          Detection d;
          d.uv = *uv + test::Draws<2>([&] { return rng.Normal(); }) * 0.02;
          d.sigma_px = Eigen::Vector2d::Constant(0.02);
          if (last && j == kCamera && t == kTarget) {
            d.uv = *uv + kStandIn;  // its own image is gone; this is not it
            stand_in = dets[j].size();
          }
          dets[j].push_back(d);
        }
      }
      std::vector<CameraDetections> in;
      for (const auto& d : dets) in.push_back({true, d});
      const long before = pipeline->withdrawn_labels();
      const output::FrameOutput& out = pipeline->ProcessDetections(in, k, 0);
      r.withdrawn = pipeline->withdrawn_labels() - before;
      EXPECT_EQ(out.solver.withdrawn_labels, r.withdrawn);
      if (!last) continue;
      r.labelled = pipeline->labels(kCamera)[stand_in] == id;
      for (const output::TargetOutput& t : out.targets) {
        if (t.id != id) {
          r.others_outlier_rays += (t.flags & output::kTargetOutlierRays) != 0;
          if (!(t.flags & output::kTargetControl)) {
            EXPECT_TRUE(t.flags & output::kTargetMeasured) << t.id;
          }
          continue;
        }
        EXPECT_TRUE(t.flags & output::kTargetMeasured);
        r.rays = t.rays;
        r.outlier_rays = (t.flags & output::kTargetOutlierRays) != 0;
        r.error_mm = (t.xyz - cell.targets[kTarget].xyz).norm();
        r.sigma_mm = std::sqrt(t.covariance.trace());
      }
    }
    return r;
  };
  const Run on = run(PipelineOptions{}.max_ray_residual_ratio);
  EXPECT_FALSE(on.labelled);
  EXPECT_EQ(on.withdrawn, 1);
  EXPECT_EQ(on.rays, 3);
  EXPECT_TRUE(on.outlier_rays);  // says it lost a ray
  EXPECT_EQ(on.others_outlier_rays, 0);
  const Run off = run(0);
  EXPECT_TRUE(off.labelled);
  EXPECT_EQ(off.withdrawn, 0);
  EXPECT_EQ(off.rays, 4);
  std::printf(
      "  target %lld, its image replaced 1.5 px off in camera %d: %.4f mm from the truth (sigma "
      "%.4f) with the check, %.4f mm (sigma %.4f) without\n",
      static_cast<long long>(id), kCamera, on.error_mm, on.sigma_mm, off.error_mm, off.sigma_mm);
  EXPECT_LT(on.error_mm, 4 * on.sigma_mm);    // as its three sound rays put it
  EXPECT_GT(off.error_mm, 10 * on.sigma_mm);  // (its sigma0 inflated by the ray too)
}

TEST(MeasurementPipeline, MissingCameraAndSingleRayTargetsAreFlagged) {
  const Cell cell = MakeCell();
  auto pipeline = MakePipeline(cell, Options());
  const FrameSetImages f0 = RenderCell(cell, 0, 1);
  pipeline->Process(Images(f0), 0, 0);
  const FrameSetImages f1 = RenderCell(cell, 1, 2);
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
  const FrameSetImages f2 = RenderCell(cell, 2, 3);  // outlives the views
  images = Images(f2);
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
  const FrameSetImages f3 = RenderCell(cell, 3, 4);
  const output::FrameOutput& back = pipeline->Process(Images(f3), 3, 0);
  EXPECT_EQ(back.flags & (output::kFrameCameraMissing | output::kFrameDegenerate), 0u);
  for (size_t t = 6; t < back.targets.size(); ++t) {
    ASSERT_TRUE(back.targets[t].flags & output::kTargetMeasured) << t;
    EXPECT_LT((back.targets[t].xyz - f3.truth[t]).norm(), 0.1) << t;
  }
}

// A part target covered in every camera for 8 frame sets while the part
// moves on (about 1 px a set in the images, so 8 px beyond the gate of 4
// when it shows again): predicted with the part's pose fitted to the
// other eleven, it is found again under its own id, where it is; no new
// target is made of it. (Predicted where it was last measured, as before,
// it was lost: unmeasured from then on, and a new target.) With the cell
// file's coordinates exact, and with them rough (3-4 mm off each, beyond
// 1 % of the part's size: then the part as first measured is the
// reference).
TEST(MeasurementPipeline, HiddenPartTargetIsFoundAgainUnderItsOwnId) {
  const Cell cell = MakeCell();
  constexpr int64_t kHidden = 7;
  const size_t hidden_index = 6 + kHidden - 1;
  ASSERT_EQ(cell.targets[hidden_index].id, kHidden);
  const Cell rough = Rough(cell);
  for (const Cell* listed : {&cell, static_cast<const Cell*>(&rough)}) {
    const char* which = listed == &cell ? "exact" : "rough";
    auto pipeline = MakePipeline(*listed, Options());
    for (int k = 0; k < 14; ++k) {
      const bool covered = k >= 2 && k < 10;
      const int motion = 4 * k;  // 1.6 mm and 0.2 deg a set
      const FrameSetImages f = RenderCell(
          cell, motion, 300 + k, covered ? std::vector<int64_t>{kHidden} : std::vector<int64_t>{});
      const output::FrameOutput& out = pipeline->Process(Images(f), k, 0);
      ASSERT_TRUE(out.solver.converged) << which << " set " << k;
      ASSERT_EQ(out.targets.size(), cell.targets.size())
          << which << " set " << k << ": a new target";
      for (size_t t = 6; t < out.targets.size(); ++t) {
        const output::TargetOutput& target = out.targets[t];
        ASSERT_EQ(target.id, cell.targets[t].id);
        const bool measured = (target.flags & output::kTargetMeasured) != 0;
        if (t == hidden_index && covered) {
          EXPECT_FALSE(measured) << which << " set " << k;
          EXPECT_EQ(target.rays, 0) << which << " set " << k;
          continue;
        }
        ASSERT_TRUE(measured) << which << " target " << target.id << " set " << k;
        EXPECT_LT((target.xyz - f.truth[t]).norm(), 0.1)
            << which << " target " << target.id << " set " << k;
      }
    }
    EXPECT_EQ(pipeline->live_new_targets(), 0) << which;
  }
}

// The same target covered from the first frame set, with the cell file's
// coordinates rough: it has never been measured when the part as measured
// becomes the reference. Its reference is then where the best rigid fit of
// the cell file's coordinates onto the measured part puts it, and it is
// predicted from that as the part moves: found under its own id when it
// shows (6 sets, ~10 mm later). (It used to stay at its cell-file
// coordinates: far outside the gate then, and a new target.)
TEST(MeasurementPipeline, PartTargetNeverMeasuredIsPredictedFromTheMeasuredPart) {
  const Cell cell = MakeCell();
  constexpr int64_t kHidden = 7;
  const size_t hidden_index = 6 + kHidden - 1;
  ASSERT_EQ(cell.targets[hidden_index].id, kHidden);
  const Cell rough = Rough(cell);
  auto pipeline = MakePipeline(rough, Options());
  for (int k = 0; k < 8; ++k) {
    const bool covered = k < 6;
    const int motion = 4 * k;  // 1.6 mm and 0.2 deg a set
    const FrameSetImages f = RenderCell(
        cell, motion, 500 + k, covered ? std::vector<int64_t>{kHidden} : std::vector<int64_t>{});
    const output::FrameOutput& out = pipeline->Process(Images(f), k, 0);
    ASSERT_TRUE(out.solver.converged) << "set " << k;
    ASSERT_EQ(out.targets.size(), cell.targets.size()) << "set " << k << ": a new target";
    const output::TargetOutput& target = out.targets[hidden_index];
    ASSERT_EQ(target.id, kHidden);
    const bool measured = (target.flags & output::kTargetMeasured) != 0;
    EXPECT_EQ(measured, !covered) << "set " << k;
    if (measured) {
      EXPECT_LT((target.xyz - f.truth[hidden_index]).norm(), 0.1) << "set " << k;
    }
  }
  EXPECT_EQ(pipeline->live_new_targets(), 0);
}

// Two targets that the cell file does not list, found as new targets: one
// on the part (its 9), one on the fixture (control 1005 left out). Both
// covered in every camera for 8 sets while the part moves ~1 px a set past
// the 4 px gate: each comes back under the id it was given, where it is;
// the one on the part because it was seen to move with the part, the one
// on the fixture because it was not (predicted with the part, it would be
// ~10 px off when it shows again: lost). No other new target is made.
TEST(MeasurementPipeline, HiddenNewTargetsComeBackUnderTheirIds) {
  const Cell cell = MakeCell();
  Cell listed = cell;
  std::erase_if(listed.targets, [](const CellTarget& t) { return t.id == 9 || t.id == 1005; });
  ASSERT_EQ(listed.targets.size(), cell.targets.size() - 2);
  auto pipeline = MakePipeline(listed, Options());
  const size_t part_truth = 6 + 9 - 1, fixture_truth = 4;
  ASSERT_EQ(cell.targets[part_truth].id, 9);
  ASSERT_EQ(cell.targets[fixture_truth].id, 1005);
  int64_t part_id = -1, fixture_id = -1;
  for (int k = 0; k < 14; ++k) {
    const bool covered = k >= 3 && k < 11;
    const FrameSetImages f = RenderCell(
        cell, 4 * k, 500 + k, covered ? std::vector<int64_t>{9, 1005} : std::vector<int64_t>{});
    const output::FrameOutput& out = pipeline->Process(Images(f), k, 0);
    ASSERT_TRUE(out.solver.converged) << k;
    EXPECT_EQ(pipeline->live_new_targets(), 2) << "set " << k;
    if (k == 0) continue;  // tentative in the set that finds them
    ASSERT_EQ(out.targets.size(), listed.targets.size() + 2) << "set " << k;
    for (size_t t = listed.targets.size(); t < out.targets.size(); ++t) {
      const output::TargetOutput& target = out.targets[t];
      if (k == 1) {  // confirmed: which is which
        if ((target.xyz - f.truth[part_truth]).norm() < 0.1) part_id = target.id;
        if ((target.xyz - f.truth[fixture_truth]).norm() < 0.1) fixture_id = target.id;
        continue;
      }
      ASSERT_TRUE(target.id == part_id || target.id == fixture_id) << target.id << " set " << k;
      const bool measured = (target.flags & output::kTargetMeasured) != 0;
      EXPECT_EQ(measured, !covered) << target.id << " set " << k;
      if (!measured) continue;
      const Eigen::Vector3d& truth = f.truth[target.id == part_id ? part_truth : fixture_truth];
      EXPECT_LT((target.xyz - truth).norm(), 0.1) << target.id << " set " << k;
    }
    if (k == 1) {
      ASSERT_GE(part_id, 0);
      ASSERT_GE(fixture_id, 0);
      ASSERT_NE(part_id, fixture_id);
    }
  }
}

// A frame set whose solve the budget ends before its first iteration (the
// thread preempted past the budget; here a budget of 1 ns) has only the
// last set's solution: published not converged, nothing measured, no
// camera judged from its residuals; the next set with time is measured.
TEST(MeasurementPipeline, SetTheBudgetEndedBeforeItsFirstIterationMeasuresNothing) {
  const Cell cell = MakeCell();
  PipelineOptions o = Options();
  auto pipeline = MakePipeline(cell, o);
  const FrameSetImages f0 = RenderCell(cell, 0, 11);
  ASSERT_TRUE(pipeline->Process(Images(f0), 0, 0).solver.converged);
  o.adjustment.time_budget_us = 1e-3;
  ASSERT_TRUE(pipeline->SetAdjustmentOptions(o.adjustment).ok());
  for (int k = 1; k <= 3; ++k) {  // the part moves ~1 mm a set
    const FrameSetImages f = RenderCell(cell, k, 11 + k);
    const output::FrameOutput& cut = pipeline->Process(Images(f), k, 0);
    EXPECT_EQ(cut.solver.iterations, 0u) << k;
    EXPECT_TRUE(cut.flags & output::kFrameNotConverged) << k;
    EXPECT_FALSE(cut.flags & output::kFrameDegenerate) << k;
    ASSERT_EQ(cut.targets.size(), cell.targets.size());
    for (const output::TargetOutput& t : cut.targets) {
      if (t.flags & output::kTargetControl) continue;
      EXPECT_FALSE(t.flags & output::kTargetMeasured) << t.id << " set " << k;
      EXPECT_TRUE(t.xyz.isZero()) << t.id;
      EXPECT_TRUE(t.covariance.isZero()) << t.id;
    }
    for (int j = 0; j < 4; ++j) EXPECT_TRUE(pipeline->camera_used(j)) << j << " set " << k;
  }
  o.adjustment.time_budget_us = 0;
  ASSERT_TRUE(pipeline->SetAdjustmentOptions(o.adjustment).ok());
  const FrameSetImages f4 = RenderCell(cell, 4, 15);
  const output::FrameOutput& back = pipeline->Process(Images(f4), 4, 0);
  EXPECT_TRUE(back.solver.converged);
  EXPECT_EQ(back.flags, 0u);
  for (size_t t = 0; t < back.targets.size(); ++t) {
    if (cell.targets[t].control) continue;
    ASSERT_TRUE(back.targets[t].flags & output::kTargetMeasured) << t;
    EXPECT_LT((back.targets[t].xyz - f4.truth[t]).norm(), 0.1) << t;
  }
}

TEST(MeasurementPipeline, SteadyStateAllocatesNothing) {
  const Cell cell = MakeCell();
  auto pipeline = MakePipeline(cell, Options());
  std::vector<FrameSetImages> sets;
  for (int k = 0; k < 4; ++k) sets.push_back(RenderCell(cell, k, 50 + k));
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
