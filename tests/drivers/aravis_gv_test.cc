// The Aravis driver against arv-fake-gv-camera-0.8 over loopback: real
// GVCP/GVSP, opened by address (127.0.0.1, never discovery), without the
// packet socket (as an unprivileged service runs). Clean stream, packet
// loss, and the camera process killed mid-stream and restarted.
//
// The camera binds GVCP port 3956 on 127.0.0.1: these tests hold the CTest
// resource lock gvcp_port_3956 (tests/CMakeLists.txt) and run one at a
// time. Deadlines are generous (a loaded 2-core machine); nothing asserts a
// duration. The camera process is killed by the fixture, and by the kernel
// if this test process dies (PR_SET_PDEATHSIG).
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "drivers/aravis/aravis_source.h"
#include "drivers/player/recorder.h"
#include "drivers/player/recording_info.h"
#include "drivers/registry.h"
#include "tests/support/fake_gv_camera.h"

namespace sepadj::drivers {
namespace {

using std::chrono::seconds;

using testing::FakeGvCamera;

// Opens aravis:127.0.0.1, retrying while the camera process starts up.
std::unique_ptr<FrameSource> OpenByAddress() {
  const auto give_up = HostClock::now() + seconds(60);
  std::string last;
  while (HostClock::now() < give_up) {
    auto source = CreateSource("aravis:127.0.0.1");
    EXPECT_TRUE(source.ok());
    Status s = (*source)->Open();
    if (s.ok()) return std::move(*source);
    last = s.message();
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
  }
  ADD_FAILURE() << "the fake GV camera did not answer: " << last;
  return nullptr;
}

// The fake camera's pattern at gain 0 and 10 ms exposure (Aravis's
// arv_fake_camera_diagonal_ramp): (x + y + frame id) mod 255.
int WrongPixels(const Frame& f) {
  int wrong = 0;
  for (int y = 0; y < f.height; ++y) {
    const auto* row = reinterpret_cast<const uint8_t*>(f.row(y));
    for (int x = 0; x < f.width; ++x) {
      wrong += row[x] != static_cast<uint8_t>((x + y + f.sequence) % 255);
    }
  }
  return wrong;
}

CameraSettings Settings(int width, int height) {
  CameraSettings s;
  s.pixel_format = CameraSettings::Format::kMono8;
  s.roi_width = width;
  s.roi_height = height;
  s.exposure_us = 10000;
  s.gain_db = 0;
  s.frame_rate_hz = 50;
  s.socket_buffer_bytes = 0;  // automatic: needed without the packet socket
  return s;
}

TEST(AravisGv, StreamsOverLoopbackWithContentIdsAndTimestamps) {
  FakeGvCamera camera;
  auto source = OpenByAddress();
  ASSERT_NE(source, nullptr);
  auto report = source->Configure(Settings(256, 64));
  ASSERT_TRUE(report.ok()) << report.error().message;
  EXPECT_EQ(source->description().width, 256);
  const int64_t before = HostNowNs();
  ASSERT_TRUE(source->Start().ok());
  uint64_t last_id = 0;
  int64_t last_ts = 0;
  for (int i = 0; i < 30; ++i) {
    FrameResult r = source->Next(DeadlineIn(seconds(20)));
    ASSERT_TRUE(r.ok()) << r.message();
    const Frame& f = r.frame();
    ASSERT_EQ(f.width, 256);
    ASSERT_EQ(f.height, 64);
    EXPECT_EQ(WrongPixels(f), 0) << "frame " << f.sequence;
    if (i > 0) {
      EXPECT_GT(f.sequence, last_id);
      EXPECT_GT(f.timestamp_ns, last_ts);
    }
    EXPECT_GE(f.timestamp_ns, before);
    EXPECT_LE(f.timestamp_ns, HostNowNs());
    last_id = f.sequence;
    last_ts = f.timestamp_ns;
  }
  EXPECT_EQ(source->stats().frames_incomplete, 0u);
  source->Close();
}

TEST(AravisGv, LostPacketsAreCountedAndNeverDelivered) {
  FakeGvCamera camera(/*lost_packets_per_thousand=*/20);
  auto source = OpenByAddress();
  ASSERT_NE(source, nullptr);
  // 16 KiB frames, about 14 packets: with 2% of them lost and no resend,
  // about a third of the frames are incomplete. (At 64x64 the fake camera
  // delivers almost no complete frame even without loss.)
  CameraSettings s = Settings(256, 64);
  s.packet_resend = false;
  s.frame_rate_hz = 100;
  auto report = source->Configure(s);
  ASSERT_TRUE(report.ok()) << report.error().message;
  ASSERT_TRUE(source->Start().ok());
  const auto give_up = HostClock::now() + seconds(120);
  int complete = 0;
  while (HostClock::now() < give_up &&
         (complete < 30 || source->stats().frames_incomplete + source->stats().frames_lost == 0)) {
    FrameResult r = source->Next(DeadlineIn(seconds(10)));
    if (!r.ok()) {
      ASSERT_EQ(r.kind(), SourceErrorKind::kTimeout) << r.message();
      continue;
    }
    EXPECT_EQ(r.frame().flags & kFrameIncomplete, 0u);
    EXPECT_EQ(WrongPixels(r.frame()), 0) << "frame " << r.frame().sequence;
    ++complete;
  }
  EXPECT_GE(complete, 30);
  EXPECT_GT(source->stats().frames_incomplete + source->stats().frames_lost, 0u)
      << "incomplete " << source->stats().frames_incomplete << " lost "
      << source->stats().frames_lost;
}

TEST(AravisGv, CameraKilledMidStreamIsReportedAndReconnected) {
  auto camera = std::make_unique<FakeGvCamera>();
  auto source = OpenByAddress();
  ASSERT_NE(source, nullptr);
  ASSERT_TRUE(source->Configure(Settings(128, 64)).ok());
  ASSERT_TRUE(source->Start().ok());
  for (int i = 0; i < 5; ++i) {
    FrameResult r = source->Next(DeadlineIn(seconds(20)));
    ASSERT_TRUE(r.ok()) << r.message();
  }
  camera->Kill();
  bool lost = false;
  const auto give_up = HostClock::now() + seconds(90);
  while (!lost && HostClock::now() < give_up) {
    FrameResult r = source->Next(DeadlineIn(seconds(2)));
    if (!r.ok() && r.kind() == SourceErrorKind::kDeviceLost) lost = true;
  }
  ASSERT_TRUE(lost) << "the loss was not detected";
  EXPECT_EQ(source->stats().device_losses, 1u);
  EXPECT_EQ(source->state(), SourceState::kStreaming);  // still: it reconnects

  camera->Start();
  int frames = 0;
  std::string last;
  const auto give_up_again = HostClock::now() + seconds(90);
  while (frames < 5 && HostClock::now() < give_up_again) {
    FrameResult r = source->Next(DeadlineIn(seconds(2)));
    if (r.ok()) {
      EXPECT_EQ(r.frame().width, 128);  // configuration re-applied
      EXPECT_EQ(WrongPixels(r.frame()), 0);
      ++frames;
    } else {
      last = r.message();
    }
  }
  EXPECT_EQ(frames, 5) << "no frames after the restart; last: " << last;
  EXPECT_EQ(source->stats().reconnections, 1u);
  source->Close();
}

TEST(AravisGv, RecordingGoesOnThroughAKilledAndRestartedCamera) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / ("sepadj_gv_rec_" + std::to_string(getpid()));
  fs::remove_all(dir);
  auto camera = std::make_unique<FakeGvCamera>();
  auto source = OpenByAddress();
  ASSERT_NE(source, nullptr);
  ASSERT_TRUE(source->Configure(Settings(128, 64)).ok());
  auto recorder = Recorder::Create(dir.string(), {});
  ASSERT_TRUE(recorder.ok());
  ASSERT_TRUE((*recorder)->AddCamera("gv", source->spec(), source->description()).ok());
  ASSERT_TRUE(source->Start().ok());
  std::atomic<bool> loss_reported{false};
  std::atomic<bool> back{false};
  RecordOptions options;
  options.frames_per_camera = 30;
  options.give_up_after_s = 120;
  options.on_event = [&](const std::string& event) {
    if (event.find("lost") != std::string::npos) loss_reported = true;
    if (event.find("frames again") != std::string::npos) back = true;
  };
  Status result;
  std::thread recording([&] { result = RecordSources({source.get()}, **recorder, options); });
  const auto give_up = HostClock::now() + seconds(120);
  while ((*recorder)->frames_written(0) < 10 && HostClock::now() < give_up) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  camera->Kill();
  while (!loss_reported && HostClock::now() < give_up) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  camera->Start();
  recording.join();
  ASSERT_TRUE(result.ok()) << result.message();
  EXPECT_TRUE(loss_reported);
  EXPECT_TRUE(back);
  auto summary = SummarizeRecording(dir.string(), /*verify=*/true);
  ASSERT_TRUE(summary.ok()) << summary.error().message;
  ASSERT_EQ(summary->cameras.size(), 1u);
  EXPECT_EQ(summary->cameras[0].frames, 30u);
  EXPECT_EQ(summary->cameras[0].verified, 30u);
  EXPECT_EQ(summary->cameras[0].camera.stats.device_losses, 1u);
  EXPECT_EQ(summary->cameras[0].camera.stats.reconnections, 1u);
  EXPECT_TRUE(summary->finished);
  source->Close();
  fs::remove_all(dir);
}

}  // namespace
}  // namespace sepadj::drivers
