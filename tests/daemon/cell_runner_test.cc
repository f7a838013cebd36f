// The running cell on a recording: player sources, camera threads, sync,
// pipeline. Every recorded frame set is processed once and in order, the
// results agree with the renderer's truth, and a camera whose frames are
// damaged drops out of those sets (flagged) while the others measure.
#include "daemon/service/cell_runner.h"

#include <gtest/gtest.h>

#include <chrono>
#include <filesystem>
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

}  // namespace
}  // namespace sepadj
