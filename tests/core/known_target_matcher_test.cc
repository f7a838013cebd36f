#include "core/match/known_target_matcher.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "core/sim/rng.h"
#include "tests/support/allocation_counter.h"
#include "tests/support/draws.h"

namespace sepadj {
namespace {

Intrinsics Camera() {
  Intrinsics k;
  using namespace opencv_index;
  k[kFx] = k[kFy] = 1100;
  k[kCx] = 511.5;
  k[kCy] = 383.5;
  k[kK1] = -0.05;
  return k;
}

// Targets spread in front of the camera, plus `pairs` pairs of targets whose
// images are `pair_px` apart.
std::vector<KnownTarget> Targets(int count, int pairs, double pair_px, Rng* rng) {
  std::vector<KnownTarget> targets;
  for (int i = 0; i < count; ++i) {
    targets.push_back(
        {i + 1, {rng->Uniform(-0.4, 0.4), rng->Uniform(-0.3, 0.3), rng->Uniform(0.9, 1.1)}});
  }
  for (int i = 0; i < pairs; ++i) {
    const double y = rng->Uniform(-0.3, 0.3), x = rng->Uniform(-0.4, 0.4);  // (draws.h)
    const Eigen::Vector3d a(x, y, 1.0);
    targets.push_back({1000 + 2 * i, a});
    targets.push_back({1001 + 2 * i, a + Eigen::Vector3d(pair_px / 1100, 0, 0)});
  }
  return targets;
}

TEST(KnownTargetMatcher, NoWrongLabelsAmbiguousLeftOut) {
  Rng rng(3);
  const Intrinsics k = Camera();
  // 5 pairs 0.5 px apart: closer than the pose is known, so often
  // ambiguous; never to be swapped.
  const std::vector<KnownTarget> targets = Targets(300, 5, 0.5, &rng);
  Result<KnownTargetMatcher> matcher = KnownTargetMatcher::Create(MatchOptions{}, 400, 400);
  ASSERT_TRUE(matcher.ok());
  int total_matched = 0, total_ambiguous = 0, pairs_matched = 0, stand_ins = 0;
  for (int frame = 0; frame < 50; ++frame) {
    // The detections: the true images (noise 0.05 px) of 95% of the
    // targets, seen from a pose the matcher knows only to ~0.3 px, and 30
    // distractors.
    Rigid3 truth;
    const Eigen::Vector2d shift = test::Draws<2>([&] { return rng.Normal() * 3e-4; });
    truth.translation = Eigen::Vector3d(shift.x(), shift.y(), 0);
    std::vector<Eigen::Vector2d> detections;
    std::vector<int64_t> source;
    for (const KnownTarget& t : targets) {
      if (rng.Uniform() < 0.05) continue;
      const auto uv = Project(k, truth * t.point_in_world);
      ASSERT_TRUE(uv);
      detections.push_back(*uv + test::Draws<2>([&] { return rng.Normal(); }) * 0.05);
      source.push_back(t.id);
    }
    for (int i = 0; i < 30; ++i) {
      const double v = rng.Uniform(0, 768), u = rng.Uniform(0, 1024);
      detections.emplace_back(u, v);
      source.push_back(-1);
    }
    ASSERT_TRUE(matcher->Match(k, Rigid3{}, 1024, 768, targets, detections).ok());
    std::vector<int> used(detections.size(), 0);
    for (const TargetMatch& m : matcher->matches()) {
      const int64_t id = targets[m.target].id;
      // A distractor where a target whose own image is missing projects,
      // with nothing else in the gate, is that target to any one-view rule
      // (~30 distractors x ~15 missing targets x the gate's 28 px^2 over
      // 0.79 Mpx: ~0.017 a frame). The pipeline's adjustment judges such a
      // ray by its residual. Any other wrong label is a fault.
      const bool stand_in =
          source[m.detection] == -1 && std::find(source.begin(), source.end(), id) == source.end();
      stand_ins += stand_in;
      if (!stand_in) EXPECT_EQ(source[m.detection], id) << "wrong label, frame " << frame;
      EXPECT_EQ(++used[m.detection], 1);
      EXPECT_LE(m.distance_px, MatchOptions{}.gate_px);
      pairs_matched += targets[m.target].id >= 1000;
    }
    const MatchSummary& s = matcher->summary();
    EXPECT_EQ(s.projected, 310);
    EXPECT_EQ(s.matched + s.ambiguous + s.unmatched, s.projected);
    total_matched += s.matched;
    total_ambiguous += s.ambiguous;
  }
  std::printf(
      "  50 frames: %d matched, %d ambiguous left out (close pairs: %d of 500 matched), %d "
      "distractors standing in for a missing target\n",
      total_matched, total_ambiguous, pairs_matched, stand_ins);
  EXPECT_LE(stand_ins, 5);      // ~0.8 expected: P(> 5) ~ 3e-4
  EXPECT_EQ(pairs_matched, 0);  // closer than the gate: always left out
  EXPECT_GE(total_ambiguous, 50 * 10 * 9 / 10);
  // ~95% of the 300 single targets seen, minus the few near a distractor.
  EXPECT_GT(total_matched, 50 * 300 * 0.9);
}

TEST(KnownTargetMatcher, GateAndCapacity) {
  const Intrinsics k = Camera();
  const std::vector<KnownTarget> targets = {{7, {0, 0, 1}}};
  const Eigen::Vector2d uv = *Project(k, targets[0].point_in_world);
  Result<KnownTargetMatcher> matcher = KnownTargetMatcher::Create(MatchOptions{}, 1, 2);
  ASSERT_TRUE(matcher.ok());
  std::vector<Eigen::Vector2d> far = {uv + Eigen::Vector2d(3.5, 0)};
  ASSERT_TRUE(matcher->Match(k, Rigid3{}, 1024, 768, targets, far).ok());
  EXPECT_EQ(matcher->summary().matched, 0);
  EXPECT_EQ(matcher->summary().unmatched, 1);
  std::vector<Eigen::Vector2d> near = {uv + Eigen::Vector2d(0.5, 0)};
  ASSERT_TRUE(matcher->Match(k, Rigid3{}, 1024, 768, targets, near).ok());
  ASSERT_EQ(matcher->summary().matched, 1);
  // Two blobs inside the gate: ambiguous, left out.
  std::vector<Eigen::Vector2d> two = {uv + Eigen::Vector2d(0.5, 0), uv - Eigen::Vector2d(0.8, 0)};
  ASSERT_TRUE(matcher->Match(k, Rigid3{}, 1024, 768, targets, two).ok());
  EXPECT_EQ(matcher->summary().matched, 0);
  EXPECT_EQ(matcher->summary().ambiguous, 1);
  std::vector<Eigen::Vector2d> three(3, uv);
  const Status s = matcher->Match(k, Rigid3{}, 1024, 768, targets, three);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.message().find("sized for 1 and 2"), std::string::npos);
  MatchOptions bad;
  bad.gate_px = 0;
  EXPECT_FALSE(bad.Validate().ok());
  EXPECT_FALSE(KnownTargetMatcher::Create(bad, 1, 1).ok());
}

TEST(KnownTargetMatcher, NoAllocationOnceSized) {
  Rng rng(5);
  const Intrinsics k = Camera();
  const std::vector<KnownTarget> targets = Targets(200, 0, 0, &rng);
  std::vector<Eigen::Vector2d> detections;
  for (const KnownTarget& t : targets) detections.push_back(*Project(k, t.point_in_world));
  Result<KnownTargetMatcher> matcher = KnownTargetMatcher::Create(MatchOptions{}, 200, 200);
  ASSERT_TRUE(matcher.ok());
  long allocations = 0;
  {
    test_support::AllocationScope scope;
    for (int i = 0; i < 5; ++i) (void)matcher->Match(k, Rigid3{}, 1024, 768, targets, detections);
    allocations = scope.count();
  }
  EXPECT_EQ(allocations, 0);
  EXPECT_EQ(matcher->summary().matched, matcher->summary().projected);
}

}  // namespace
}  // namespace sepadj
