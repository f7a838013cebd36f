// `sepadj replay` as a process on a rendered recording: every frame set
// processed, the results file within 0.05 mm of the truth (and the same
// with --preload), the summary's counts and latencies, a camera whose
// calibration no longer fits taken out, and clear errors for a recording
// that does not fit the cell.
#include <gtest/gtest.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "drivers/player/ground_truth.h"
#include "tests/support/process.h"
#include "tests/support/rendered_recording.h"

namespace sepadj {
namespace {

namespace fs = std::filesystem;
using testing::ChildProcess;
using testing::SplitLines;

class ReplayCliTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("sepadj-replay-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path dir_;
};

std::string ReadFile(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

TEST_F(ReplayCliTest, ProcessesEveryFrameSetAndSummarises) {
  const testing::Cell cell = testing::MakeCell();
  const testing::CellRecording rec = testing::WriteCellRecording(cell, 10, (dir_ / "rec").string());
  const fs::path config = dir_ / "cell.yaml", results = dir_ / "r.jsonl";
  // The cell file names another recording for its players: replay
  // overrides it with the one given.
  std::ofstream(config) << testing::CellYaml(
      cell, dir_.string(), "recorded", 0.01, nullptr,
      "solver: {time_budget_us: 0, max_iterations: 50, tolerance: 1.0e-9}\n"
      "outputs:\n  dds: {enabled: false}\n");
  ChildProcess replay({SEPADJ_CLI, "replay", rec.directory, "--config", config.string(), "-o",
                       results.string(), "--json"});
  const std::string out = replay.ReadAll();
  ASSERT_EQ(replay.Wait(), 0) << out;
  const nlohmann::json summary = nlohmann::json::parse(out);
  EXPECT_EQ(summary.at("frame_sets"), 10);
  EXPECT_EQ(summary.at("complete"), 10);
  EXPECT_EQ(summary.at("partial"), 0);
  EXPECT_EQ(summary.at("not_converged"), 0);
  // The recording's cameras share their capture times exactly.
  ASSERT_EQ(summary.at("clock_offset_us").size(), 4u);
  for (const auto& [id, us] : summary.at("clock_offset_us").items()) {
    EXPECT_NEAR(us.get<double>(), 0.0, 1e-6) << id;
  }
  for (const char* stage : {"centroid", "correspond", "adjust", "total"}) {
    const nlohmann::json& q = summary.at("latency_us").at(stage);
    EXPECT_GT(q.at("median").get<double>(), 0.0) << stage;
    EXPECT_LE(q.at("median").get<double>(), q.at("p99").get<double>()) << stage;
    EXPECT_LE(q.at("p99").get<double>(), q.at("max").get<double>()) << stage;
  }
  const std::vector<std::string> lines = SplitLines(ReadFile(results));
  ASSERT_EQ(lines.size(), 10u);
  for (size_t k = 0; k < lines.size(); ++k) {
    const nlohmann::json j = nlohmann::json::parse(lines[k]);
    EXPECT_EQ(j.at("sequence").get<uint64_t>(), k);
    const nlohmann::json& targets = j.at("targets");
    ASSERT_EQ(targets.size(), 6u);
    for (size_t t = 0; t < targets.size(); ++t) {
      const auto xyz = targets[t].at("xyz").get<std::vector<double>>();
      EXPECT_LT((Eigen::Vector3d(xyz[0], xyz[1], xyz[2]) - rec.truth[k][t]).norm(), 0.05)
          << "frame " << k << " target " << t;
    }
  }
  // --preload plays the same frames from memory: the same targets, to the bit.
  const fs::path preloaded = dir_ / "preloaded.jsonl";
  ChildProcess again({SEPADJ_CLI, "replay", rec.directory, "--config", config.string(), "-o",
                      preloaded.string(), "--preload", "--json"});
  const std::string out_again = again.ReadAll();
  ASSERT_EQ(again.Wait(), 0) << out_again;
  EXPECT_EQ(nlohmann::json::parse(out_again).at("frame_sets"), 10);
  const std::vector<std::string> lines_again = SplitLines(ReadFile(preloaded));
  ASSERT_EQ(lines_again.size(), lines.size());
  for (size_t k = 0; k < lines.size(); ++k) {
    EXPECT_EQ(nlohmann::json::parse(lines_again[k]).at("targets"),
              nlohmann::json::parse(lines[k]).at("targets"))
        << "frame set " << k;
  }
}

// The demo cell rendered with its ground truth (sepadj simulate), replayed
// by a cell file that lists only half of the part's targets and finds the
// others as new targets: the summary scores both against the truth, the
// listed ones by id, the new ones by the nearest unlisted true target.
TEST_F(ReplayCliTest, ScoresListedAndNewTargetsAgainstTheGroundTruth) {
  const std::string demo = std::string(SEPADJ_SOURCE_DIR) + "/config/demo.yaml";
  const fs::path rec = dir_ / "rec";
  ChildProcess sim(
      {SEPADJ_CLI, "simulate", "--config", demo, "--recording", rec.string(), "--frames", "20"});
  const std::string sim_out = sim.ReadAll();
  ASSERT_EQ(sim.Wait(), 0) << sim_out;
  // Part targets 13-24 left out of the cell file; new targets on.
  std::string yaml;
  int left_out = 0;
  for (const std::string& line : SplitLines(ReadFile(demo))) {
    int id = 0;
    if (std::sscanf(line.c_str(), "    - {id: %d,", &id) == 1 && id >= 13 && id <= 24) {
      ++left_out;
      continue;
    }
    const size_t profile = line.find("cyclonedds-loopback.xml");  // relative to config/
    yaml += (profile == std::string::npos ? line
                                          : line.substr(0, profile) + SEPADJ_SOURCE_DIR +
                                                "/config/" + line.substr(profile)) +
            "\n";
  }
  ASSERT_EQ(left_out, 12);
  // No solver budget: the counts below are of every set measured, and
  // under ASan beside a loaded ctest -j the demo's 2 ms can be gone before
  // a set's first iteration (then nothing of that set is measured:
  // MeasurementPipeline.SetTheBudgetEndedBeforeItsFirstIterationMeasuresNothing).
  const std::string budget = "time_budget_us: 2000";
  ASSERT_NE(yaml.find(budget), std::string::npos);
  yaml.replace(yaml.find(budget), budget.size(), "time_budget_us: 0");
  yaml += "correspondence: {new_targets: 32}\n";
  const fs::path config = dir_ / "cell.yaml";
  std::ofstream(config) << yaml;
  ChildProcess replay({SEPADJ_CLI, "replay", rec.string(), "--config", config.string(), "--json"});
  const std::string out = replay.ReadAll();
  ASSERT_EQ(replay.Wait(), 0) << out;
  const nlohmann::json truth = nlohmann::json::parse(out).at("truth");
  // The listed part targets (12; the control is fixed, not measured), in
  // all 20 frame sets.
  EXPECT_EQ(truth.at("points").get<int>(), 20 * 12) << truth.dump();
  EXPECT_LT(truth.at("rms_3d").get<double>(), 0.05);  // mm
  EXPECT_GT(truth.at("normalised_rms").get<double>(), 0.6);
  EXPECT_LT(truth.at("normalised_rms").get<double>(), 1.6);
  // The 12 left out: one id each, kept; measured from the second set on.
  const nlohmann::json& found = truth.at("new_targets");
  EXPECT_EQ(found.at("true_targets_not_in_cell").get<int>(), 12);
  EXPECT_EQ(found.at("true_targets").get<int>(), 12);
  EXPECT_EQ(found.at("ids").get<int>(), 12);
  EXPECT_EQ(found.at("id_changes").get<int>(), 0);
  EXPECT_EQ(found.at("unmatched").get<int>(), 0);
  EXPECT_GE(found.at("points").get<int>(), 12 * 18) << found.dump();
  EXPECT_LT(found.at("rms_3d").get<double>(), 0.05);
  EXPECT_LT(found.at("normalised_rms").get<double>(), 1.6);
}

// The demo cell rendered with cam3's fx 0.4 % longer than its cell file
// says (a knocked lens, a focus change) and replayed with the cell file:
// its targets still match within the gate, but no pose fits them. With
// four cameras its error spreads into the other three (3D error RMS 0.24
// mm, sigma0 6.7 if it stays in; none of them stands out), so it is found
// by solving without each camera in turn, and taken out of the network in
// every frame set from then on (summary: out_of_network); the other three
// measure the part as well as four do.
TEST_F(ReplayCliTest, CameraWhoseInteriorChangedIsTakenOutOfTheNetwork) {
  const std::string demo = ReadFile(std::string(SEPADJ_SOURCE_DIR) + "/config/demo.yaml");
  const std::string nominal = "intrinsics: {fx: 1400, fy: 1400, cx: 511.5, cy: 511.5}";
  const size_t cam3 = demo.rfind(nominal);
  ASSERT_NE(cam3, std::string::npos);
  ASSERT_NE(demo.find("  - id: cam3"), std::string::npos);
  ASSERT_LT(demo.find("  - id: cam3"), cam3);
  std::string changed = demo;
  changed.replace(cam3, nominal.size(), "intrinsics: {fx: 1405.6, fy: 1400, cx: 511.5, cy: 511.5}");
  auto absolute_profile = [](std::string text) {
    const std::string profile = "profile: cyclonedds-loopback.xml";
    const size_t at = text.find(profile);
    if (at != std::string::npos) {
      text.replace(
          at, profile.size(),
          "profile: " + std::string(SEPADJ_SOURCE_DIR) + "/config/cyclonedds-loopback.xml");
    }
    return text;
  };
  const fs::path rendered = dir_ / "rendered.yaml", config = dir_ / "cell.yaml", rec = dir_ / "rec";
  std::ofstream(rendered) << absolute_profile(changed);
  // No solver budget: the search's five solves always fit (under ASan the
  // demo's 2 ms holds the frame's own solve but not one more).
  std::string unbounded = demo;
  const std::string budget = "time_budget_us: 2000";
  ASSERT_NE(unbounded.find(budget), std::string::npos);
  unbounded.replace(unbounded.find(budget), budget.size(), "time_budget_us: 0");
  std::ofstream(config) << absolute_profile(unbounded);
  ChildProcess sim({SEPADJ_CLI, "simulate", "--config", rendered.string(), "--recording",
                    rec.string(), "--frames", "12"});
  const std::string sim_out = sim.ReadAll();
  ASSERT_EQ(sim.Wait(), 0) << sim_out;
  const fs::path results = dir_ / "r.jsonl";
  ChildProcess replay({SEPADJ_CLI, "replay", rec.string(), "--config", config.string(), "-o",
                       results.string(), "--json"});
  const std::string out = replay.ReadAll();
  ASSERT_EQ(replay.Wait(), 0) << out;
  const nlohmann::json summary = nlohmann::json::parse(out);
  EXPECT_EQ(summary.at("frame_sets"), 12);
  ASSERT_TRUE(summary.at("out_of_network").contains("cam3")) << out;
  EXPECT_EQ(summary.at("out_of_network").size(), 1u) << out;
  const int out_sets = summary.at("out_of_network").at("cam3").get<int>();
  EXPECT_EQ(out_sets, 12) << out;
  EXPECT_EQ(summary.at("camera_missing").get<int>(), out_sets);
  // From then on every set, measured by the other three as well as four
  // sound cameras measure (3D error RMS 0.032 mm; 0.24 with cam3 in).
  auto truth = drivers::ReadGroundTruth(rec.string());
  ASSERT_TRUE(truth.ok()) << truth.error().message;
  const std::vector<std::string> lines = SplitLines(ReadFile(results));
  ASSERT_EQ(lines.size(), 12u);
  bool out_yet = false;
  for (const std::string& line : lines) {
    const nlohmann::json j = nlohmann::json::parse(line);
    const uint64_t seq = j.at("sequence").get<uint64_t>();
    const bool missing = (j.at("flags").get<uint32_t>() & 0x1) != 0;
    EXPECT_TRUE(missing || !out_yet) << "set " << seq << ": cam3 back in";
    out_yet = out_yet || missing;
    if (!missing) continue;
    const drivers::GroundTruthFrame* gt = truth->FindSequence(seq);
    ASSERT_NE(gt, nullptr) << seq;
    double sum_sq = 0;
    int n = 0;
    for (const nlohmann::json& t : j.at("targets")) {
      if (!(t.at("flags").get<uint32_t>() & 0x1)) continue;  // measured only
      const drivers::GroundTruthPoint* p = gt->Find(t.at("id").get<int64_t>());
      ASSERT_NE(p, nullptr);
      const auto xyz = t.at("xyz").get<std::vector<double>>();
      sum_sq += (Eigen::Vector3d(xyz[0], xyz[1], xyz[2]) - p->xyz).squaredNorm();
      ++n;
    }
    ASSERT_GE(n, 20) << "set " << seq;
    EXPECT_LT(std::sqrt(sum_sq / n), 0.06) << "set " << seq;  // mm
  }
}

TEST_F(ReplayCliTest, RecordingWithoutTheCellsCameraIsRefused) {
  testing::Cell cell = testing::MakeCell();
  const testing::CellRecording rec = testing::WriteCellRecording(cell, 1, (dir_ / "rec").string());
  std::vector<Camera> renamed = cell.cameras;
  renamed[2].id = "cam9";
  const fs::path config = dir_ / "cell.yaml";
  std::ofstream(config) << testing::CellYaml(cell, rec.directory, "max", 0, &renamed,
                                             "outputs:\n  dds: {enabled: false}\n");
  ChildProcess replay({SEPADJ_CLI, "replay", rec.directory, "--config", config.string()},
                      /*capture_stderr=*/true);
  const std::string out = replay.ReadAll();
  EXPECT_EQ(replay.Wait(), 2);
  EXPECT_NE(out.find("sepadj replay: " + rec.directory + " has no camera 'cam9' (camera of " +
                     config.string() + ")"),
            std::string::npos)
      << out;
}

}  // namespace
}  // namespace sepadj
