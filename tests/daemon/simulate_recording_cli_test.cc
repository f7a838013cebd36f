// sepadj simulate --config --recording, run as a process: the recording
// plays back the frames the synthetic source renders, and its ground truth
// is the cell's scene at the frame times.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "daemon/config/cell_config.h"
#include "daemon/config/scene_from_cell.h"
#include "daemon/config/synthetic_cell.h"
#include "drivers/player/ground_truth.h"
#include "drivers/player/player_source.h"

namespace sepadj {
namespace {
namespace fs = std::filesystem;

// Two small cameras 1 m from a plate, one of them declared as a GigE
// camera: simulate renders it all the same.
const char* kCell = R"(system_id: sim-test
cameras:
  - id: left
    driver: synthetic
    settings: {seed: 3}
    calibration:
      model: opencv
      width: 320
      height: 240
      intrinsics: {fx: 400, fy: 400, cx: 159.5, cy: 119.5, k1: -0.02}
    pose: {rotation_vector: [0, -0.2915, 0], translation: [0, 0, 1044]}
  - id: right
    driver: aravis
    settings: {address: 127.0.0.1}
    calibration:
      model: opencv
      width: 320
      height: 240
      intrinsics: {fx: 400, fy: 400, cx: 159.5, cy: 119.5}
    pose: {rotation_vector: [0, 0.2915, 0], translation: [0, 0, 1044]}
control:
  diameter: 20
  points:
    - {id: 101, xyz: [-150, -100, 0]}
    - {id: 102, xyz: [150, -100, 0]}
    - {id: 103, xyz: [0, 120, 0]}
targets:
  diameter: 16
  points:
    - {id: 1, xyz: [-60, -30, 40]}
    - {id: 2, xyz: [60, -30, 40]}
    - {id: 3, xyz: [0, 40, 40]}
scene:
  motion: {rotation_deg_per_s: 10, oscillation_mm: [20, 0, 0], oscillation_period_s: 2}
  signal_e: 2500
)";

class SimulateRecordingCli : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("sepadj_simulate_cli_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    std::ofstream(dir_ / "cell.yaml") << kCell;
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::string Path(const std::string& name) const { return (dir_ / name).string(); }

  // Exit code; stdout and stderr in out_ and err_.
  int Run(const std::string& args) {
    const std::string command = std::string(SEPADJ_CLI) + " simulate " + args + " > " +
                                Path("stdout.txt") + " 2> " + Path("stderr.txt");
    const int status = std::system(command.c_str());
    out_ = Read(Path("stdout.txt"));
    err_ = Read(Path("stderr.txt"));
    return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  }
  static std::string Read(const std::string& path) {
    std::ifstream in(path);
    std::stringstream s;
    s << in.rdbuf();
    return s.str();
  }

  fs::path dir_;
  std::string out_, err_;
};

TEST_F(SimulateRecordingCli, RecordingHoldsTheRenderedFramesAndTheTruth) {
  const std::string rec = Path("rec");
  ASSERT_EQ(Run("--config " + Path("cell.yaml") + " --recording " + rec + " --frames 5 --rate 20"),
            0)
      << err_;
  EXPECT_NE(out_.find("rendered 2 camera(s) x 5 frames at 20 Hz (6 targets)"), std::string::npos)
      << out_;
  EXPECT_EQ(err_, "");  // no progress line without a terminal

  Result<config::CellConfig> cell = config::LoadCellConfig(Path("cell.yaml"));
  ASSERT_TRUE(cell.ok()) << cell.error().message;
  Result<MovingScene> scene = config::SceneFromCell(*cell);
  ASSERT_TRUE(scene.ok());
  auto shared = std::make_shared<const MovingScene>(std::move(*scene));

  // The ground truth is the scene at k / 20 s.
  Result<drivers::GroundTruth> truth = drivers::ReadGroundTruth(rec);
  ASSERT_TRUE(truth.ok()) << truth.error().message;
  ASSERT_EQ(truth->frames.size(), 5u);
  EXPECT_DOUBLE_EQ(truth->frame_rate_hz, 20);
  std::vector<SceneTargetState> states;
  for (uint64_t k = 0; k < 5; ++k) {
    const drivers::GroundTruthFrame* f = truth->FindSequence(k);
    ASSERT_NE(f, nullptr);
    EXPECT_DOUBLE_EQ(f->time_s, k / 20.0);
    shared->TargetsAt(k / 20.0, &states);
    ASSERT_EQ(f->points.size(), 6u);
    for (const SceneTargetState& s : states) {
      ASSERT_NE(f->Find(s.id), nullptr);
      EXPECT_EQ(f->Find(s.id)->xyz, s.xyz);
    }
  }
  // The calibration snapshot: both cameras and the control targets.
  Result<drivers::Manifest> manifest = drivers::ReadManifest(rec);
  ASSERT_TRUE(manifest.ok());
  ASSERT_TRUE(manifest->finished);
  EXPECT_EQ(manifest->calibration.at("format"), "sepadj.network/1");
  EXPECT_EQ(manifest->calibration.at("cameras").size(), 2u);
  EXPECT_EQ(manifest->calibration.at("points").size(), 3u);
  ASSERT_EQ(manifest->cameras.size(), 2u);
  EXPECT_EQ(manifest->cameras[1].id, "right");
  EXPECT_EQ(manifest->cameras[1].source, "synthetic:right");
  EXPECT_EQ(manifest->cameras[1].stats.frames_delivered, 5u);

  // Played back, every frame is what the synthetic source renders.
  config::SyntheticCellOptions options;
  options.frame_rate_hz = 20;
  options.real_time = false;
  std::vector<drivers::SyntheticOptions> cameras = config::SyntheticCameras(*cell, shared, options);
  ASSERT_EQ(cameras.size(), 2u);
  std::vector<int64_t> first_timestamps;
  for (drivers::SyntheticOptions& o : cameras) {
    const std::string id = o.camera.id;
    drivers::SyntheticSource reference(std::move(o));
    ASSERT_TRUE(reference.Open().ok());
    Result<std::unique_ptr<drivers::FrameSource>> player =
        drivers::CreatePlayerSource(rec + "?camera=" + id);
    ASSERT_TRUE(player.ok()) << player.error().message;
    Status opened = (*player)->Open();
    ASSERT_TRUE(opened.ok()) << opened.message();
    ASSERT_TRUE((*player)->Start().ok());
    std::vector<std::byte> expected(320 * 240);
    drivers::SyntheticTruth scratch;
    int64_t first = 0;
    for (int64_t k = 0; k < 5; ++k) {
      drivers::FrameResult f = (*player)->Next(drivers::DeadlineIn(std::chrono::seconds(5)));
      ASSERT_TRUE(f.ok()) << f.message();
      EXPECT_EQ(f.frame().sequence, static_cast<uint64_t>(k));
      if (k == 0) first = f.frame().timestamp_ns;
      EXPECT_EQ(f.frame().timestamp_ns - first, k * 50'000'000);
      reference.RenderFrame(k, expected.data(), &scratch);
      ASSERT_EQ(f.frame().size_bytes(), expected.size());
      EXPECT_EQ(std::memcmp(f.frame().bytes().data(), expected.data(), expected.size()), 0)
          << id << " frame " << k << " differs from the source's rendering";
      int rendered = 0;
      for (const drivers::SyntheticTargetImage& i : scratch.images) rendered += i.rendered;
      EXPECT_EQ(rendered, 6) << id << " frame " << k;
    }
    first_timestamps.push_back(first);
  }
  EXPECT_EQ(first_timestamps[0], first_timestamps[1]);  // one clock for all cameras
}

TEST_F(SimulateRecordingCli, UsageAndInputErrors) {
  const std::string cell = Path("cell.yaml");
  EXPECT_EQ(Run("--config " + cell + " --frames 5"), 2);
  EXPECT_EQ(err_,
            "sepadj simulate: --config and --recording go together (a cell rendered into a "
            "recording)\n");
  EXPECT_EQ(Run("--config " + cell + " --recording " + Path("r") + " --frames 0"), 2);
  EXPECT_EQ(err_, "sepadj simulate: --frames: give the number of frames per camera (> 0)\n");
  EXPECT_EQ(Run("--config " + cell + " --recording " + Path("r") + " --frames 2 -o n.json"), 2);
  EXPECT_EQ(err_, "sepadj simulate: -o/--truth write a network; not with --config/--recording\n");
  EXPECT_EQ(Run(""), 2);
  EXPECT_EQ(err_,
            "sepadj simulate: -o NET.json is required (or --config CELL.yaml --recording DIR "
            "--frames N)\n");
  // A bad cell file: its own message, nothing written.
  std::ofstream(Path("bad.yaml")) << "system_id: x\ncameras: []\n";
  EXPECT_EQ(Run("--config " + Path("bad.yaml") + " --recording " + Path("r") + " --frames 2"), 2);
  EXPECT_EQ(err_, Path("bad.yaml") +
                      ":2:10: cameras: expected a non-empty sequence of cameras, got a sequence\n");
  EXPECT_FALSE(fs::exists(Path("r")));
  // An existing, non-empty recording folder is never overwritten.
  fs::create_directories(Path("full"));
  std::ofstream(Path("full/x")) << "x";
  EXPECT_EQ(Run("--config " + cell + " --recording " + Path("full") + " --frames 2"), 2);
  EXPECT_NE(err_.find(Path("full")), std::string::npos) << err_;
  EXPECT_TRUE(fs::exists(Path("full/x")));
}

}  // namespace
}  // namespace sepadj
