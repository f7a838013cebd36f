// Ground truth of synthetic recordings: the scene's truth survives the
// manifest exactly, lookups work, and every damage is named.
#include "drivers/player/ground_truth.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>

#include "drivers/player/recorder.h"

namespace sepadj::drivers {
namespace {
namespace fs = std::filesystem;

MovingScene TestScene() {
  std::vector<MovingTarget> targets = {{1001, {-400, 0, 0}, {0, 0, -1}, 20, false},
                                       {1, {100, 50, 30}, {0, 0, -1}, 16, true},
                                       {2, {-100, 50, 30}, {0, 1, -1}, 16, true}};
  PartMotion motion;
  motion.rotation_deg_per_s = 6;
  motion.oscillation_amplitude = {40, 0, 0};
  motion.oscillation_period_s = 8;
  return *MovingScene::Create(std::move(targets), motion);
}

TEST(GroundTruth, SceneTruthRoundTripsExactly) {
  const MovingScene scene = TestScene();
  const GroundTruth truth = GroundTruthOfScene(scene, 30, 12);
  ASSERT_EQ(truth.frames.size(), 12u);
  const nlohmann::json j = GroundTruthToJson(truth);
  EXPECT_EQ(j.at("format"), "sepadj.ground_truth/1");
  // Through text, as in a manifest.
  Result<GroundTruth> back = GroundTruthFromJson(nlohmann::json::parse(j.dump()), "m.json");
  ASSERT_TRUE(back.ok()) << back.error().message;
  EXPECT_DOUBLE_EQ(back->frame_rate_hz, 30);
  ASSERT_EQ(back->targets.size(), 3u);
  EXPECT_TRUE(back->targets[1].on_part);
  EXPECT_FALSE(back->targets[0].on_part);
  EXPECT_DOUBLE_EQ(back->targets[0].diameter, 20);
  std::vector<SceneTargetState> states;
  for (uint64_t k = 0; k < 12; ++k) {
    const GroundTruthFrame* f = back->FindSequence(k);
    ASSERT_NE(f, nullptr);
    EXPECT_EQ(f->sequence, k);
    EXPECT_DOUBLE_EQ(f->time_s, k / 30.0);
    scene.TargetsAt(k / 30.0, &states);
    for (const SceneTargetState& s : states) {
      const GroundTruthPoint* p = f->Find(s.id);
      ASSERT_NE(p, nullptr);
      EXPECT_EQ(p->xyz, s.xyz) << "target " << s.id << " frame " << k;
    }
    const Rigid3 pose = scene.PartPose(k / 30.0);
    EXPECT_LT((f->world_from_part.rotation - pose.rotation).norm(), 1e-14);
    EXPECT_EQ(f->world_from_part.translation, pose.translation);
  }
  EXPECT_EQ(back->FindSequence(12), nullptr);
  EXPECT_EQ(back->frames[3].Find(77), nullptr);
}

TEST(GroundTruth, FindSequenceWithGaps) {
  GroundTruth truth = GroundTruthOfScene(TestScene(), 10, 6);
  truth.frames.erase(truth.frames.begin() + 2);  // sequences 0 1 3 4 5
  EXPECT_EQ(truth.FindSequence(2), nullptr);
  ASSERT_NE(truth.FindSequence(4), nullptr);
  EXPECT_EQ(truth.FindSequence(4)->sequence, 4u);
  EXPECT_EQ(truth.FindSequence(0)->sequence, 0u);
}

TEST(GroundTruth, DamageIsNamed) {
  const nlohmann::json good = GroundTruthToJson(GroundTruthOfScene(TestScene(), 30, 3));
  auto error = [](const nlohmann::json& j) {
    Result<GroundTruth> r = GroundTruthFromJson(j, "R/manifest.json");
    return r.ok() ? std::string("(accepted)") : r.error().message;
  };
  nlohmann::json j = good;
  j["format"] = "other/1";
  EXPECT_EQ(error(j),
            "R/manifest.json: ground_truth.format: expected \"sepadj.ground_truth/1\", got "
            "\"other/1\"");
  j = good;
  j["frames"][2]["points"][1]["xyz"] = {1, 2};
  EXPECT_EQ(error(j), "R/manifest.json: ground_truth.frames[2].points[1].xyz: expected 3 numbers");
  j = good;
  j["frames"][1].erase("world_from_part");
  EXPECT_EQ(error(j), "R/manifest.json: ground_truth.frames[1]: missing \"world_from_part\"");
  j = good;
  j["frames"][2]["sequence"] = 1;
  EXPECT_EQ(error(j),
            "R/manifest.json: ground_truth.frames[2].sequence: 1 does not follow 1 (frames must "
            "be in increasing sequence)");
  j = good;
  j["targets"][0]["on_part"] = "no";
  EXPECT_EQ(error(j), "R/manifest.json: ground_truth.targets[0].on_part: expected true or false");
  j = good;
  j["frames"][0]["time_s"] = "zero";
  EXPECT_EQ(error(j), "R/manifest.json: ground_truth.frames[0].time_s: expected a finite number");
  EXPECT_EQ(error(good), "(accepted)");
}

TEST(GroundTruth, RecordingWithoutTruthSaysSo) {
  const fs::path dir =
      fs::temp_directory_path() / ("sepadj_no_truth_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  auto recorder = Recorder::Create(dir.string(), {});
  ASSERT_TRUE(recorder.ok()) << recorder.error().message;
  StreamDescription d{"cam0", 16, 16, PixelFormat::kMono8, 8, 30};
  ASSERT_TRUE((*recorder)->AddCamera("cam0", "test", d).ok());
  Result<GroundTruth> r = ReadGroundTruth(dir.string());
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().message,
            dir.string() +
                "/manifest.json: recording has no ground truth (ground_truth is null; only "
                "recordings made by `sepadj simulate --recording` have one)");
  fs::remove_all(dir);
  Result<GroundTruth> missing = ReadGroundTruth(dir.string());
  ASSERT_FALSE(missing.ok());
  EXPECT_NE(missing.error().message.find(dir.string() + "/manifest.json: cannot open"),
            std::string::npos)
      << missing.error().message;
}

}  // namespace
}  // namespace sepadj::drivers
