#include "core/match/multiview_matcher.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "core/sim/rng.h"
#include "tests/support/rendered_cell.h"

namespace sepadj {
namespace {

constexpr int kCameras = 3, kTargets = 30;

Intrinsics Lens() {
  Intrinsics k;
  using namespace opencv_index;
  k[kFx] = k[kFy] = 1500;
  k[kCx] = 1023.5;
  k[kCy] = 767.5;
  k[kK1] = -0.04;
  return k;
}

// A camera at `center` looking at the origin (OpenCV frame: z forward).
Rigid3 LookingAtOrigin(const Eigen::Vector3d& center) {
  return testing::LookAt(center, Eigen::Vector3d::Zero(), Eigen::Vector3d::UnitY());
}

// Three cameras 3 m from a 0.8 m cell of targets, each camera's detections
// the exact images of all targets in an order of their own; truth[j][d] is
// the target of detection d of camera j (-1: a distractor added later).
struct Cell {
  Intrinsics lens = Lens();
  std::vector<Rigid3> poses;
  std::vector<Eigen::Vector3d> targets;
  std::vector<std::vector<Eigen::Vector2d>> uv;
  std::vector<std::vector<int>> truth;

  Cell() {
    poses = {LookingAtOrigin({-1.5, 0, -3}), LookingAtOrigin({1.5, 0, -3}),
             LookingAtOrigin({0, 1.5, -3})};
    Rng rng(11);
    for (int i = 0; i < kTargets; ++i) {
      const double x = rng.Uniform(-0.4, 0.4);
      const double y = rng.Uniform(-0.4, 0.4);
      const double z = rng.Uniform(-0.2, 0.2);
      targets.emplace_back(x, y, z);
    }
    uv.resize(kCameras);
    truth.resize(kCameras);
    for (int j = 0; j < kCameras; ++j) {
      for (int k = 0; k < kTargets; ++k) {
        constexpr int kStep[kCameras] = {7, 11, 13};  // prime to kTargets
        const int i = (k * kStep[j] + j) % kTargets;  // each camera its own order
        uv[j].push_back(Image(j, i));
        truth[j].push_back(i);
      }
    }
  }
  Eigen::Vector2d Image(int j, int i) const { return *Project(lens, poses[j] * targets[i]); }
  void AddDetection(int j, const Eigen::Vector2d& p) {
    uv[j].push_back(p);
    truth[j].push_back(-1);
  }
  std::vector<MultiViewCamera> View() const {
    std::vector<MultiViewCamera> cameras(kCameras);
    for (int j = 0; j < kCameras; ++j) {
      cameras[j].intrinsics = &lens;
      cameras[j].cam_from_world = poses[j];
      cameras[j].width = 2048;
      cameras[j].height = 1536;
      cameras[j].uv = uv[j];
    }
    return cameras;
  }
};

// Per target, the accepted target that holds it (by its detection in
// camera 0 or, failing that, camera 1), or -1.
std::vector<int> AcceptedOf(const MultiViewMatcher& m, const Cell& cell) {
  std::vector<int> of(kTargets, -1);
  for (int t = 0; t < m.targets(); ++t) {
    for (int j = 0; j < 2; ++j) {
      const int d = m.detection(t, j);
      if (d >= 0 && cell.truth[j][d] >= 0) {
        of[cell.truth[j][d]] = t;
        break;
      }
    }
  }
  return of;
}

// Accepted target t is target i with all its views, each its own detection.
void ExpectSeenByEveryCamera(const MultiViewMatcher& m, const Cell& cell, int t, int i) {
  EXPECT_EQ(m.target_views(t), kCameras) << "target " << i;
  for (int j = 0; j < kCameras; ++j) {
    const int d = m.detection(t, j);
    ASSERT_GE(d, 0) << "target " << i << ", camera " << j;
    EXPECT_EQ(cell.truth[j][d], i) << "target " << i << ", camera " << j;
  }
}

TEST(MultiViewMatcher, FindsEveryTargetWithItsDetectionInEveryCamera) {
  const Cell cell;
  Result<MultiViewMatcher> m = MultiViewMatcher::Create(MultiViewOptions{}, kCameras, 64, 512, 64);
  ASSERT_TRUE(m.ok());
  ASSERT_TRUE(m->Match(cell.View()).ok());
  ASSERT_EQ(m->targets(), kTargets);
  const std::vector<int> of = AcceptedOf(*m, cell);
  for (int i = 0; i < kTargets; ++i) {
    ASSERT_GE(of[i], 0) << "target " << i;
    ExpectSeenByEveryCamera(*m, cell, of[i], i);
    EXPECT_LT((m->target_xyz(of[i]) - cell.targets[i]).norm(), 1e-9) << "target " << i;
  }
}

// A camera is a view of a target only when exactly one detection lies
// within reprojection_gate_px (1 px) of its image: distance, not a box.
TEST(MultiViewMatcher, ACameraWithTwoDetectionsInTheGateIsNoView) {
  Cell cell;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  // In camera 2, beside the images of targets 0-5:
  cell.AddDetection(2, cell.Image(2, 0) + Eigen::Vector2d(0.5, 0.3));     // in the gate
  cell.AddDetection(2, cell.Image(2, 1) + Eigen::Vector2d(-0.999, 0));    // in the gate
  cell.AddDetection(2, cell.Image(2, 2) + Eigen::Vector2d(0.2, 5.0));     // in u only
  cell.AddDetection(2, cell.Image(2, 3) + Eigen::Vector2d(1.001, 0));     // just outside
  cell.AddDetection(2, cell.Image(2, 4) + Eigen::Vector2d(0, 3.0));       // the same u
  cell.AddDetection(2, cell.Image(2, 5) + Eigen::Vector2d(0.72, -0.72));  // outside: 1.018 px
  cell.AddDetection(1, Eigen::Vector2d(nan, 700));                        // no detection at all
  Result<MultiViewMatcher> m = MultiViewMatcher::Create(MultiViewOptions{}, kCameras, 64, 512, 64);
  ASSERT_TRUE(m.ok());
  ASSERT_TRUE(m->Match(cell.View()).ok());
  // No accepted target holds a distractor or detections of two targets.
  for (int t = 0; t < m->targets(); ++t) {
    int target = -1;
    for (int j = 0; j < kCameras; ++j) {
      const int d = m->detection(t, j);
      if (d < 0) continue;
      ASSERT_GE(cell.truth[j][d], 0) << "accepted target " << t << ": a distractor, camera " << j;
      if (target < 0) target = cell.truth[j][d];
      EXPECT_EQ(cell.truth[j][d], target) << "accepted target " << t << ", camera " << j;
    }
  }
  const std::vector<int> of = AcceptedOf(*m, cell);
  for (int i = 0; i < kTargets; ++i) {
    if (i == 0 || i == 1) {
      // Camera 2 is no view: measured from cameras 0 and 1, or left out
      // when another pair on the same epipolar line ties with those two
      // views (cameras 0 and 1 share a horizontal baseline).
      if (of[i] < 0) continue;
      EXPECT_EQ(m->target_views(of[i]), 2) << "target " << i;
      EXPECT_EQ(m->detection(of[i], 2), -1) << "target " << i;
      continue;
    }
    // The others: all three views with their own detections (a detection
    // within the gate's width in u but not its distance does not count).
    ASSERT_GE(of[i], 0) << "target " << i;
    ExpectSeenByEveryCamera(*m, cell, of[i], i);
  }
}

}  // namespace
}  // namespace sepadj
