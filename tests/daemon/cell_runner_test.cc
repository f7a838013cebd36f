// The running cell on a recording: player sources, camera threads, sync,
// pipeline. Every recorded frame set is processed once and in order, the
// results agree with the renderer's truth, and a camera whose frames are
// damaged drops out of those sets (flagged) while the others measure.
// SIGHUP's camera changes: what needs a restart is refused by name, a
// changed camera is re-opened while the others go on, and settings that
// fail put the running ones back.
#include "daemon/service/cell_runner.h"

#include <gtest/gtest.h>

#include <chrono>
#include <filesystem>
#include <map>
#include <mutex>
#include <thread>
#include <vector>

#include "daemon/config/cell_config.h"
#include "tests/support/rendered_recording.h"

namespace sepadj {
namespace {

namespace fs = std::filesystem;

const char* kExtra =
    "solver: {method: accelerated, max_iterations: 50, time_budget_us: 0, tolerance: 1.0e-9, "
    "datum: control}\n"
    "sync: {mode: sequence, max_wait_ms: 200, incomplete: partial, min_cameras: 2}\n"
    "outputs:\n  dds: {enabled: false}\n";

struct Collected {
  std::mutex mutex;
  std::vector<output::FrameOutput> frames;
};

fs::path TempDir(const std::string& name) {
  const fs::path dir =
      fs::temp_directory_path() / ("sepadj_runner_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  return dir;
}

std::vector<output::FrameOutput> Replay(const config::CellConfig& cell) {
  service::RunnerOptions options;
  options.max_pace = true;
  options.lossless = true;
  auto runner = service::CellRunner::Create(cell, options);
  EXPECT_TRUE(runner.ok()) << (runner.ok() ? "" : runner.error().message);
  if (!runner.ok()) return {};
  Collected collected;
  // Copying a frame allocates: acceptable in this test's callback, not in
  // the daemon's (which copies into the output queue's reserved slots).
  Status started = (*runner)->Start([&](const output::FrameOutput& f) {
    std::lock_guard<std::mutex> lock(collected.mutex);
    collected.frames.push_back(f);
  });
  EXPECT_TRUE(started.ok()) << started.message();
  const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(120);
  while (!(*runner)->finished() && std::chrono::steady_clock::now() < give_up) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  EXPECT_TRUE((*runner)->finished());
  (*runner)->Stop();
  return std::move(collected.frames);
}

TEST(CellRunner, ReplaysEveryFrameSetOnceInOrderAgreeingWithTheTruth) {
  const testing::Cell cell = testing::MakeCell();
  const fs::path dir = TempDir("replay");
  const testing::CellRecording rec = testing::WriteCellRecording(cell, 8, (dir / "rec").string());
  // The cameras start 1 mm off their true poses; weighted control (0.01 mm)
  // so that the control targets are measured too.
  std::vector<Camera> start = cell.cameras;
  for (Camera& c : start) c.cam_from_world.translation += Eigen::Vector3d(0.6, -0.4, 0.5);
  auto config =
      config::ParseCellConfig(testing::CellYaml(cell, rec.directory, "max", 0.01, &start, kExtra),
                              "cell.yaml", dir.string());
  ASSERT_TRUE(config.ok()) << config.error().message;
  const std::vector<output::FrameOutput> frames = Replay(*config);
  ASSERT_EQ(frames.size(), 8u);
  for (size_t k = 0; k < frames.size(); ++k) {
    const output::FrameOutput& f = frames[k];
    EXPECT_EQ(f.sequence, k);
    EXPECT_EQ(f.flags & (output::kFrameCameraMissing | output::kFrameDegenerate), 0u) << k;
    EXPECT_TRUE(f.solver.converged) << k;
    EXPECT_GT(f.solver.latency.centroid, 0.0f);
    EXPECT_GE(f.solver.latency.total, f.solver.latency.adjust);
    ASSERT_EQ(f.targets.size(), 6u);  // the control targets of the cell file
    for (size_t t = 0; t < f.targets.size(); ++t) {
      const output::TargetOutput& target = f.targets[t];
      ASSERT_TRUE(target.flags & output::kTargetMeasured) << "frame " << k << " target " << t;
      EXPECT_GE(target.rays, 3);
      EXPECT_LT((target.xyz - rec.truth[k][t]).norm(), 0.05) << "frame " << k << " target " << t;
    }
    // The camera poses, re-oriented from the control.
    for (const output::CameraPoseOutput& p : f.poses) {
      EXPECT_LT((p.center - cell.cameras[p.camera].cam_from_world.Center()).norm(), 0.5)
          << "frame " << k << " camera " << p.camera;
    }
  }
  fs::remove_all(dir);
}

// correspondence.new_targets: the part's 12 targets are not in this cell
// file (control only); the daemon's pipeline finds them by multi-view
// matching, gives each a new id above the cell's and keeps it, and
// measures them against the truth.
TEST(CellRunner, TargetsNotInTheCellFileGetNewIdsAndAreMeasured) {
  const testing::Cell cell = testing::MakeCell();
  const fs::path dir = TempDir("new_targets");
  const testing::CellRecording rec = testing::WriteCellRecording(cell, 12, (dir / "rec").string());
  auto config = config::ParseCellConfig(
      testing::CellYaml(cell, rec.directory, "max", 0.01, nullptr,
                        std::string(kExtra) + "correspondence: {new_targets: 32}\n"),
      "cell.yaml", dir.string());
  ASSERT_TRUE(config.ok()) << config.error().message;
  const std::vector<output::FrameOutput> frames = Replay(*config);
  ASSERT_EQ(frames.size(), 12u);
  int64_t max_cell_id = 0;
  for (const config::ControlTarget& c : config->control) max_cell_id = std::max(max_cell_id, c.id);
  std::map<int64_t, size_t> truth_of_id;  // new id -> part target (truth index)
  for (size_t k = 0; k < frames.size(); ++k) {
    const output::FrameOutput& f = frames[k];
    ASSERT_GE(f.targets.size(), 6u);
    int measured_new = 0;
    for (size_t t = 6; t < f.targets.size(); ++t) {
      const output::TargetOutput& target = f.targets[t];
      EXPECT_GT(target.id, max_cell_id);
      if (!(target.flags & output::kTargetMeasured)) continue;
      ++measured_new;
      // The nearest true target, which must be one of the part's.
      size_t nearest = 0;
      for (size_t i = 1; i < rec.truth[k].size(); ++i) {
        if ((rec.truth[k][i] - target.xyz).norm() < (rec.truth[k][nearest] - target.xyz).norm())
          nearest = i;
      }
      EXPECT_FALSE(cell.targets[nearest].control) << "frame " << k << " id " << target.id;
      EXPECT_LT((rec.truth[k][nearest] - target.xyz).norm(), 0.05)
          << "frame " << k << " id " << target.id;
      // An id stays with its target.
      auto [it, inserted] = truth_of_id.emplace(target.id, nearest);
      EXPECT_EQ(it->second, nearest) << "id " << target.id << " moved to another target";
    }
    // Found in the first frame set, reported once confirmed in the next.
    if (k >= 1) {
      EXPECT_EQ(measured_new, 12) << "frame " << k;
    }
  }
  EXPECT_EQ(truth_of_id.size(), 12u);  // one id per part target, kept
  fs::remove_all(dir);
}

TEST(CellRunner, DamagedFramesOfOneCameraLeaveItOutOfThoseSets) {
  const testing::Cell cell = testing::MakeCell();
  const fs::path dir = TempDir("damaged");
  const testing::CellRecording rec = testing::WriteCellRecording(cell, 6, (dir / "rec").string());
  // cam2's frames 3 and 4 are lost from the disk.
  for (int k : {3, 4}) {
    char name[64];
    std::snprintf(name, sizeof name, "frame_%08d.pgm", k);
    ASSERT_TRUE(fs::remove(dir / "rec" / "cam2" / name)) << name;
  }
  auto config =
      config::ParseCellConfig(testing::CellYaml(cell, rec.directory, "max", 0.01, nullptr, kExtra),
                              "cell.yaml", dir.string());
  ASSERT_TRUE(config.ok()) << config.error().message;
  const std::vector<output::FrameOutput> frames = Replay(*config);
  ASSERT_EQ(frames.size(), 6u);
  for (size_t k = 0; k < frames.size(); ++k) {
    const bool damaged = k == 3 || k == 4;
    EXPECT_EQ((frames[k].flags & output::kFrameCameraMissing) != 0, damaged) << k;
    for (const output::TargetOutput& t : frames[k].targets) {
      EXPECT_TRUE(t.flags & output::kTargetMeasured) << "frame " << k << " target " << t.id;
      if (damaged) {
        EXPECT_LE(t.rays, 3);
      }
    }
  }
  fs::remove_all(dir);
}

TEST(CellRunner, RefusesACalibrationForAnotherImageSize) {
  testing::Cell cell = testing::MakeCell();
  const fs::path dir = TempDir("size");
  const testing::CellRecording rec = testing::WriteCellRecording(cell, 1, (dir / "rec").string());
  std::vector<Camera> wrong = cell.cameras;
  wrong[1].width = 800;
  auto config = config::ParseCellConfig(
      testing::CellYaml(cell, rec.directory, "max", 0, &wrong, kExtra), "cell.yaml", dir.string());
  ASSERT_TRUE(config.ok()) << config.error().message;
  auto runner = service::CellRunner::Create(*config, {});
  ASSERT_TRUE(runner.ok()) << runner.error().message;
  const Status s = (*runner)->Start(nullptr);
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.message(),
            "camera cam1: the source delivers 640x480 frames, the calibration is for 800x480");
  fs::remove_all(dir);
}

// Waits (at most 60 s, a bound against hanging) until `done` holds.
template <class F>
bool WaitUntil(F done) {
  const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  while (!done()) {
    if (std::chrono::steady_clock::now() > give_up) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return true;
}

TEST(CellRunner, CameraChangesThatNeedARestartAreRefusedByName) {
  const testing::Cell cell = testing::MakeCell();
  const fs::path dir = TempDir("changes");
  const testing::CellRecording rec = testing::WriteCellRecording(cell, 1, (dir / "rec").string());
  auto config = config::ParseCellConfig(
      testing::CellYaml(cell, rec.directory, "recorded", 0.01, nullptr, kExtra), "cell.yaml",
      dir.string());
  ASSERT_TRUE(config.ok()) << config.error().message;
  auto runner = service::CellRunner::Create(*config, {});
  ASSERT_TRUE(runner.ok()) << runner.error().message;

  auto same = (*runner)->ChangedCameras(*config);
  ASSERT_TRUE(same.ok()) << same.error().message;
  EXPECT_TRUE(same->empty());

  config::CellConfig changed = *config;
  changed.cameras[2].settings.pace = "max";
  auto one = (*runner)->ChangedCameras(changed);
  ASSERT_TRUE(one.ok()) << one.error().message;
  EXPECT_EQ(*one, std::vector<int>{2});

  config::CellConfig recalibrated = *config;
  recalibrated.cameras[1].camera.intrinsics[opencv_index::kFx] += 1;
  recalibrated.cameras[3].id = "cam9";
  auto refused = (*runner)->ChangedCameras(recalibrated);
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.error().message,
            "cell.yaml:\n"
            "  camera cam1: its calibration changed: the measurement network is built on it, "
            "restart the service to apply it\n"
            "  cameras[3]: camera cam9 where cam3 runs: renaming or reordering cameras needs a "
            "restart");

  config::CellConfig fewer = *config;
  fewer.cameras.pop_back();
  auto removed = (*runner)->ChangedCameras(fewer);
  ASSERT_FALSE(removed.ok());
  EXPECT_EQ(removed.error().message,
            "cell.yaml: the cell has 3 cameras, the running one 4: adding or removing cameras "
            "needs a restart of the service");
  fs::remove_all(dir);
}

TEST(CellRunner, ReopensAChangedCameraWhileTheOthersMeasure) {
  const testing::Cell cell = testing::MakeCell();
  const fs::path dir = TempDir("reopen");
  testing::RecordingOptions ro;
  ro.rate_hz = 20;
  const testing::CellRecording rec =
      testing::WriteCellRecording(cell, 120, (dir / "rec").string(), ro);
  auto config = config::ParseCellConfig(
      testing::CellYaml(cell, rec.directory, "recorded", 0.01, nullptr, kExtra), "cell.yaml",
      dir.string());
  ASSERT_TRUE(config.ok()) << config.error().message;
  auto created = service::CellRunner::Create(*config, {});
  ASSERT_TRUE(created.ok()) << created.error().message;
  service::CellRunner& runner = **created;
  ASSERT_TRUE(runner.Start(nullptr).ok());
  ASSERT_TRUE(WaitUntil([&] { return runner.frame_sets() >= 5; }));

  // Settings that fail on opening (the recording is gone): logged, the
  // running ones are put back and the camera delivers again.
  config::CellConfig broken = *config;
  broken.cameras[1].settings.recording = (dir / "gone").string();
  auto c = runner.ChangedCameras(broken);
  ASSERT_TRUE(c.ok()) << c.error().message;
  ASSERT_EQ(*c, std::vector<int>{1});
  ASSERT_TRUE(runner.ReopenCameras(broken, *c).ok());
  ASSERT_TRUE(WaitUntil([&] { return runner.Counters()[1].reopen_failures == 1; }));
  uint64_t frames = runner.Counters()[1].frames;
  EXPECT_TRUE(WaitUntil([&] { return runner.Counters()[1].frames >= frames + 5; }));
  EXPECT_EQ(runner.Counters()[1].reopened, 0u);
  // Still the running settings: nothing changed to re-open.
  auto unchanged = runner.ChangedCameras(*config);
  ASSERT_TRUE(unchanged.ok());
  EXPECT_TRUE(unchanged->empty());

  // New settings that work: the camera is re-opened (its recording plays
  // from the start, as fast as it can be read) and delivers; the other
  // cameras' frames flowed meanwhile.
  config::CellConfig faster = *config;
  faster.cameras[1].settings.pace = "max";
  c = runner.ChangedCameras(faster);
  ASSERT_TRUE(c.ok());
  ASSERT_EQ(*c, std::vector<int>{1});
  // (The count is read before the re-opening: at `pace: max` the 120 frames
  // may all be played before this thread sees `reopened`, and a count
  // read then would wait for frames that never come. The old player adds
  // at most a few at 20 Hz while it is being closed; +40 leaves >= 20 for
  // the new one.)
  const uint64_t others = runner.Counters()[0].frames;
  frames = runner.Counters()[1].frames;
  ASSERT_TRUE(runner.ReopenCameras(faster, *c).ok());
  ASSERT_TRUE(WaitUntil([&] { return runner.Counters()[1].reopened == 1; }));
  EXPECT_TRUE(WaitUntil([&] { return runner.Counters()[1].frames >= frames + 40; }));
  EXPECT_GT(runner.Counters()[0].frames, others);
  EXPECT_EQ(runner.Counters()[1].reopen_failures, 1u);
  // The new settings are the running ones now.
  auto after = runner.ChangedCameras(faster);
  ASSERT_TRUE(after.ok());
  EXPECT_TRUE(after->empty());
  runner.Stop();
  fs::remove_all(dir);
}

}  // namespace
}  // namespace sepadj
