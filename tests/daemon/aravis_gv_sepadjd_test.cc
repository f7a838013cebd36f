// sepadjd with a GigE Vision camera, as systemd runs it: the demo cell's
// four synthetic cameras and a fifth, arv-fake-gv-camera-0.8 on 127.0.0.1
// (real GVCP/GVSP over loopback, opened by address). What the status topic
// (received by `sepadj listen` over the loopback DDS profile) says when the
// camera process is killed mid-run and started again, that the other
// cameras go on measuring meanwhile, and SIGHUP with the camera's settings
// changed (re-opened, the new frame rate delivered) and with its
// calibration changed (refused: it needs a restart).
//
// The fake camera renders a ramp, no targets: it contributes frames, never
// observations, which is all the status and the re-open need. The sync
// groups by timestamp; the fake camera's frames join the synthetic sets
// they fall near. Holds the resource locks gvcp_port_3956 (name
// aravis_gv_*) and sepadj_dds (tests/CMakeLists.txt).
#include <gtest/gtest.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <string>
#include <thread>

#include "tests/support/fake_gv_camera.h"
#include "tests/support/notify_socket.h"
#include "tests/support/process.h"
#include "tests/support/sanitizer.h"

namespace sepadj {
namespace {
namespace fs = std::filesystem;
using testing::ChildProcess;
using Clock = std::chrono::steady_clock;

std::string ReadFile(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

void Replace(std::string* text, const std::string& a, const std::string& b) {
  const size_t at = text->find(a);
  ASSERT_NE(at, std::string::npos) << a;
  text->replace(at, a.size(), b);
}

// The demo cell at 4 Hz with camera `gige` (the fake GV camera at
// `gige_rate_hz`, 512 x 512, calibrated with focal length `gige_fx`).
std::string CellYaml(const fs::path& results, double gige_rate_hz, double gige_fx) {
  std::string y = ReadFile(std::string(SEPADJ_SOURCE_DIR) + "/config/demo.yaml");
  // 4 Hz: the synthetic cameras render each frame (under the sanitizers
  // ~100 ms), and a set waits for its slowest camera.
  for (int k = 0; k < 4; ++k) Replace(&y, "{frame_rate_hz: 30,", "{frame_rate_hz: 4,");
  // The part moves 8x slower, so that it moves as far per frame set as the
  // demo's at 30 Hz (within the tracking gate).
  Replace(&y, "rotation_deg_per_s: 6", "rotation_deg_per_s: 0.75");
  Replace(&y, "oscillation_period_s: 8", "oscillation_period_s: 64");
  char gige[640];
  std::snprintf(gige, sizeof gige,
                "  - id: gige\n"
                "    driver: aravis\n"
                "    settings: {address: 127.0.0.1, pixel_format: Mono8, exposure_us: 10000,\n"
                "               frame_rate_hz: %g}\n"
                "    calibration:\n"
                "      model: opencv\n"
                "      width: 512\n"
                "      height: 512\n"
                "      intrinsics: {fx: %g, fy: %g, cx: 255.5, cy: 255.5}\n"
                "    pose: {rotation_vector: [0, 0.4, 0], translation: [0, 0, 3000]}\n\n"
                "detection:",
                gige_rate_hz, gige_fx, gige_fx);
  Replace(&y, "\ndetection:", std::string("\n") + gige);
  Replace(&y, "    domain: 0\n", "    domain: 87\n");
  Replace(&y, "    profile: cyclonedds-loopback.xml\n",
          "    profile: " + std::string(SEPADJ_SOURCE_DIR) + "/config/cyclonedds-loopback.xml\n");
  Replace(&y, "    queue_capacity: 64\n",
          "    queue_capacity: 64\n  results_file: " + results.string() + "\n");
  Replace(&y,
          "sync:\n  mode: sequence\n  max_wait_ms: 50\n  incomplete: partial\n  min_cameras: 2\n",
          "sync: {mode: timestamp, tolerance_us: 50000, max_wait_ms: 400, incomplete: partial, "
          "min_cameras: 3}\n");
  return y;
}

// Status samples from `sepadj listen --topic status --format jsonl`.
class StatusReader {
 public:
  explicit StatusReader(ChildProcess* listen) : listen_(listen) {}
  // The next status for which `pred` holds (at most timeout_s: a bound
  // against hanging), with the steady time it was read.
  std::optional<nlohmann::json> Next(const std::function<bool(const nlohmann::json&)>& pred,
                                     int timeout_s, Clock::time_point* at = nullptr) {
    const auto give_up = Clock::now() + std::chrono::seconds(timeout_s);
    while (Clock::now() < give_up) {
      const std::string out = listen_->ReadUntil("\n\x01", 100);  // reads for 100 ms
      size_t end;
      while ((end = out.find('\n', consumed_)) != std::string::npos) {
        const std::string line = out.substr(consumed_, end - consumed_);
        consumed_ = end + 1;
        nlohmann::json j = nlohmann::json::parse(line, nullptr, false);
        if (j.is_discarded()) continue;
        if (pred(j)) {
          if (at) *at = Clock::now();
          return j;
        }
      }
    }
    return std::nullopt;
  }

 private:
  ChildProcess* listen_;
  size_t consumed_ = 0;
};

const nlohmann::json& Gige(const nlohmann::json& status) {
  for (const nlohmann::json& c : status.at("cameras")) {
    if (c.at("camera_id") == "gige") return c;
  }
  static const nlohmann::json none = nlohmann::json::object();
  return none;
}
bool GigeOk(const nlohmann::json& s) { return Gige(s).value("ok", false); }
uint64_t GigeFrames(const nlohmann::json& s) { return Gige(s).value("frames", uint64_t{0}); }

// Frames per second of the gige camera over ~3 s of status samples.
double GigeRate(StatusReader* reader) {
  Clock::time_point t0, t1;
  const auto first = reader->Next(GigeOk, 30, &t0);
  if (!first) return 0;
  const auto second = reader->Next(
      [&](const nlohmann::json& s) {
        return GigeOk(s) && Clock::now() - t0 > std::chrono::seconds(3);
      },
      30, &t1);
  if (!second) return 0;
  return static_cast<double>(GigeFrames(*second) - GigeFrames(*first)) /
         std::chrono::duration<double>(t1 - t0).count();
}

TEST(AravisGvSepadjd, GigeCameraLostAndBackOthersMeasureSettingsReopenCalibrationRefused) {
#if defined(SEPADJ_ASAN)
  // Four 1 MPix cameras rendered live (~100 ms a frame each under the
  // sanitizers) beside the other tests stall the sanitized daemon on 2
  // cores. The re-open runs under the sanitizers in cell_runner_test, the
  // GigE driver in aravis_gv_test.
  GTEST_SKIP() << "live rendering is too slow for the sanitized build: release tree only";
#endif
  const fs::path dir =
      fs::temp_directory_path() / ("aravis_gv_sepadjd_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const fs::path config = dir / "cell.yaml", results = dir / "r.jsonl";
  std::ofstream(config) << CellYaml(results, 10, 700);

  testing::FakeGvCamera camera;
  ::setenv("CYCLONEDDS_URI",
           ("file://" + std::string(SEPADJ_SOURCE_DIR) + "/config/cyclonedds-loopback.xml").c_str(),
           1);
  ChildProcess listen({SEPADJ_CLI, "listen", "--domain", "87", "--topic", "status", "--format",
                       "jsonl", "--timeout", "300"});
  StatusReader status(&listen);
  testing::NotifySocket notify(dir / "notify");
  ASSERT_TRUE(notify.bound());
  const auto process =
      testing::StartUnderNotify({SEPADJD, "--config", config.string()}, dir / "notify");
  ChildProcess& daemon = *process;
  ASSERT_GT(daemon.pid(), 0);
  if (!notify.WaitFor("READY=1")) {
    daemon.Kill(SIGKILL);
    FAIL() << "no READY=1:\n" << daemon.ReadAll();
  }
  ASSERT_TRUE(status.Next(GigeOk, 60)) << "the GigE camera never delivered";

  // Killed: reported lost; the synthetic cameras go on measuring.
  camera.Kill();
  const size_t before_loss = testing::SplitLines(ReadFile(results)).size();
  const auto lost = status.Next([](const nlohmann::json& s) { return !GigeOk(s); }, 30);
  ASSERT_TRUE(lost) << "the killed camera was not reported lost";
  EXPECT_EQ(lost->at("state"), "degraded");
  EXPECT_EQ(lost->at("cameras_lost"), 1);
  std::this_thread::sleep_for(std::chrono::seconds(3));
  const size_t after_loss = testing::SplitLines(ReadFile(results)).size();

  // Back: the daemon reconnects by itself.
  const Clock::time_point restarted = Clock::now();
  camera.Start();
  Clock::time_point back_at;
  ASSERT_TRUE(status.Next(GigeOk, 60, &back_at)) << "the camera did not come back";
  const double back_s = std::chrono::duration<double>(back_at - restarted).count();
  std::printf("GigE camera back in the status topic %.2f s after its process restarted\n", back_s);
  // Within 2 s of returning, plus the status period (1 s) and the camera
  // process's own start-up on a loaded machine (under the sanitizers too).
  EXPECT_LT(back_s, 5.0);

  // What was measured while it was away.
  {
    const std::vector<std::string> lines = testing::SplitLines(ReadFile(results));
    ASSERT_GT(after_loss, before_loss + 5) << "no frame sets while the camera was lost";
    int measured = 0, targets = 0;
    for (size_t k = before_loss; k < after_loss; ++k) {
      const nlohmann::json j = nlohmann::json::parse(lines[k]);
      for (const nlohmann::json& t : j.at("targets")) {
        if (t.at("id").get<int64_t>() >= 1000) continue;  // control (the datum)
        ++targets;
        measured += t.at("flags").get<uint32_t>() & 1;
      }
    }
    // The part's 24 targets in every frame set (the symmetry test of the
    // centroiding may cost one a ray now and then).
    EXPECT_EQ(targets, static_cast<int>(after_loss - before_loss) * 24);
    EXPECT_GE(measured, targets * 98 / 100) << measured << " of " << targets;
  }

  // SIGHUP with the camera's frame rate changed: re-opened, delivering the
  // new rate; the others unaffected.
  const double rate_before = GigeRate(&status);
  std::ofstream(config) << CellYaml(results, 25, 700);
  ::kill(daemon.pid(), SIGHUP);
  EXPECT_TRUE(notify.WaitFor("RELOADING=1"));
  EXPECT_TRUE(notify.WaitFor("READY=1"));
  std::this_thread::sleep_for(std::chrono::seconds(1));
  const double rate_after = GigeRate(&status);
  std::printf("GigE camera %.1f frames/s before the reload, %.1f after\n", rate_before, rate_after);
  EXPECT_GT(rate_before, 5);
  EXPECT_LT(rate_before, 15);
  EXPECT_GT(rate_after, 18);

  // SIGHUP with its calibration changed: refused, the running cell kept.
  std::ofstream(config) << CellYaml(results, 25, 720);
  ::kill(daemon.pid(), SIGHUP);
  EXPECT_TRUE(notify.WaitFor("RELOADING=1"));
  EXPECT_TRUE(notify.WaitFor("READY=1"));
  ASSERT_TRUE(status.Next(GigeOk, 30));

  daemon.Kill(SIGTERM);
  EXPECT_TRUE(notify.WaitFor("STOPPING=1"));
  const std::string log = daemon.ReadAll();
  EXPECT_EQ(daemon.Wait(), 0) << log;
  EXPECT_NE(log.find("re-opening cameras gige"), std::string::npos) << log;
  EXPECT_NE(log.find("camera gige: re-opened with the new settings"), std::string::npos) << log;
  EXPECT_NE(log.find("camera gige: its calibration changed: the measurement network is built on "
                     "it, restart the service to apply it"),
            std::string::npos)
      << log;
  listen.Kill(SIGTERM);
  listen.Wait();
  ::unsetenv("CYCLONEDDS_URI");
  fs::remove_all(dir);
}

}  // namespace
}  // namespace sepadj
