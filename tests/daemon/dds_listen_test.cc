// End to end over real Cyclone DDS on the loopback profile: the daemon's
// publisher (OutputQueue + DdsPublisher) in this process, and as
// subscribers our `sepadj listen` process and the Python `cyclonedds`
// example (tools/python/subscribe_targets.py). Each test has its own domain
// id; the loopback profile is set before any participant exists.
#include <gtest/gtest.h>
#include <signal.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <nlohmann/json.hpp>
#include <thread>

#include "daemon/dds/cyclone_profile.h"
#include "daemon/dds/dds_publisher.h"
#include "daemon/dds/dds_subscriber.h"
#include "daemon/output/frame_json.h"
#include "daemon/output/output_queue.h"
#include "tests/support/process.h"

namespace sepadj {
namespace {

using output::FrameOutput;
using testing::ChildProcess;

class LoopbackEnvironment : public ::testing::Environment {
 public:
  void SetUp() override {
    const Status s = dds::UseCycloneProfile(dds::LoopbackProfilePath(SEPADJ_SOURCE_DIR));
    ASSERT_TRUE(s.ok()) << s.message();
  }
};
const auto* const kEnvironment = ::testing::AddGlobalTestEnvironment(new LoopbackEnvironment);

// A frame with values that exercise every field (not round numbers, so a
// lost digit shows).
FrameOutput MakeFrame(uint64_t sequence, int targets) {
  FrameOutput f;
  f.sequence = sequence;
  f.capture_time_ns = 1765700000000000000LL + static_cast<int64_t>(sequence) * 33333333;
  f.flags = sequence % 2 ? output::kFrameCameraMissing : 0;
  for (int i = 0; i < targets; ++i) {
    output::TargetOutput t;
    t.id = 1000 + i;
    const double s = static_cast<double>(sequence) + 0.1 * i;
    t.xyz = {std::sin(s) * 412.123456789, std::cos(s) * -377.987654321, 1234.5 + s / 7.0};
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) t.covariance(r, c) = 1e-4 * (1 + r + c) / (1.0 + i) + (r == c);
    }
    t.rays = static_cast<uint16_t>(2 + i % 3);
    t.rms_px = 0.0123f * static_cast<float>(i + 1);
    t.flags = i == targets - 1 ? output::kTargetTooFewRays : output::kTargetMeasured;
    f.targets.push_back(t);
  }
  f.solver.iterations = static_cast<uint32_t>(5 + sequence);
  f.solver.converged = sequence % 3 != 0;
  f.solver.sigma0 = 1.0 + 1.0 / (3.0 + static_cast<double>(sequence));
  f.solver.max_correction = 1.25e-6 / (1.0 + static_cast<double>(sequence));
  f.solver.latency = {11.5f, 310.25f, 20.0f, 41.75f, 402.5f};
  return f;
}

config::DdsConfig Config(int domain) {
  config::DdsConfig c;
  c.domain = domain;
  c.topic_prefix = "sepadjtest_";
  return c;
}

