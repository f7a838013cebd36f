// MovingScene: the part moves rigidly, control stays, the motion has the
// documented closed form, and Create refuses what it must.
#include "core/sim/moving_scene.h"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

namespace sepadj {
namespace {

PartMotion TestMotion() {
  PartMotion m;
  m.center = {10, -20, 5};
  m.axis = {0, 0, 2};  // not unit on purpose
  m.rotation_deg_per_s = 6;
  m.oscillation_amplitude = {40, 0, 0};
  m.oscillation_period_s = 8;
  return m;
}

std::vector<MovingTarget> TestTargets() {
  std::vector<MovingTarget> t;
  t.push_back({1001, {-400, -400, 0}, {0, 0, 1}, 10, false});
  t.push_back({1002, {400, 400, 0}, {0, 0, 3}, 10, false});
  t.push_back({1, {-150, -100, 150}, {0, 0, 1}, 8, true});
  t.push_back({2, {150, -100, 150}, {0, 0, 1}, 8, true});
  t.push_back({3, {150, 100, 50}, {1, 0, 0}, 8, true});
  t.push_back({4, {-150, 100, 100}, {0, -1, 1}, 8, true});
  return t;
}

TEST(MovingScene, PoseAtZeroIsIdentity) {
  Result<MovingScene> scene = MovingScene::Create(TestTargets(), TestMotion());
  ASSERT_TRUE(scene.ok()) << scene.error().message;
  const Rigid3 pose = scene->PartPose(0);
  EXPECT_LT((pose.rotation - Eigen::Matrix3d::Identity()).norm(), 1e-15);
  EXPECT_LT(pose.translation.norm(), 1e-12);
  std::vector<SceneTargetState> states;
  scene->TargetsAt(0, &states);
  ASSERT_EQ(states.size(), 6u);
  EXPECT_EQ(states[3].id, 2);
  EXPECT_LT((states[3].xyz - Eigen::Vector3d(150, -100, 150)).norm(), 1e-12);
  // Normals are stored unit.
  EXPECT_NEAR(states[1].normal.norm(), 1, 1e-15);
  EXPECT_NEAR(states[5].normal.y(), -std::sqrt(0.5), 1e-15);
}

TEST(MovingScene, PartMovesRigidlyControlStays) {
  Result<MovingScene> scene = MovingScene::Create(TestTargets(), TestMotion());
  ASSERT_TRUE(scene.ok());
  std::vector<SceneTargetState> at0, at;
  scene->TargetsAt(0, &at0);
  for (double t : {0.1, 1.7, 3.3, 12.9}) {
    scene->TargetsAt(t, &at);
    for (std::size_t i = 0; i < at.size(); ++i) {
      if (!at[i].on_part) {
        EXPECT_EQ(at[i].xyz, at0[i].xyz) << "control target " << at[i].id << " moved";
        EXPECT_EQ(at[i].normal, at0[i].normal);
        continue;
      }
      EXPECT_GT((at[i].xyz - at0[i].xyz).norm(), 0.1) << "part target " << at[i].id << " at " << t;
      for (std::size_t j = 0; j < at.size(); ++j) {
        if (!at[j].on_part) continue;
        EXPECT_NEAR((at[i].xyz - at[j].xyz).norm(), (at0[i].xyz - at0[j].xyz).norm(), 1e-9);
      }
      // The normal keeps its angle to the part's other points.
      EXPECT_NEAR(at[i].normal.dot(at[2].xyz - at[i].xyz),
                  at0[i].normal.dot(at0[2].xyz - at0[i].xyz), 1e-9);
    }
  }
}

TEST(MovingScene, ClosedFormOfTheMotion) {
  PartMotion m = TestMotion();
  m.rotation_deg_per_s = 0;
  Result<MovingScene> translating = MovingScene::Create(TestTargets(), m);
  ASSERT_TRUE(translating.ok());
  // A quarter period: the full amplitude; half a period: back at zero.
  EXPECT_LT((translating->PartPose(2).translation - Eigen::Vector3d(40, 0, 0)).norm(), 1e-12);
  EXPECT_LT(translating->PartPose(4).translation.norm(), 1e-12);
  EXPECT_LT((translating->PartPose(6).translation - Eigen::Vector3d(-40, 0, 0)).norm(), 1e-12);

  m = TestMotion();
  m.oscillation_amplitude.setZero();
  Result<MovingScene> rotating = MovingScene::Create(TestTargets(), m);
  ASSERT_TRUE(rotating.ok());
  // 15 s at 6 deg/s: 90 degrees about +z through the centre (10, -20, 5).
  const Rigid3 pose = rotating->PartPose(15);
  EXPECT_LT((pose * m.center - m.center).norm(), 1e-12);  // the centre stays
  const Eigen::Vector3d x = m.center + Eigen::Vector3d(100, 0, 7);
  EXPECT_LT((pose * x - (m.center + Eigen::Vector3d(0, 100, 7))).norm(), 1e-10);

  // Both together: rotation first, then the shift.
  Result<MovingScene> both = MovingScene::Create(TestTargets(), TestMotion());
  ASSERT_TRUE(both.ok());
  const Rigid3 p = both->PartPose(2);
  const Rigid3 r = rotating->PartPose(2);
  EXPECT_LT((p.rotation - r.rotation).norm(), 1e-15);
  EXPECT_LT((p.translation - r.translation - Eigen::Vector3d(40, 0, 0)).norm(), 1e-12);
}

TEST(MovingScene, NoAllocationWithCapacity) {
  Result<MovingScene> scene = MovingScene::Create(TestTargets(), TestMotion());
  ASSERT_TRUE(scene.ok());
  std::vector<SceneTargetState> states;
  states.reserve(scene->size());
  const SceneTargetState* data = states.data();
  scene->TargetsAt(1.5, &states);
  EXPECT_EQ(states.data(), data);
  EXPECT_EQ(states.size(), scene->size());
}

TEST(MovingScene, CreateRefusesBadScenes) {
  auto error = [](std::vector<MovingTarget> t, PartMotion m) {
    Result<MovingScene> r = MovingScene::Create(std::move(t), m);
    return r.ok() ? std::string("(accepted)") : r.error().message;
  };
  std::vector<MovingTarget> t = TestTargets();
  t[4].id = 1;
  EXPECT_EQ(error(t, TestMotion()), "scene: target 1 (index 4): duplicate id (also index 2)");
  t = TestTargets();
  t[1].diameter = 0;
  EXPECT_EQ(error(t, TestMotion()),
            "scene: target 1002 (index 1): diameter must be > 0, got 0.000000");
  t = TestTargets();
  t[2].normal.setZero();
  EXPECT_EQ(error(t, TestMotion()),
            "scene: target 1 (index 2): normal must have a finite, non-zero length");
  PartMotion m = TestMotion();
  m.axis.setZero();
  EXPECT_EQ(error(TestTargets(), m), "scene: motion.axis must have a finite, non-zero length");
  m = TestMotion();
  m.oscillation_period_s = 0;
  EXPECT_EQ(error(TestTargets(), m),
            "scene: motion.oscillation_period_s must be > 0 when an amplitude is set, got "
            "0.000000");
  // Without an amplitude, the period does not matter.
  m.oscillation_amplitude.setZero();
  EXPECT_EQ(error(TestTargets(), m), "(accepted)");
}

}  // namespace
}  // namespace sepadj
