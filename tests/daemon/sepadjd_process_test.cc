// sepadjd as systemd runs it: --check-config as a process, and the service
// protocol on a NOTIFY_SOCKET this test listens on (READY, STATUS,
// WATCHDOG, RELOADING with a changed and with an invalid configuration,
// STOPPING and exit 0 on SIGTERM), with the network-file bridge as the
// frame source, DDS over the loopback profile and a results file; what
// `sepadj listen` receives equals the results file. And the camera
// pipeline on a rendered recording: measured against the truth, the
// watchdog silent while the frames stop, exit 0 when the recording ends.
#include <gtest/gtest.h>
#include <poll.h>
#include <sched.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/un.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <thread>

#include "drivers/player/ground_truth.h"
#include "tests/support/notify_socket.h"
#include "tests/support/process.h"
#include "tests/support/rendered_recording.h"

namespace sepadj {
namespace {
namespace fs = std::filesystem;
using testing::ChildProcess;
using testing::NotifySocket;
using testing::SplitLines;
using testing::StartUnderNotify;

std::string ReadFile(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

class SepadjdTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("sepadjd-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path dir_;
};

TEST_F(SepadjdTest, CheckConfigAcceptsShippedFiles) {
  for (const char* name : {"demo.yaml", "example-cell.yaml"}) {
    const std::string path = std::string(SEPADJ_SOURCE_DIR) + "/config/" + name;
    ChildProcess check({SEPADJD, "--check-config", path}, /*capture_stderr=*/true);
    const std::string out = check.ReadAll();
    EXPECT_EQ(check.Wait(), 0) << out;
    EXPECT_NE(out.find(path + ": valid (system "), std::string::npos) << out;
  }
}

TEST_F(SepadjdTest, CheckConfigReportsEveryProblemAndFails) {
  const fs::path cell = dir_ / "cell.yaml";
  std::ofstream(cell) << "system_id: x\n"
                         "cameras:\n"
                         "  - id: cam0\n"
                         "    driver: gige\n"
                         "    calibration: {file: none.yml}\n"
                         "    pose: {rotation_vector: [0, 0, 0], translation: [0, 0, 1]}\n"
                         "solver: {max_iterations: 0}\n";
  ChildProcess check({SEPADJD, "--check-config", cell.string()}, /*capture_stderr=*/true);
  const std::string out = check.ReadAll();
  EXPECT_EQ(check.Wait(), 2);
  const std::string c = cell.string();
  EXPECT_EQ(out,
            c + ":1:1: sync.min_cameras: 2 cameras needed per frame set, but the cell has 1\n" + c +
                ":4:13: cameras[0].driver: expected one of aravis, libcamera, player, "
                "synthetic; got 'gige'\n" +
                c +
                ":5:25: cameras[0].calibration.file: file 'none.yml' does not exist "
                "(looked for " +
                (dir_ / "none.yml").string() + ")\n" + c +
                ":7:9: solver.datum: 'control' needs at least 3 control targets, the "
                "cell has 0 (add control.points or control.file, or choose datum "
                "'fixed-cameras' or 'free')\n" +
                c +
                ":7:26: solver.max_iterations: expected an integer in [1, 100000], got "
                "'0'\n");
}

TEST_F(SepadjdTest, SystemdUnitVerifiesAndIsHardened) {
  const char* analyze = "/usr/bin/systemd-analyze";
  if (::access(analyze, X_OK) != 0) GTEST_SKIP() << "no systemd-analyze";
  // The shipped unit, with the binary of this build in place of /usr/sbin.
  std::string unit = ReadFile(std::string(SEPADJ_SOURCE_DIR) + "/systemd/sepadj.service");
  for (size_t at; (at = unit.find("/usr/sbin/sepadjd")) != std::string::npos;) {
    unit.replace(at, 17, SEPADJD);
  }
  const fs::path path = dir_ / "sepadj.service";
  std::ofstream(path) << unit;
  ChildProcess verify({analyze, "verify", path.string()}, /*capture_stderr=*/true);
  const std::string verify_out = verify.ReadAll();
  EXPECT_EQ(verify.Wait(), 0) << verify_out;
  EXPECT_EQ(verify_out, "");
  ChildProcess security({analyze, "security", "--offline=true", "--no-pager", path.string()},
                        /*capture_stderr=*/true);
  const std::string report = security.ReadAll();
  security.Wait();
  const std::string key = "Overall exposure level for sepadj.service: ";
  const size_t at = report.find(key);
  ASSERT_NE(at, std::string::npos) << report;
  const double exposure = std::stod(report.substr(at + key.size()));
  EXPECT_LE(exposure, 2.0) << report;
}

// The service manager's side of sd_notify: a datagram socket.
// The solver of the recording tests: converged to the optimum, no budget.
constexpr const char* kRecordingSolver =
    "solver: {method: accelerated, max_iterations: 50, time_budget_us: 0, tolerance: 1.0e-9}\n";

std::string CellYaml(const fs::path& results, int max_iterations) {
  std::string text = ReadFile(std::string(SEPADJ_SOURCE_DIR) + "/config/demo.yaml");
  auto replace = [&](const std::string& a, const std::string& b) {
    const size_t at = text.find(a);
    if (at != std::string::npos) text.replace(at, a.size(), b);
  };
  replace("    domain: 0\n", "    domain: 86\n");
  replace("    profile: cyclonedds-loopback.xml\n",
          "    profile: " + std::string(SEPADJ_SOURCE_DIR) + "/config/cyclonedds-loopback.xml\n");
  replace("  max_iterations: 30\n", "  max_iterations: " + std::to_string(max_iterations) + "\n");
  replace("    queue_capacity: 64\n",
          "    queue_capacity: 64\n  results_file: " + results.string() + "\n");
  return text;
}

TEST_F(SepadjdTest, ServiceProtocolAndOutputsOverLoopbackDds) {
  const fs::path net = dir_ / "net.json", cell = dir_ / "cell.yaml", results = dir_ / "r.jsonl";
  {
    ChildProcess sim({SEPADJ_CLI, "simulate", "--cameras", "4", "--points", "60", "--start", "cold",
                      "--seed", "3", "--datum", "fixed-control", "-o", net.string()},
                     true);
    sim.ReadAll();
    ASSERT_EQ(sim.Wait(), 0);
  }
  std::ofstream(cell) << CellYaml(results, 30);
  NotifySocket notify(dir_ / "notify");
  ASSERT_TRUE(notify.bound());

  // The listener first: sepadjd's first frames may still precede the
  // match; frames are compared by sequence.
  ::setenv("CYCLONEDDS_URI",
           ("file://" + std::string(SEPADJ_SOURCE_DIR) + "/config/cyclonedds-loopback.xml").c_str(),
           1);
  ChildProcess listen({SEPADJ_CLI, "listen", "--domain", "86", "--prefix", "sepadj_", "--format",
                       "jsonl", "--count", "10", "--timeout", "60"});
  const auto process = StartUnderNotify({SEPADJD, "--config", cell.string(), "--network-source",
                                         net.string(), "--rate-hz", "50", "--noise-px", "0.05"},
                                        dir_ / "notify", "400000");
  ChildProcess& daemon = *process;
  ASSERT_GT(daemon.pid(), 0);

  EXPECT_TRUE(notify.WaitFor("READY=1"));
  EXPECT_TRUE(notify.WaitFor("WATCHDOG=1"));
  EXPECT_TRUE(notify.WaitFor("STATUS="));
  const std::vector<std::string> received = SplitLines(listen.ReadAll());
  EXPECT_EQ(listen.Wait(), 0);

  // A changed, valid configuration: RELOADING=1, then READY=1.
  std::ofstream(cell) << CellYaml(results, 25);
  ::kill(daemon.pid(), SIGHUP);
  EXPECT_TRUE(notify.WaitFor("RELOADING=1"));
  EXPECT_TRUE(notify.WaitFor("READY=1"));
  // An invalid one: rejected, the service keeps running (watchdog goes on).
  std::ofstream(cell) << "system_id: [\n";
  ::kill(daemon.pid(), SIGHUP);
  EXPECT_TRUE(notify.WaitFor("RELOADING=1"));
  EXPECT_TRUE(notify.WaitFor("READY=1"));
  EXPECT_TRUE(notify.WaitFor("WATCHDOG=1"));

  ::kill(daemon.pid(), SIGTERM);
  EXPECT_TRUE(notify.WaitFor("STOPPING=1"));
  const std::string log = daemon.ReadAll();
  EXPECT_EQ(daemon.Wait(), 0) << log;
  EXPECT_NE(log.find("configuration reloaded"), std::string::npos) << log;
  EXPECT_NE(log.find("reload rejected, keeping the running configuration"), std::string::npos)
      << log;
  EXPECT_NE(log.find("YAML syntax error"), std::string::npos) << log;

  // Results file: consecutive sequences from 1; what DDS delivered is the
  // same, field for field (publication times differ by sink).
  std::map<uint64_t, nlohmann::json> by_sequence;
  uint64_t expected_sequence = 1;
  for (const std::string& line : SplitLines(ReadFile(results))) {
    nlohmann::json j = nlohmann::json::parse(line);
    EXPECT_EQ(j.at("sequence").get<uint64_t>(), expected_sequence++);
    EXPECT_EQ(j.at("targets").size(), 60u);
    j.erase("publication_time_ns");
    by_sequence[j.at("sequence").get<uint64_t>()] = j;
  }
  ASSERT_GE(by_sequence.size(), 10u);
  ASSERT_EQ(received.size(), 10u);
  for (const std::string& line : received) {
    nlohmann::json j = nlohmann::json::parse(line);
    j.erase("publication_time_ns");
    const uint64_t seq = j.at("sequence").get<uint64_t>();
    ASSERT_EQ(by_sequence.count(seq), 1u) << seq;
    EXPECT_EQ(j, by_sequence[seq]) << "sequence " << seq;
    EXPECT_EQ(j.at("system_id"), "demo-cell");
  }
}

TEST_F(SepadjdTest, MeasuresARecordingWatchdogOnlyWhileFramesFlow) {
  // 40 frame sets at the recorded 30 Hz, with a 3 s pause after the 20th:
  // the pipeline stalls there, so WATCHDOG=1 must stop (systemd would
  // restart a pipeline that stalls for good) and resume with the frames.
  const testing::Cell cell = testing::MakeCell();
  testing::RecordingOptions ro;
  ro.gap_after = 19;
  ro.gap_s = 3.0;
  const testing::CellRecording rec =
      testing::WriteCellRecording(cell, 40, (dir_ / "rec").string(), ro);
  const fs::path config = dir_ / "cell.yaml", results = dir_ / "r.jsonl";
  std::ofstream(config) << testing::CellYaml(
      cell, rec.directory, "recorded", 0.01, nullptr,
      std::string(kRecordingSolver) +
          "outputs:\n  dds: {enabled: false}\n  results_file: " + results.string() + "\n");
  NotifySocket notify(dir_ / "notify");
  ASSERT_TRUE(notify.bound());
  const auto process =
      StartUnderNotify({SEPADJD, "--config", config.string()}, dir_ / "notify", "400000");
  ChildProcess& daemon = *process;
  ASSERT_GT(daemon.pid(), 0);
  EXPECT_TRUE(notify.WaitFor("READY=1"));
  EXPECT_TRUE(notify.WaitFor("WATCHDOG=1"));
  EXPECT_TRUE(notify.WaitFor("STOPPING=1"));  // the recording has ended
  const std::string log = daemon.ReadAll();
  EXPECT_EQ(daemon.Wait(), 0) << log;
  EXPECT_NE(log.find("every frame source has ended"), std::string::npos) << log;
  // Every 200 ms while frames flow; through the 3 s pause, silence.
  EXPECT_GT(notify.LongestGap("WATCHDOG=1"), 2.0);

  std::vector<std::string> lines = SplitLines(ReadFile(results));
  ASSERT_EQ(lines.size(), 40u);
  for (size_t k = 0; k < lines.size(); ++k) {
    const nlohmann::json j = nlohmann::json::parse(lines[k]);
    EXPECT_EQ(j.at("sequence").get<uint64_t>(), k);
    EXPECT_EQ(j.at("flags").get<uint32_t>(), 0u) << k;
    const nlohmann::json& targets = j.at("targets");
    ASSERT_EQ(targets.size(), 6u);
    for (size_t t = 0; t < targets.size(); ++t) {
      const auto xyz = targets[t].at("xyz").get<std::vector<double>>();
      const Eigen::Vector3d e = Eigen::Vector3d(xyz[0], xyz[1], xyz[2]) - rec.truth[k][t];
      EXPECT_LT(e.norm(), 0.05) << "frame " << k << " target " << t;
    }
  }
}

// Started under SCHED_FIFO as systemd's CPUSchedulingPolicy=fifo would
// (chrt), the threads take their roles' priorities: cameras at the base,
// output one below, the pipeline two below, the main thread back at
// SCHED_OTHER. Skipped where real-time scheduling is not permitted.
// A budget gone before every set's first iteration (1 ns: what a host
// that stalls the pipeline does to a few sets): every set is written, not
// converged and with nothing measured, and the log says why, at most once
// a second.
TEST_F(SepadjdTest, SetsTheBudgetEndsBeforeTheFirstIterationAreSaidAndMeasureNothing) {
  const testing::Cell cell = testing::MakeCell();
  const testing::CellRecording rec = testing::WriteCellRecording(cell, 20, (dir_ / "rec").string());
  const fs::path config = dir_ / "cell.yaml", results = dir_ / "r.jsonl";
  std::ofstream(config) << testing::CellYaml(
      cell, rec.directory, "recorded", 0.01, nullptr,
      "solver: {method: accelerated, max_iterations: 50, time_budget_us: 0.001, tolerance: "
      "1.0e-9}\noutputs:\n  dds: {enabled: false}\n  results_file: " +
          results.string() + "\n");
  ChildProcess daemon({SEPADJD, "--config", config.string()}, true);
  const std::string log = daemon.ReadAll();
  ASSERT_EQ(daemon.Wait(), 0) << log;
  const std::vector<std::string> lines = SplitLines(ReadFile(results));
  ASSERT_EQ(lines.size(), 20u) << log;
  for (size_t k = 0; k < lines.size(); ++k) {
    const nlohmann::json j = nlohmann::json::parse(lines[k]);
    EXPECT_EQ(j.at("solver").at("iterations"), 0) << k;
    EXPECT_FALSE(j.at("solver").at("converged").get<bool>()) << k;
    EXPECT_EQ(j.at("flags").get<uint32_t>() & 0x2, 0x2u) << k;  // not converged
    for (const nlohmann::json& t : j.at("targets")) {
      EXPECT_EQ(t.at("flags").get<uint32_t>() & 0x1, 0u) << "set " << k << " target " << t.at("id");
    }
  }
  const std::string said = "published with nothing measured: the solver's time budget (0.001 us)";
  size_t warnings = 0;
  for (size_t at = log.find(said); at != std::string::npos; at = log.find(said, at + 1)) {
    ++warnings;
  }
  EXPECT_GE(warnings, 1u) << log;
  EXPECT_LE(warnings, 5u) << log;  // 20 sets at 10 Hz: about one a second, not one a set
}

TEST_F(SepadjdTest, RealTimePrioritiesByThreadRole) {
  if (std::system("chrt -f 20 true > /dev/null 2>&1") != 0) {
    GTEST_SKIP() << "SCHED_FIFO not permitted here (chrt -f 20 failed)";
  }
  const testing::Cell cell = testing::MakeCell();
  testing::RecordingOptions ro;
  ro.rate_hz = 20;
  const testing::CellRecording rec =
      testing::WriteCellRecording(cell, 60, (dir_ / "rec").string(), ro);
  const fs::path config = dir_ / "cell.yaml";
  std::ofstream(config) << testing::CellYaml(
      cell, rec.directory, "recorded", 0.01, nullptr,
      std::string(kRecordingSolver) + "outputs:\n  dds: {enabled: false}\n");
  NotifySocket notify(dir_ / "notify");
  ASSERT_TRUE(notify.bound());
  const auto process = StartUnderNotify(
      {"/usr/bin/chrt", "-f", "20", SEPADJD, "--config", config.string()}, dir_ / "notify");
  ChildProcess& daemon = *process;
  ASSERT_GT(daemon.pid(), 0);
  ASSERT_TRUE(notify.WaitFor("READY=1"));
  // name -> (policy, rt_priority) of every thread, from /proc.
  std::map<std::string, std::pair<int, int>> threads;
  const fs::path tasks = fs::path("/proc") / std::to_string(daemon.pid()) / "task";
  for (const fs::directory_entry& task : fs::directory_iterator(tasks)) {
    std::string name = ReadFile(task.path() / "comm");
    while (!name.empty() && name.back() == '\n') name.pop_back();
    const std::string stat = ReadFile(task.path() / "stat");
    std::istringstream fields(stat.substr(stat.rfind(')') + 2));
    std::vector<std::string> f{std::istream_iterator<std::string>(fields), {}};
    ASSERT_GT(f.size(), 38u) << stat;
    // Fields 40 (rt_priority) and 41 (policy) of proc(5); f[0] is field 3.
    threads[name] = {std::stoi(f[38]), std::stoi(f[37])};
  }
  const std::pair<int, int> fifo20{SCHED_FIFO, 20}, fifo19{SCHED_FIFO, 19}, fifo18{SCHED_FIFO, 18},
      other{SCHED_OTHER, 0};
  for (const char* cam : {"sepadj-cam0", "sepadj-cam1", "sepadj-cam2", "sepadj-cam3"}) {
    ASSERT_EQ(threads.count(cam), 1u) << cam;
    EXPECT_EQ(threads[cam], fifo20) << cam;
  }
  EXPECT_EQ(threads["sepadj-output"], fifo19);
  EXPECT_EQ(threads["sepadj-pipeline"], fifo18);
  EXPECT_EQ(threads["sepadj-detect1"], fifo18);
  EXPECT_EQ(threads["sepadjd"], other);  // the main thread
  ::kill(daemon.pid(), SIGTERM);
  EXPECT_TRUE(notify.WaitFor("STOPPING=1"));
  const std::string log = daemon.ReadAll();
  EXPECT_EQ(daemon.Wait(), 0) << log;
  EXPECT_NE(log.find("real-time fifo priority 20: cameras 20, output 19, pipeline 18"),
            std::string::npos)
      << log;
}

TEST_F(SepadjdTest, CameraThatStopsIsReportedLostOthersMeasureItComesBack) {
  // At 10 Hz, cam3 delivers nothing from frame set 10 to 39 (3 s), then
  // frames again in step with the others; after two sets without it the
  // sets no longer wait the whole max_wait for it.
  const testing::Cell cell = testing::MakeCell();
  testing::RecordingOptions ro;
  ro.rate_hz = 10;
  ro.missing = [](int camera, int k) { return camera == 3 && k >= 10 && k < 40; };
  const testing::CellRecording rec =
      testing::WriteCellRecording(cell, 60, (dir_ / "rec").string(), ro);
  const fs::path config = dir_ / "cell.yaml", results = dir_ / "r.jsonl";
  std::ofstream(config) << testing::CellYaml(
      cell, rec.directory, "recorded", 0.01, nullptr,
      std::string(kRecordingSolver) +
          "sync: {mode: sequence, max_wait_ms: 100, incomplete: partial, min_cameras: 2}\n"
          "outputs:\n  dds: {enabled: false}\n  results_file: " +
          results.string() + "\n");
  NotifySocket notify(dir_ / "notify");
  ASSERT_TRUE(notify.bound());
  const auto process = StartUnderNotify({SEPADJD, "--config", config.string()}, dir_ / "notify");
  ChildProcess& daemon = *process;
  ASSERT_GT(daemon.pid(), 0);
  EXPECT_TRUE(notify.WaitFor("READY=1"));
  // Lost after 2 s without a frame (the status is posted once a second).
  EXPECT_TRUE(notify.WaitFor("camera lost: cam3"));
  EXPECT_TRUE(notify.WaitFor("STOPPING=1"));
  const std::string log = daemon.ReadAll();
  EXPECT_EQ(daemon.Wait(), 0) << log;
  // Back once it delivers again: a later status without it.
  const std::vector<std::string>& messages = notify.messages();
  size_t lost_at = messages.size(), back_at = messages.size();
  for (size_t i = 0; i < messages.size(); ++i) {
    const bool status = messages[i].find("STATUS=") != std::string::npos;
    const bool lost = messages[i].find("camera lost: cam3") != std::string::npos;
    if (lost && lost_at == messages.size()) lost_at = i;
    if (status && !lost && lost_at < messages.size() && back_at == messages.size()) back_at = i;
  }
  EXPECT_LT(back_at, messages.size()) << "cam3 never reported back";

  const std::vector<std::string> lines = SplitLines(ReadFile(results));
  ASSERT_EQ(lines.size(), 60u);
  int measured = 0, targets = 0;
  for (size_t k = 0; k < lines.size(); ++k) {
    const nlohmann::json j = nlohmann::json::parse(lines[k]);
    ASSERT_EQ(j.at("sequence").get<uint64_t>(), k);
    const bool gap = k >= 10 && k < 40;
    EXPECT_EQ((j.at("flags").get<uint32_t>() & 0x1) != 0, gap) << "frame " << k;
    // The first two sets without cam3 wait max_wait (100 ms) for it; then
    // it is absent and the sets wait a quarter of that (25 ms). The upper
    // bound is that of "no longer the whole max_wait", with room for the
    // scheduling delays of a loaded machine (61 ms seen under ASan beside
    // three other tests).
    const double sync_us = j.at("solver").at("latency_us").at("sync").get<double>();
    if (k == 10 || k == 11) {
      EXPECT_GE(sync_us, 99'000) << "frame " << k;
    }
    if (k >= 12 && k < 40) {
      EXPECT_LT(sync_us, 90'000) << "frame " << k;
      EXPECT_GE(sync_us, 24'000) << "frame " << k;
    }
    for (const nlohmann::json& t : j.at("targets")) {
      ++targets;
      measured += (t.at("flags").get<uint32_t>() & 0x1) ? 1 : 0;
      if (gap) {
        EXPECT_LE(t.at("rays").get<int>(), 3) << "frame " << k;
      }
    }
  }
  // The other cameras go on measuring (the centroiding's symmetry test
  // may cost a target one of its three rays now and then).
  EXPECT_GE(measured, targets * 97 / 100) << measured << " of " << targets;
}

// What an integrator's controller sees: `sepadj listen` on the status
// topic of domain 86 (the loopback profile), started before the daemon so
// that it has joined when the first status is posted.
std::unique_ptr<ChildProcess> ListenToStatus() {
  ::setenv("CYCLONEDDS_URI",
           ("file://" + std::string(SEPADJ_SOURCE_DIR) + "/config/cyclonedds-loopback.xml").c_str(),
           1);
  auto listen = std::make_unique<ChildProcess>(
      std::vector<std::string>{SEPADJ_CLI, "listen", "--domain", "86", "--prefix", "sepadj_",
                               "--topic", "status", "--format", "jsonl", "--timeout", "120"});
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  return listen;
}

// The status lines it heard, up to the daemon's STOPPING status.
std::vector<std::string> StatusesUntilStopping(ChildProcess* listen) {
  std::string heard = listen->ReadUntil("\"state\":\"stopping\"", 20'000);
  listen->Kill();
  heard += listen->ReadAll();
  listen->Wait();
  return SplitLines(heard);
}

TEST_F(SepadjdTest, RecordingThatEndsEarlyIsNotALostCamera) {
  // At 10 Hz, cam3's recording ends after frame set 19, the others' after
  // 59: cam3's source reports the end of its recording. That is not a
  // lost camera (nothing failed): the status says "recording ended: cam3",
  // never "camera lost", DEGRADED while the other cameras go on without it
  // (cam3 ok, not in the network), and once every recording has ended and
  // the last sets are solved, the daemon stops with exit 0.
  const testing::Cell cell = testing::MakeCell();
  testing::RecordingOptions ro;
  ro.rate_hz = 10;
  ro.missing = [](int camera, int k) { return camera == 3 && k >= 20; };
  const testing::CellRecording rec =
      testing::WriteCellRecording(cell, 60, (dir_ / "rec").string(), ro);
  const fs::path config = dir_ / "cell.yaml", results = dir_ / "r.jsonl";
  std::ofstream(config) << testing::CellYaml(
      cell, rec.directory, "recorded", 0.01, nullptr,
      std::string(kRecordingSolver) +
          "sync: {mode: sequence, max_wait_ms: 100, incomplete: partial, min_cameras: 2}\n"
          "outputs:\n  dds:\n    domain: 86\n    profile: " SEPADJ_SOURCE_DIR
          "/config/cyclonedds-loopback.xml\n  results_file: " +
          results.string() + "\n");
  const std::unique_ptr<ChildProcess> listen = ListenToStatus();
  NotifySocket notify(dir_ / "notify");
  ASSERT_TRUE(notify.bound());
  const auto process = StartUnderNotify({SEPADJD, "--config", config.string()}, dir_ / "notify");
  ChildProcess& daemon = *process;
  ASSERT_GT(daemon.pid(), 0);
  EXPECT_TRUE(notify.WaitFor("READY=1"));
  EXPECT_TRUE(notify.WaitFor("recording ended: cam3"));
  EXPECT_TRUE(notify.WaitFor("STOPPING=1"));
  const std::string log = daemon.ReadAll();
  EXPECT_EQ(daemon.Wait(), 0) << log;
  EXPECT_NE(log.find("every frame source has ended"), std::string::npos) << log;
  for (const std::string& m : notify.messages()) {
    EXPECT_EQ(m.find("camera lost"), std::string::npos) << m;
  }

  const std::vector<std::string> statuses = StatusesUntilStopping(listen.get());
  int cam3_ended = 0;
  for (const std::string& line : statuses) {
    const nlohmann::json s = nlohmann::json::parse(line);
    const std::string state = s.at("state").get<std::string>();
    if (state == "starting" || state == "stopping") continue;
    EXPECT_EQ(s.at("cameras_lost"), 0) << line;
    const std::string message = s.at("message").get<std::string>();
    EXPECT_EQ(message.find("camera lost"), std::string::npos) << line;
    for (const nlohmann::json& c : s.at("cameras")) EXPECT_TRUE(c.at("ok").get<bool>()) << line;
    // While the others still deliver: cam3 out of the network, DEGRADED.
    // (Once the others have ended too, it reads "recording ended: cam0, ...".)
    if (message.find("recording ended: cam3") != std::string::npos) {
      ++cam3_ended;
      EXPECT_EQ(state, "degraded") << line;
      for (const nlohmann::json& c : s.at("cameras")) {
        EXPECT_EQ(c.at("in_network").get<bool>(), c.at("camera_id") != "cam3") << line;
      }
    }
  }
  // The others deliver 4 s after cam3's end; a status every second.
  EXPECT_GE(cam3_ended, 2) << statuses.size() << " statuses";

  const std::vector<std::string> lines = SplitLines(ReadFile(results));
  ASSERT_EQ(lines.size(), 60u);
  for (size_t k = 0; k < lines.size(); ++k) {
    const nlohmann::json j = nlohmann::json::parse(lines[k]);
    ASSERT_EQ(j.at("sequence").get<uint64_t>(), k);
    EXPECT_EQ((j.at("flags").get<uint32_t>() & 0x1) != 0, k >= 20) << "frame " << k;
  }
}

TEST_F(SepadjdTest, CameraThatNoLongerFitsIsReportedOutOfTheNetwork) {
  // The demo cell rendered with cam3's fx 0.4 % longer than the cell file
  // says: cam3 delivers and its targets match, but no pose fits them; it is
  // taken out of the network, systemd's STATUS= says so (from the message
  // of the DDS status, which is then DEGRADED), it is not reported lost,
  // the frames carry kFrameCameraMissing and the other cameras measure.
  const fs::path rec = dir_ / "rec", cell = dir_ / "cell.yaml", rendered = dir_ / "rendered.yaml",
                 results = dir_ / "r.jsonl";
  // No solver budget: the search's solves always fit (under ASan the
  // demo's 2 ms holds the frame's own solve but not one more).
  std::string text = CellYaml(results, 30);
  const std::string budget = "time_budget_us: 2000";
  ASSERT_NE(text.find(budget), std::string::npos);
  text.replace(text.find(budget), budget.size(), "time_budget_us: 0");
  const std::string nominal = "intrinsics: {fx: 1400, fy: 1400, cx: 511.5, cy: 511.5}";
  const size_t cam3 = text.rfind(nominal);
  ASSERT_NE(cam3, std::string::npos);
  std::string changed = text;
  changed.replace(cam3, nominal.size(), "intrinsics: {fx: 1405.6, fy: 1400, cx: 511.5, cy: 511.5}");
  std::ofstream(cell) << text;
  std::ofstream(rendered) << changed;
  {
    ChildProcess sim({SEPADJ_CLI, "simulate", "--config", rendered.string(), "--recording",
                      rec.string(), "--frames", "60"},
                     true);
    const std::string out = sim.ReadAll();
    ASSERT_EQ(sim.Wait(), 0) << out;
  }
  const std::unique_ptr<ChildProcess> listen = ListenToStatus();
  NotifySocket notify(dir_ / "notify");
  ASSERT_TRUE(notify.bound());
  const auto process = StartUnderNotify(
      {SEPADJD, "--config", cell.string(), "--recording", rec.string()}, dir_ / "notify");
  ChildProcess& daemon = *process;
  ASSERT_GT(daemon.pid(), 0);
  EXPECT_TRUE(notify.WaitFor("READY=1"));
  EXPECT_TRUE(
      notify.WaitFor("camera out of the network (moved, or its observations no longer "
                     "fit; re-orienting): cam3"));
  EXPECT_TRUE(notify.WaitFor("STOPPING=1"));
  const std::string log = daemon.ReadAll();
  EXPECT_EQ(daemon.Wait(), 0) << log;
  for (const std::string& m : notify.messages()) {
    EXPECT_EQ(m.find("camera lost"), std::string::npos) << m;  // it delivers
  }
  // Every status from the first set on: DEGRADED, cam3 delivering (ok) but
  // not in the network, the other four in it; the last one is STOPPING.
  const std::vector<std::string> statuses = StatusesUntilStopping(listen.get());
  int degraded = 0;
  for (const std::string& line : statuses) {
    const nlohmann::json s = nlohmann::json::parse(line);
    const std::string state = s.at("state").get<std::string>();
    if (state == "starting" || state == "stopping") continue;
    EXPECT_EQ(state, "degraded") << line;
    degraded += state == "degraded" ? 1 : 0;
    EXPECT_EQ(s.at("cameras_lost"), 0) << line;
    for (const nlohmann::json& c : s.at("cameras")) {
      const bool is_cam3 = c.at("camera_id") == "cam3";
      EXPECT_EQ(c.at("in_network").get<bool>(), !is_cam3) << line;
      EXPECT_TRUE(c.at("ok").get<bool>()) << line;
    }
  }
  std::printf("%zu status samples, %d degraded\n", statuses.size(), degraded);
  EXPECT_GE(degraded, 1);
  ASSERT_FALSE(statuses.empty());
  EXPECT_EQ(nlohmann::json::parse(statuses.back()).at("state"), "stopping");
  const std::vector<std::string> lines = SplitLines(ReadFile(results));
  ASSERT_EQ(lines.size(), 60u);
  // Out from the first set on.
  size_t first_out = lines.size();
  for (size_t k = 0; k < lines.size(); ++k) {
    const nlohmann::json j = nlohmann::json::parse(lines[k]);
    const bool missing = (j.at("flags").get<uint32_t>() & 0x1) != 0;
    if (missing && first_out == lines.size()) first_out = k;
    if (k < first_out) continue;
    EXPECT_TRUE(missing) << "frame " << k << ": cam3 back in";
    int measured = 0;
    for (const nlohmann::json& t : j.at("targets")) {
      if (!(t.at("flags").get<uint32_t>() & 0x1)) continue;
      ++measured;
      EXPECT_LE(t.at("rays").get<int>(), 3) << "frame " << k;
    }
    EXPECT_GE(measured, 20) << "frame " << k;
  }
  EXPECT_EQ(first_out, 0u);
}

TEST_F(SepadjdTest, DemoCellOverDdsAgreesWithResultsAndGroundTruth) {
  // The demo cell rendered into a recording (sepadj simulate), measured by
  // sepadjd playing it at the recorded pace, received over loopback DDS by
  // `sepadj listen` and by the Python cyclonedds subscriber.
  const fs::path rec = dir_ / "rec", cell = dir_ / "cell.yaml", results = dir_ / "r.jsonl";
  std::ofstream(cell) << CellYaml(results, 30);
  {
    ChildProcess sim({SEPADJ_CLI, "simulate", "--config", cell.string(), "--recording",
                      rec.string(), "--frames", "75"},
                     true);
    const std::string out = sim.ReadAll();
    ASSERT_EQ(sim.Wait(), 0) << out;
  }
  ::setenv("CYCLONEDDS_URI",
           ("file://" + std::string(SEPADJ_SOURCE_DIR) + "/config/cyclonedds-loopback.xml").c_str(),
           1);
  ChildProcess listen({SEPADJ_CLI, "listen", "--domain", "86", "--prefix", "sepadj_", "--format",
                       "jsonl", "--count", "10", "--timeout", "60"});
  const bool have_python = ::access(SEPADJ_VENV_PYTHON, X_OK) == 0;
  std::unique_ptr<ChildProcess> python;
  if (have_python) {
    python = std::make_unique<ChildProcess>(std::vector<std::string>{
        SEPADJ_VENV_PYTHON, SEPADJ_SOURCE_DIR "/tools/python/subscribe_targets.py", "--domain",
        "86", "--prefix", "sepadj_", "--count", "10", "--timeout", "60"});
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(500));  // let them join first
  ChildProcess daemon({SEPADJD, "--config", cell.string(), "--recording", rec.string()},
                      /*capture_stderr=*/true);
  std::vector<std::string> heard = SplitLines(listen.ReadAll());
  EXPECT_EQ(listen.Wait(), 0);
  std::vector<std::string> heard_python;
  if (python) {
    heard_python = SplitLines(python->ReadAll());
    EXPECT_EQ(python->Wait(), 0);
  }
  const std::string log = daemon.ReadAll();
  ASSERT_EQ(daemon.Wait(), 0) << log;

  // The results file: every recorded frame set, scored against the truth.
  auto truth = drivers::ReadGroundTruth(rec.string());
  ASSERT_TRUE(truth.ok()) << truth.error().message;
  std::map<uint64_t, nlohmann::json> by_sequence;
  int coordinates = 0, beyond3 = 0, part_measured = 0;
  double worst_sigmas = 0;
  for (const std::string& line : SplitLines(ReadFile(results))) {
    nlohmann::json j = nlohmann::json::parse(line);
    const uint64_t seq = j.at("sequence").get<uint64_t>();
    const drivers::GroundTruthFrame* gt = truth->FindSequence(seq);
    ASSERT_NE(gt, nullptr) << seq;
    for (const nlohmann::json& t : j.at("targets")) {
      const uint32_t flags = t.at("flags").get<uint32_t>();
      if (!(flags & 0x1)) continue;  // not measured
      if (!(flags & 0x10)) ++part_measured;
      const auto xyz = t.at("xyz").get<std::vector<double>>();
      const auto cov = t.at("covariance").get<std::vector<double>>();
      const drivers::GroundTruthPoint* p = gt->Find(t.at("id").get<int64_t>());
      ASSERT_NE(p, nullptr);
      for (int a = 0; a < 3; ++a) {
        const double z = (xyz[a] - p->xyz[a]) / std::sqrt(cov[4 * a]);
        worst_sigmas = std::max(worst_sigmas, std::abs(z));
        beyond3 += std::abs(z) > 3 ? 1 : 0;
        ++coordinates;
      }
    }
    j.erase("publication_time_ns");
    by_sequence[seq] = j;
  }
  EXPECT_EQ(by_sequence.size(), 75u);
  EXPECT_GE(part_measured, 75 * 24 * 98 / 100);  // the part's 24 targets, every frame set
  std::printf("%d coordinates, %d beyond 3 sigma, worst %.2f sigma\n", coordinates, beyond3,
              worst_sigmas);
  // The reported precision is honest: 0.27 % beyond 3 sigma for a normal
  // error; the block covariance is somewhat optimistic (no camera
  // correlation), so up to 2 %, and nothing beyond 5 sigma.
  EXPECT_LE(beyond3, coordinates * 2 / 100);
  EXPECT_LT(worst_sigmas, 5.0);

  // What DDS delivered is the results file, field for field.
  ASSERT_EQ(heard.size(), 10u);
  for (const std::vector<std::string>* lines : {&heard, &heard_python}) {
    for (const std::string& line : *lines) {
      nlohmann::json j = nlohmann::json::parse(line);
      j.erase("publication_time_ns");
      const uint64_t seq = j.at("sequence").get<uint64_t>();
      ASSERT_EQ(by_sequence.count(seq), 1u) << seq;
      EXPECT_EQ(j, by_sequence[seq]) << "sequence " << seq;
    }
  }
  if (have_python) {
    EXPECT_EQ(heard_python.size(), 10u);
  }
}

TEST_F(SepadjdTest, ReloadAppliesDetectionSettingsWithoutDroppingFrames) {
  // 30 frame sets with a 2 s pause after the 15th. During the pause the
  // cell file's detection threshold is raised above every target's peak
  // and SIGHUP sent: the frame sets after it find no targets (nothing
  // measured, flagged degenerate), and none is lost.
  const testing::Cell cell = testing::MakeCell();
  testing::RecordingOptions ro;
  ro.gap_after = 14;
  ro.gap_s = 2.0;
  const testing::CellRecording rec =
      testing::WriteCellRecording(cell, 30, (dir_ / "rec").string(), ro);
  const fs::path config = dir_ / "cell.yaml", results = dir_ / "r.jsonl";
  auto write_config = [&](int threshold) {
    std::ofstream(config) << testing::CellYaml(
        cell, rec.directory, "recorded", 0.01, nullptr,
        "detection: {threshold: " + std::to_string(threshold) + "}\n" + kRecordingSolver +
            "outputs:\n  dds: {enabled: false}\n  results_file: " + results.string() + "\n");
  };
  write_config(40);
  NotifySocket notify(dir_ / "notify");
  ASSERT_TRUE(notify.bound());
  const auto process = StartUnderNotify({SEPADJD, "--config", config.string()}, dir_ / "notify");
  ChildProcess& daemon = *process;
  ASSERT_GT(daemon.pid(), 0);
  ASSERT_TRUE(notify.WaitFor("READY=1"));
  // Wait (bounded) until the 15 sets before the pause are written.
  const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  while (SplitLines(ReadFile(results)).size() < 15 && std::chrono::steady_clock::now() < give_up) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ASSERT_EQ(SplitLines(ReadFile(results)).size(), 15u) << "the pause did not come";
  write_config(250);  // above the rendered peaks (~170 DN)
  ::kill(daemon.pid(), SIGHUP);
  EXPECT_TRUE(notify.WaitFor("RELOADING=1"));
  EXPECT_TRUE(notify.WaitFor("READY=1"));
  EXPECT_TRUE(notify.WaitFor("STOPPING=1"));
  const std::string log = daemon.ReadAll();
  EXPECT_EQ(daemon.Wait(), 0) << log;
  EXPECT_NE(log.find("configuration reloaded (solver, detection, logging)"), std::string::npos)
      << log;
  const std::vector<std::string> lines = SplitLines(ReadFile(results));
  ASSERT_EQ(lines.size(), 30u);
  for (size_t k = 0; k < lines.size(); ++k) {
    const nlohmann::json j = nlohmann::json::parse(lines[k]);
    EXPECT_EQ(j.at("sequence").get<uint64_t>(), k);
    int measured = 0;
    for (const nlohmann::json& t : j.at("targets")) measured += t.at("flags").get<uint32_t>() & 1;
    if (k < 15) {
      EXPECT_EQ(measured, 6) << "frame " << k;
    } else {
      EXPECT_EQ(measured, 0) << "frame " << k;
      EXPECT_TRUE(j.at("flags").get<uint32_t>() & 0x4) << "frame " << k;  // degenerate
    }
  }
}

}  // namespace
}  // namespace sepadj