// Polls `pred` every 10 ms for at most 30 s (discovery over loopback takes
// well under a second; the bound only keeps a broken test from hanging).
template <class Pred>
bool WaitFor(Pred pred) {
  for (int i = 0; i < 3000; ++i) {
    if (pred()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return pred();
}

// The JSON of a frame without the field the publisher fills in.
nlohmann::json Comparable(nlohmann::json j) {
  j.erase("publication_time_ns");
  return j;
}

struct Publisher {
  explicit Publisher(const config::DdsConfig& config) {
    Result<std::unique_ptr<dds::DdsPublisher>> p =
        dds::DdsPublisher::Create(config, "test-cell", {"cam0", "cam1"}, 64);
    EXPECT_TRUE(p.ok()) << (p.ok() ? "" : p.error().message);
    if (p.ok()) dds = std::move(p.value());
    if (dds)
      queue = std::make_unique<output::OutputQueue>(output::OutputQueueOptions{},
                                                    std::vector<output::FrameSink*>{dds.get()});
  }
  std::unique_ptr<dds::DdsPublisher> dds;
  std::unique_ptr<output::OutputQueue> queue;
};

TEST(DdsListen, JsonLinesEqualPublishedFrames) {
  const config::DdsConfig config = Config(81);
  Publisher pub(config);
  ASSERT_TRUE(pub.dds);
  ChildProcess listen({SEPADJ_CLI, "listen", "--domain", "81", "--prefix", "sepadjtest_",
                       "--format", "jsonl", "--count", "5", "--timeout", "60"});
  ASSERT_GT(listen.pid(), 0);
  ASSERT_TRUE(WaitFor([&] { return pub.dds->MatchedTargetReaders() >= 1; }));
  std::vector<FrameOutput> sent;
  for (uint64_t seq = 1; seq <= 5; ++seq) {
    sent.push_back(MakeFrame(seq, 7));
    ASSERT_TRUE(pub.queue->TryPush(sent.back()));
  }
  const std::vector<std::string> lines = testing::SplitLines(listen.ReadAll());
  EXPECT_EQ(listen.Wait(), 0);
  ASSERT_EQ(lines.size(), 5u);
  int64_t last_publication = 0;
  for (size_t i = 0; i < lines.size(); ++i) {
    const nlohmann::json got = nlohmann::json::parse(lines[i]);
    EXPECT_EQ(Comparable(got), Comparable(output::FrameToJson("test-cell", sent[i])))
        << "frame " << i;
    const int64_t published = got.at("publication_time_ns").get<int64_t>();
    EXPECT_GE(published, last_publication);
    last_publication = published;
  }
  pub.queue->Stop();
  EXPECT_EQ(pub.queue->counters().written, 5u);
  EXPECT_EQ(pub.queue->counters().dropped, 0u);
}

// A subscriber that stops reading must not hold the publisher up (nor,
// through the output queue, the measurement): a `sepadj listen` process
// frozen with SIGSTOP (no reads, no acknowledgements) while 500 frames are
// published at 500 Hz. None may be dropped from the output queue (its 64
// slots would fill within 0.13 s if writes blocked), and a live reader in
// this process gets the newest frames meanwhile.
TEST(DdsListen, SubscriberThatStopsReadingDoesNotHoldThePublisherUp) {
  const config::DdsConfig config = Config(84);
  Publisher pub(config);
  ASSERT_TRUE(pub.dds);
  auto live = dds::DdsSubscriber::Create(config, dds::Topic::kTargets);
  ASSERT_TRUE(live.ok()) << live.error().message;
  ChildProcess frozen({SEPADJ_CLI, "listen", "--domain", "84", "--prefix", "sepadjtest_",
                       "--format", "jsonl", "--count", "1000", "--timeout", "120"});
  ASSERT_GT(frozen.pid(), 0);
  ASSERT_TRUE(WaitFor([&] { return pub.dds->MatchedTargetReaders() >= 2; }));
  ASSERT_TRUE(pub.queue->TryPush(MakeFrame(0, 20)));
  // It has received one (so it is matched and reading), then freezes.
  ASSERT_NE(frozen.ReadUntil("\"sequence\":0", 30000).find("\"sequence\":0"), std::string::npos);
  frozen.Kill(SIGSTOP);
  FrameOutput next = MakeFrame(1, 20);
  auto due = std::chrono::steady_clock::now();
  for (uint64_t seq = 1; seq <= 500; ++seq) {
    next.sequence = seq;
    pub.queue->TryPush(next);
    due += std::chrono::milliseconds(2);
    std::this_thread::sleep_until(due);
  }
  ASSERT_TRUE(WaitFor([&] { return pub.queue->counters().written == 501; }))
      << "written " << pub.queue->counters().written << ", dropped "
      << pub.queue->counters().dropped;
  EXPECT_EQ(pub.queue->counters().dropped, 0u);
  std::vector<dds::ReceivedFrame> got;
  uint64_t newest = 0;
  while (newest < 500) {
    got.clear();
    auto taken = (*live)->Take(5'000'000'000, &got, nullptr, nullptr);
    ASSERT_TRUE(taken.ok() && *taken > 0) << "the live reader got nothing";
    for (const dds::ReceivedFrame& f : got) newest = std::max(newest, f.frame.sequence);
  }
  frozen.Kill(SIGKILL);
  frozen.Wait();
  pub.queue->Stop();
}

TEST(DdsListen, CsvHasOneRowPerTarget) {
  Publisher pub(Config(82));
  ASSERT_TRUE(pub.dds);
  ChildProcess listen({SEPADJ_CLI, "listen", "--domain", "82", "--prefix", "sepadjtest_",
                       "--format", "csv", "--count", "2", "--timeout", "60"});
  ASSERT_TRUE(WaitFor([&] { return pub.dds->MatchedTargetReaders() >= 1; }));
  const FrameOutput a = MakeFrame(10, 3), b = MakeFrame(11, 2);
  ASSERT_TRUE(pub.queue->TryPush(a));
  ASSERT_TRUE(pub.queue->TryPush(b));
  const std::vector<std::string> lines = testing::SplitLines(listen.ReadAll());
  EXPECT_EQ(listen.Wait(), 0);
  ASSERT_EQ(lines.size(), 1u + 3u + 2u);
  EXPECT_EQ(lines[0],
            "system_id,sequence,capture_time_ns,target_id,x,y,z,sx,sy,sz,rays,rms_px,flags,"
            "iterations,converged,sigma0");
  char expected[512];
  const output::TargetOutput& t = a.targets[1];
  std::snprintf(expected, sizeof expected,
                "test-cell,10,%lld,1001,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%u,%.9g,%u,15,1,%.17g",
                static_cast<long long>(a.capture_time_ns), t.xyz.x(), t.xyz.y(), t.xyz.z(),
                std::sqrt(t.covariance(0, 0)), std::sqrt(t.covariance(1, 1)),
                std::sqrt(t.covariance(2, 2)), t.rays, t.rms_px, t.flags, a.solver.sigma0);
  EXPECT_EQ(lines[2], expected);
  EXPECT_EQ(lines[5].substr(0, 13), "test-cell,11,");
}

TEST(DdsListen, LateJoinerGetsStatusAndPoses) {
  Publisher pub(Config(83));
  ASSERT_TRUE(pub.dds);
  output::StatusOutput status;
  status.time_ns = 1765700000123456789LL;
  status.state = output::DaemonState::kDegraded;
  status.frame_rate_hz = 29.97;
  status.cameras = {{"cam0", true, 1200, 0, true}, {"cam1", false, 1150, 50, false}};
  status.frame_sets = 1190;
  status.frames_not_converged = 3;
  status.message = "cam1 lost";
  pub.queue->PostStatus(status);
  // Written before the frame is queued, so its frames_published is 0.
  ASSERT_TRUE(WaitFor([&] { return pub.queue->counters().statuses_written == 1; }));
  FrameOutput frame = MakeFrame(1, 1);
  frame.poses_changed = true;
  output::CameraPoseOutput pose;
  pose.camera = 1;
  pose.center = {100.5, -200.25, 3000.125};
  pose.sigma_center = {0.01, 0.02, 0.03};
  pose.fixed = true;
  frame.poses.push_back(pose);
  ASSERT_TRUE(pub.queue->TryPush(frame));
  ASSERT_TRUE(WaitFor([&] {
    const output::OutputCounters c = pub.queue->counters();
    return c.statuses_written == 1 && c.written == 1;
  }));
  // Started after the samples were written: transient-local delivers them.
  ChildProcess status_listen({SEPADJ_CLI, "listen", "--domain", "83", "--prefix", "sepadjtest_",
                              "--topic", "status", "--format", "jsonl", "--count", "1", "--timeout",
                              "60"});
  ChildProcess pose_listen({SEPADJ_CLI, "listen", "--domain", "83", "--prefix", "sepadjtest_",
                            "--topic", "camera_poses", "--format", "jsonl", "--count", "1",
                            "--timeout", "60"});
  const std::vector<std::string> status_lines = testing::SplitLines(status_listen.ReadAll());
  const std::vector<std::string> pose_lines = testing::SplitLines(pose_listen.ReadAll());
  EXPECT_EQ(status_listen.Wait(), 0);
  EXPECT_EQ(pose_listen.Wait(), 0);
  ASSERT_EQ(status_lines.size(), 1u);
  status.frames_published = 0;  // the queue's counters when the status was written
  status.frames_dropped = 0;
  nlohmann::json expected_status = output::StatusToJson("test-cell", status);
  const nlohmann::json got_status = nlohmann::json::parse(status_lines[0]);
  EXPECT_EQ(got_status, expected_status);
  EXPECT_EQ(got_status.at("cameras_lost"), 1);
  ASSERT_EQ(pose_lines.size(), 1u);
  EXPECT_EQ(nlohmann::json::parse(pose_lines[0]),
            output::PoseToJson("test-cell", "cam1", 1, frame.capture_time_ns, pose));
}

TEST(DdsListen, InProcessSubscriberDecodesEveryField) {
  Publisher pub(Config(84));
  ASSERT_TRUE(pub.dds);
  Result<std::unique_ptr<dds::DdsSubscriber>> sub =
      dds::DdsSubscriber::Create(Config(84), dds::Topic::kTargets);
  ASSERT_TRUE(sub.ok()) << sub.error().message;
  ASSERT_TRUE(WaitFor([&] { return pub.dds->MatchedTargetReaders() >= 1; }));
  const FrameOutput sent = MakeFrame(42, 20);
  ASSERT_TRUE(pub.queue->TryPush(sent));
  std::vector<dds::ReceivedFrame> frames;
  for (int i = 0; i < 30 && frames.empty(); ++i) {
    ASSERT_TRUE((*sub)->Take(DDS_SECS(1), &frames, nullptr, nullptr).ok());
  }
  ASSERT_EQ(frames.size(), 1u);
  EXPECT_EQ(frames[0].system_id, "test-cell");
  const FrameOutput& got = frames[0].frame;
  ASSERT_EQ(got.targets.size(), sent.targets.size());
  for (size_t i = 0; i < got.targets.size(); ++i) {
    EXPECT_EQ(got.targets[i].xyz, sent.targets[i].xyz);
    EXPECT_EQ(got.targets[i].covariance, sent.targets[i].covariance);
    EXPECT_EQ(got.targets[i].flags, sent.targets[i].flags);
  }
  EXPECT_EQ(got.solver.sigma0, sent.solver.sigma0);
  EXPECT_EQ(got.solver.latency.centroid, sent.solver.latency.centroid);
}

TEST(DdsPython, CyclonePackageSubscriberDecodesFrames) {
  if (::access(SEPADJ_VENV_PYTHON, X_OK) != 0) {
    GTEST_SKIP() << SEPADJ_VENV_PYTHON << " missing: run scripts/python-venv.sh";
  }
  Publisher pub(Config(85));
  ASSERT_TRUE(pub.dds);
  ChildProcess python({SEPADJ_VENV_PYTHON, SEPADJ_SOURCE_DIR "/tools/python/subscribe_targets.py",
                       "--domain", "85", "--prefix", "sepadjtest_", "--count", "4", "--timeout",
                       "60"});
  ASSERT_GT(python.pid(), 0);
  ASSERT_TRUE(WaitFor([&] { return pub.dds->MatchedTargetReaders() >= 1; }))
      << "the Python reader never matched (type or QoS mismatch?)";
  std::vector<FrameOutput> sent;
  for (uint64_t seq = 100; seq < 104; ++seq) {
    sent.push_back(MakeFrame(seq, 5));
    ASSERT_TRUE(pub.queue->TryPush(sent.back()));
  }
  const std::vector<std::string> lines = testing::SplitLines(python.ReadAll());
  EXPECT_EQ(python.Wait(), 0);
  ASSERT_EQ(lines.size(), 4u);
  for (size_t i = 0; i < lines.size(); ++i) {
    EXPECT_EQ(Comparable(nlohmann::json::parse(lines[i])),
              Comparable(output::FrameToJson("test-cell", sent[i])))
        << "frame " << i;
  }
}

// The generic tool of the Python package decodes our topics without our
// IDL: the type comes from the writer by XTypes type discovery.
TEST(DdsPython, GenericSubscribeToolDecodesWithoutOurIdl) {
  const std::string tool = std::string(SEPADJ_SOURCE_DIR) + "/build/venv/bin/cyclonedds";
  if (::access(tool.c_str(), X_OK) != 0) {
    GTEST_SKIP() << tool << " missing: run scripts/python-venv.sh";
  }
  Publisher pub(Config(88));
  ASSERT_TRUE(pub.dds);
  ChildProcess subscribe({tool, "subscribe", "sepadjtest_targets", "-i", "88",
                          "--suppress-progress-bar", "--color", "none"},
                         /*capture_stderr=*/true);
  ASSERT_TRUE(WaitFor([&] { return pub.dds->MatchedTargetReaders() >= 1; }))
      << subscribe.ReadUntil("never", 0);
  // Once in 262 runs under ctest -j2 the tool printed nothing of a single
  // sample written right after the match (it resolves the type through
  // XTypes around then): write the frame again until it shows.
  std::string out;
  for (int attempt = 0; attempt < 60 && out.find("frame_sequence=31") == std::string::npos;
       ++attempt) {
    ASSERT_TRUE(pub.queue->TryPush(MakeFrame(31, 2)));
    out = subscribe.ReadUntil("frame_sequence=31", 500);
  }
  subscribe.Kill();
  subscribe.Wait();
  EXPECT_NE(out.find("TargetFrame("), std::string::npos) << out;
  EXPECT_NE(out.find("system_id='test-cell'"), std::string::npos) << out;
  EXPECT_NE(out.find("frame_sequence=31"), std::string::npos) << out;
  EXPECT_NE(out.find("id=1001"), std::string::npos) << out;
}

}  // namespace
}  // namespace sepadj
