// Recorder and player: a recording written from frames reads back bit for
// bit, with sequence numbers and timestamps; pace, loop and start offset;
// damaged recordings give errors that name the file and the frame, and the
// rest still plays.
#include "drivers/player/recording.h"

#include <gtest/gtest.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "drivers/frame_pool.h"
#include "drivers/player/player_source.h"
#include "drivers/player/recorder.h"
#include "drivers/registry.h"
#include "tests/support/allocation_counter.h"

namespace sepadj::drivers {
namespace {

namespace fs = std::filesystem;
using std::chrono::seconds;

fs::path TempDir(const std::string& name) {
  fs::path dir = fs::temp_directory_path() / ("sepadj_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  return dir;
}

uint16_t Pixel(int camera, uint64_t frame, int x, int y) {
  return static_cast<uint16_t>((camera * 1000 + frame * 37 + x * 13 + y * 101) & 0xffff);
}

constexpr int64_t kPeriodNs = 10'000'000;  // 100 Hz

// Writes `frames` frames for each of two cameras: cam8 (Mono8, 40x30) and
// cam16 (Mono16 12-bit, 24x16, stride with padding), timestamps 10 ms
// apart, cam16 5 ms after cam8, sequence starting at 100 with one gap.
void WriteRecording(const fs::path& dir, int frames) {
  auto recorder = Recorder::Create(dir.string(), {nlohmann::json{{"note", "calibration"}}, {}});
  ASSERT_TRUE(recorder.ok()) << recorder.error().message;
  StreamDescription d8{"cam8", 40, 30, PixelFormat::kMono8, 8, 100};
  StreamDescription d16{"cam16", 24, 16, PixelFormat::kMono16, 12, 100};
  ASSERT_TRUE((*recorder)->AddCamera("cam8", "test:8", d8).ok());
  ASSERT_TRUE((*recorder)->AddCamera("cam16", "test:16", d16).ok());
  auto pool = FramePool::Create(2, 64 * 16 * 2);
  ASSERT_TRUE(pool.ok());
  for (int i = 0; i < frames; ++i) {
    const uint64_t seq = 100 + i + (i >= 3 ? 1 : 0);  // frame 103 lost
    Frame f8 = (*pool)->Acquire();
    f8.width = 40;
    f8.height = 30;
    f8.stride_bytes = 40;
    f8.sequence = seq;
    f8.timestamp_ns = 1'000'000'000 + i * kPeriodNs;
    for (int y = 0; y < 30; ++y) {
      for (int x = 0; x < 40; ++x) {
        f8.mutable_data()[y * 40 + x] = std::byte(Pixel(0, seq, x, y) & 0xff);
      }
    }
    ASSERT_TRUE((*recorder)->Write(0, f8).ok());
    Frame f16 = (*pool)->Acquire();
    f16.width = 24;
    f16.height = 16;
    f16.stride_bytes = 64;  // padded rows
    f16.pixel_format = PixelFormat::kMono16;
    f16.significant_bits = 12;
    f16.sequence = seq;
    f16.timestamp_ns = 1'005'000'000 + i * kPeriodNs;
    f16.flags = i == 1 ? kFrameIncomplete : 0;
    for (int y = 0; y < 16; ++y) {
      auto* row = reinterpret_cast<uint16_t*>(f16.mutable_data() + y * 64);
      for (int x = 0; x < 24; ++x) row[x] = Pixel(1, seq, x, y) & 0x0fff;
    }
    ASSERT_TRUE((*recorder)->Write(1, f16).ok());
  }
  SourceStats s;
  s.frames_lost = 1;
  ASSERT_TRUE((*recorder)->Finish({s, SourceStats{}}).ok());
}

std::unique_ptr<FrameSource> OpenPlayer(const std::string& address) {
  auto source = CreateSource("player:" + address);
  EXPECT_TRUE(source.ok()) << source.error().message;
  if (!source.ok()) return nullptr;
  Status s = (*source)->Open();
  EXPECT_TRUE(s.ok()) << s.message();
  EXPECT_TRUE((*source)->Start().ok());
  return std::move(*source);
}

void ExpectContent(const Frame& f) {
  const int camera = f.camera_id == "cam8" ? 0 : 1;
  int wrong = 0;
  for (int y = 0; y < f.height; ++y) {
    for (int x = 0; x < f.width; ++x) {
      if (f.pixel_format == PixelFormat::kMono8) {
        wrong += static_cast<uint8_t>(f.row(y)[x]) != (Pixel(camera, f.sequence, x, y) & 0xff);
      } else {
        wrong += reinterpret_cast<const uint16_t*>(f.row(y))[x] !=
                 (Pixel(camera, f.sequence, x, y) & 0x0fff);
      }
    }
  }
  EXPECT_EQ(wrong, 0) << f.camera_id << " sequence " << f.sequence;
}

// Heap allocations while 50 frames play (each released at once).
long AllocationsOver50Frames(FrameSource& player) {
  test_support::AllocationScope scope;
  for (int i = 0; i < 50; ++i) {
    FrameResult r = player.Next(DeadlineIn(seconds(5)));
    EXPECT_TRUE(r.ok()) << r.message();
  }
  return scope.count();
}

// cam8's frame 1 cut off in its pixels, one byte of frame 3's flipped.
void DamageFrames1And3(const fs::path& dir) {
  fs::resize_file(dir / "cam8" / "frame_00000001.pgm", 200);
  std::fstream f(dir / "cam8" / "frame_00000003.pgm",
                 std::ios::binary | std::ios::in | std::ios::out);
  f.seekp(-5, std::ios::end);
  f.put('\x7f');
}

// Plays to the end: the sequences played (their content checked) and the
// messages of the damaged frames.
void PlayToEnd(FrameSource& player, std::vector<uint64_t>* played,
               std::vector<std::string>* errors) {
  for (;;) {
    FrameResult r = player.Next(DeadlineIn(seconds(5)));
    if (r.ok()) {
      played->push_back(r.frame().sequence);
      ExpectContent(r.frame());
      continue;
    }
    if (r.kind() == SourceErrorKind::kEndOfStream) return;
    ASSERT_EQ(r.kind(), SourceErrorKind::kCorruptFrame) << r.message();
    errors->push_back(r.message());
  }
}

TEST(PlayerAddress, OptionsAndTheirErrors) {
  Result<PlayerOptions> o =
      ParsePlayerAddress("/rec?camera=c1&pace=recorded&loop&speed=2&start_s=1.5");
  ASSERT_TRUE(o.ok()) << o.error().message;
  EXPECT_EQ(o->directory, "/rec");
  EXPECT_EQ(o->camera, "c1");
  EXPECT_EQ(o->pace, PlayerOptions::Pace::kRecorded);
  EXPECT_TRUE(o->loop);  // a bare key is key=1
  EXPECT_EQ(o->speed, 2.0);
  EXPECT_EQ(o->start_offset_s, 1.5);
  Result<PlayerOptions> pace = ParsePlayerAddress("/rec?pace=slow");
  ASSERT_FALSE(pace.ok());
  EXPECT_EQ(pace.error().message,
            "player:/rec?pace=slow: pace \"slow\": expected recorded or fast");
  Result<PlayerOptions> speed = ParsePlayerAddress("/rec?speed=2x");
  ASSERT_FALSE(speed.ok());
  EXPECT_EQ(speed.error().message, "player:/rec?speed=2x: speed \"2x\" is not a number");
  Result<PlayerOptions> unknown = ParsePlayerAddress("/rec?&colour=1");
  ASSERT_FALSE(unknown.ok());
  EXPECT_EQ(unknown.error().message,
            "player:/rec?&colour=1: unknown option \"colour\" (known: camera, pace, speed, loop, "
            "start_s, preload)");
}

TEST(Recording, ManifestDescribesTheCameras) {
  const fs::path dir = TempDir("manifest");
  WriteRecording(dir, 5);
  auto m = ReadManifest(dir.string());
  ASSERT_TRUE(m.ok()) << m.error().message;
  ASSERT_EQ(m->cameras.size(), 2u);
  EXPECT_EQ(m->cameras[0].id, "cam8");
  EXPECT_EQ(m->cameras[1].pixel_format, PixelFormat::kMono16);
  EXPECT_EQ(m->cameras[1].significant_bits, 12);
  EXPECT_EQ(m->cameras[0].stats.frames_lost, 1u);
  EXPECT_TRUE(m->finished);
  EXPECT_EQ(m->calibration["note"], "calibration");
  auto index = ReadCameraIndex(dir.string(), m->cameras[1]);
  ASSERT_TRUE(index.ok());
  ASSERT_EQ(index->entries.size(), 5u);
  EXPECT_EQ(index->entries[1].flags, kFrameIncomplete);
  EXPECT_EQ(index->entries[4].sequence, 105u);
  fs::remove_all(dir);
}

TEST(Recording, SixteenBitFramesAreStandardBigEndianPgm) {
  const fs::path dir = TempDir("pgm16");
  WriteRecording(dir, 1);
  std::ifstream in(dir / "cam16" / "frame_00000000.pgm", std::ios::binary);
  std::string magic, comment_start;
  in >> magic;
  EXPECT_EQ(magic, "P5");
  std::string line;
  std::getline(in, line);  // end of the magic line
  std::getline(in, line);
  EXPECT_EQ(line.rfind("# sepadj camera=cam16 sequence=100", 0), 0u) << line;
  int w = 0, h = 0, max = 0;
  in >> w >> h >> max;
  in.get();
  EXPECT_EQ(w, 24);
  EXPECT_EQ(h, 16);
  EXPECT_EQ(max, 4095);
  unsigned char first[2];
  in.read(reinterpret_cast<char*>(first), 2);
  EXPECT_EQ((first[0] << 8) | first[1], Pixel(1, 100, 0, 0) & 0x0fff);  // MSB first
  fs::remove_all(dir);
}

TEST(Player, PlaysAllCamerasInCaptureOrderBitForBit) {
  const fs::path dir = TempDir("play");
  WriteRecording(dir, 6);
  auto player = OpenPlayer(dir.string());
  ASSERT_NE(player, nullptr);
  int64_t last = 0;
  int n8 = 0, n16 = 0;
  for (int i = 0; i < 12; ++i) {
    FrameResult r = player->Next(DeadlineIn(seconds(5)));
    ASSERT_TRUE(r.ok()) << r.message();
    const Frame& f = r.frame();
    EXPECT_GT(f.timestamp_ns, last);
    last = f.timestamp_ns;
    EXPECT_EQ(f.camera_id, i % 2 == 0 ? "cam8" : "cam16");
    (f.camera_id == "cam8" ? n8 : n16)++;
    ExpectContent(f);
    if (f.camera_id == "cam16" && f.sequence == 101) {
      EXPECT_EQ(f.flags, kFrameIncomplete);
    }
  }
  EXPECT_EQ(n8, 6);
  EXPECT_EQ(n16, 6);
  FrameResult end = player->Next(DeadlineIn(seconds(5)));
  ASSERT_FALSE(end.ok());
  EXPECT_EQ(end.kind(), SourceErrorKind::kEndOfStream);
  fs::remove_all(dir);
}

TEST(Player, OneCameraLoopAndStartOffset) {
  const fs::path dir = TempDir("loop");
  WriteRecording(dir, 5);
  // Start 15 ms after cam16's first frame: its frames at 5 and 15 ms are skipped.
  auto player = OpenPlayer(dir.string() + "?camera=cam16&loop=1&start_s=0.015");
  ASSERT_NE(player, nullptr);
  std::vector<uint64_t> sequences;
  int64_t last = 0;
  for (int i = 0; i < 7; ++i) {
    FrameResult r = player->Next(DeadlineIn(seconds(5)));
    ASSERT_TRUE(r.ok()) << r.message();
    EXPECT_EQ(r.frame().camera_id, "cam16");
    EXPECT_GT(r.frame().timestamp_ns, last);  // still increasing across the loop
    last = r.frame().timestamp_ns;
    sequences.push_back(r.frame().sequence);
    ExpectContent(r.frame());
  }
  EXPECT_EQ(sequences, (std::vector<uint64_t>{102, 104, 105, 102, 104, 105, 102}));
  fs::remove_all(dir);
}

TEST(Player, RecordedPaceWaitsForEachFrameAndTimesOutBeforeIt) {
  const fs::path dir = TempDir("pace");
  WriteRecording(dir, 3);
  // speed 0.001: frames 10 ms apart in the recording are 10 s apart here.
  auto player = OpenPlayer(dir.string() + "?camera=cam8&pace=recorded&speed=0.001");
  ASSERT_NE(player, nullptr);
  FrameResult first = player->Next(DeadlineIn(seconds(30)));
  ASSERT_TRUE(first.ok()) << first.message();
  FrameResult second = player->Next(DeadlineIn(std::chrono::milliseconds(1)));
  ASSERT_FALSE(second.ok());
  EXPECT_EQ(second.kind(), SourceErrorKind::kTimeout);
  EXPECT_TRUE(second.message().empty());
  fs::remove_all(dir);
}

TEST(Player, TruncatedAndCorruptFramesAreNamedAndTheRestPlays) {
  const fs::path dir = TempDir("damage");
  WriteRecording(dir, 5);
  DamageFrames1And3(dir);
  auto player = OpenPlayer(dir.string() + "?camera=cam8");
  ASSERT_NE(player, nullptr);
  std::vector<std::string> errors;
  std::vector<uint64_t> played;
  PlayToEnd(*player, &played, &errors);
  EXPECT_EQ(played, (std::vector<uint64_t>{100, 102, 105}));
  ASSERT_EQ(errors.size(), 2u);
  EXPECT_NE(errors[0].find("cam8/frame_00000001.pgm"), std::string::npos) << errors[0];
  EXPECT_NE(errors[0].find("truncated"), std::string::npos) << errors[0];
  EXPECT_NE(errors[0].find("frame 1, sequence 101"), std::string::npos) << errors[0];
  EXPECT_NE(errors[1].find("cam8/frame_00000003.pgm"), std::string::npos) << errors[1];
  EXPECT_NE(errors[1].find("CRC"), std::string::npos) << errors[1];
  fs::remove_all(dir);
}

TEST(Player, MissingFrameFileAndCutOffIndexLine) {
  const fs::path dir = TempDir("cut");
  WriteRecording(dir, 4);
  fs::remove(dir / "cam16" / "frame_00000000.pgm");
  {
    std::ofstream index(dir / "cam16" / "index.csv", std::ios::app);
    index << "4,105,1045000000,0,12";  // the recorder died mid-line
  }
  auto source = CreateSource("player:" + dir.string() + "?camera=cam16");
  ASSERT_TRUE(source.ok());
  ASSERT_TRUE((*source)->Open().ok());
  auto* player = static_cast<PlayerSource*>(source->get());
  ASSERT_EQ(player->warnings().size(), 1u);
  EXPECT_NE(player->warnings()[0].find("cam16/index.csv:6: line cut off"), std::string::npos)
      << player->warnings()[0];
  EXPECT_EQ(player->frames_per_pass(), 4u);
  ASSERT_TRUE((*source)->Start().ok());
  FrameResult r = (*source)->Next(DeadlineIn(seconds(5)));
  ASSERT_EQ(r.kind(), SourceErrorKind::kCorruptFrame);
  EXPECT_NE(r.message().find("cam16/frame_00000000.pgm: cannot open"), std::string::npos)
      << r.message();
  int ok = 0;
  while ((*source)->Next(DeadlineIn(seconds(5))).ok()) ++ok;
  EXPECT_EQ(ok, 3);
  fs::remove_all(dir);
}

TEST(Player, BadManifestAndOptionsAreRefusedWithTheFileNamed) {
  const fs::path dir = TempDir("badmanifest");
  fs::create_directories(dir);
  {
    std::ofstream m(dir / "manifest.json");
    m << R"({"format": "sepadj.recording/1", "cameras": [{"id": "a/b", "width": 4, "height": 4, "pixel_format": "Mono8"}]})";
  }
  auto source = CreateSource("player:" + dir.string());
  ASSERT_TRUE(source.ok());
  Status s = (*source)->Open();
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.message().find("manifest.json: cameras[0].id \"a/b\""), std::string::npos)
      << s.message();
  EXPECT_FALSE(CreateSource("player:" + dir.string() + "?pace=slow").ok());
  EXPECT_FALSE(CreateSource("player:" + dir.string() + "?colour=1").ok());
  EXPECT_FALSE(CreateSource("nosuch:thing").ok());
  fs::remove_all(dir);
}

TEST(Player, ConfigureRefusesCameraSettings) {
  const fs::path dir = TempDir("cfg");
  WriteRecording(dir, 2);
  auto source = CreateSource("player:" + dir.string());
  ASSERT_TRUE(source.ok());
  ASSERT_TRUE((*source)->Open().ok());
  CameraSettings s;
  s.exposure_us = 100;
  auto r = (*source)->Configure(s);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.error().message.find("exposure_us"), std::string::npos);
  EXPECT_TRUE((*source)->Configure(CameraSettings()).ok());
  fs::remove_all(dir);
}

TEST(Player, SteadyPlaybackAllocatesNothing) {
  const fs::path dir = TempDir("alloc");
  WriteRecording(dir, 8);
  auto player = OpenPlayer(dir.string() + "?loop=1");
  ASSERT_NE(player, nullptr);
  { FrameResult warm = player->Next(DeadlineIn(seconds(5))); }
  EXPECT_EQ(AllocationsOver50Frames(*player), 0);
  fs::remove_all(dir);
}

// preload=1: the same frames, in the same order, lent from memory: the
// same entry has the same pixels' address on every pass (no copy), the
// consumer may hold buffer_count frames, and nothing is allocated.
TEST(Player, PreloadLendsTheSameFramesFromMemory) {
  const fs::path dir = TempDir("preload");
  WriteRecording(dir, 4);
  auto from_disk = OpenPlayer(dir.string() + "?loop=1");
  auto preloaded = OpenPlayer(dir.string() + "?loop=1&preload=1");
  ASSERT_NE(from_disk, nullptr);
  ASSERT_NE(preloaded, nullptr);
  std::vector<const std::byte*> first_pass;
  for (int i = 0; i < 16; ++i) {  // two passes of 8
    FrameResult a = from_disk->Next(DeadlineIn(seconds(5)));
    FrameResult b = preloaded->Next(DeadlineIn(seconds(5)));
    ASSERT_TRUE(a.ok()) << a.message();
    ASSERT_TRUE(b.ok()) << b.message();
    EXPECT_EQ(b.frame().camera_id, a.frame().camera_id);
    EXPECT_EQ(b.frame().sequence, a.frame().sequence);
    EXPECT_EQ(b.frame().timestamp_ns, a.frame().timestamp_ns);
    EXPECT_EQ(b.frame().flags, a.frame().flags);
    EXPECT_EQ(b.frame().stride_bytes, a.frame().stride_bytes);
    ExpectContent(b.frame());
    EXPECT_EQ(reinterpret_cast<uintptr_t>(b.frame().row(0)) % 64, 0u);
    if (i < 8) {
      first_pass.push_back(b.frame().row(0));
    } else {
      EXPECT_EQ(b.frame().row(0), first_pass[static_cast<size_t>(i - 8)]) << i;
    }
  }
  // The consumer holds every frame it may: the next is refused, and plays
  // once one is given back.
  std::vector<FrameResult> held;
  for (int i = 0; i < PlayerOptions().buffer_count; ++i) {
    held.push_back(preloaded->Next(DeadlineIn(seconds(5))));
    ASSERT_TRUE(held.back().ok()) << held.back().message();
  }
  FrameResult refused = preloaded->Next(DeadlineIn(seconds(5)));
  ASSERT_EQ(refused.kind(), SourceErrorKind::kWrongState);
  EXPECT_NE(refused.message().find("all 8 frame buffers are held"), std::string::npos)
      << refused.message();
  held.pop_back();
  EXPECT_TRUE(preloaded->Next(DeadlineIn(seconds(5))).ok());
  held.clear();
  EXPECT_EQ(AllocationsOver50Frames(*preloaded), 0);
  fs::remove_all(dir);
}

// Damage is found while preloading (warnings), and each damaged frame is
// still reported in its turn, with the same message as from disk.
TEST(Player, PreloadReportsDamagedFramesInTheirTurnAndRefusesAPassTooLarge) {
  const fs::path dir = TempDir("preload_damage");
  WriteRecording(dir, 5);
  DamageFrames1And3(dir);
  auto source = CreateSource("player:" + dir.string() + "?camera=cam8&preload=1");
  ASSERT_TRUE(source.ok());
  ASSERT_TRUE((*source)->Open().ok());
  auto* player = static_cast<PlayerSource*>(source->get());
  ASSERT_EQ(player->warnings().size(), 2u);
  EXPECT_NE(player->warnings()[0].find("frame_00000001.pgm: truncated"), std::string::npos)
      << player->warnings()[0];
  ASSERT_TRUE((*source)->Start().ok());
  std::vector<std::string> errors;
  std::vector<uint64_t> played;
  PlayToEnd(**source, &played, &errors);
  EXPECT_EQ(played, (std::vector<uint64_t>{100, 102, 105}));
  ASSERT_EQ(errors.size(), 2u);
  EXPECT_NE(errors[0].find("frame 1, sequence 101"), std::string::npos) << errors[0];
  EXPECT_NE(errors[1].find("CRC"), std::string::npos) << errors[1];
  EXPECT_EQ(player->stats().frames_lost, 2u);

  PlayerOptions o;
  o.directory = dir.string();
  o.preload = true;
  o.preload_limit_bytes = 5000;  // 5 x (1200 + 768) bytes, each frame at a 64-byte boundary
  PlayerSource too_large(o);
  Status s = too_large.Open();
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.message(),
            dir.string() +
                ": preload: one pass is 9920 bytes, more than the limit of 5000 bytes; "
                "play it from disk (without preload)");
  fs::remove_all(dir);
}

TEST(Recorder, RecordSourcesRecordsAPlayerIntoANewRecording) {
  const fs::path in = TempDir("rec_in");
  const fs::path out = TempDir("rec_out");
  WriteRecording(in, 6);
  auto player = OpenPlayer(in.string() + "?camera=cam16");
  ASSERT_NE(player, nullptr);
  auto recorder = Recorder::Create(out.string(), {});
  ASSERT_TRUE(recorder.ok());
  ASSERT_TRUE((*recorder)->AddCamera("copy", player->spec(), player->description()).ok());
  RecordOptions options;
  options.frames_per_camera = 4;
  Status s = RecordSources({player.get()}, **recorder, options);
  ASSERT_TRUE(s.ok()) << s.message();
  auto copy = OpenPlayer(out.string());
  ASSERT_NE(copy, nullptr);
  for (uint64_t expected : {100, 101, 102, 104}) {
    FrameResult r = copy->Next(DeadlineIn(seconds(5)));
    ASSERT_TRUE(r.ok()) << r.message();
    EXPECT_EQ(r.frame().sequence, expected);
    r.frame().camera_id = "cam16";  // the content is cam16's
    ExpectContent(r.frame());
  }
  EXPECT_EQ(copy->Next(DeadlineIn(seconds(5))).kind(), SourceErrorKind::kEndOfStream);
  EXPECT_FALSE(Recorder::Create(out.string(), {}).ok());  // not empty
  fs::remove_all(in);
  fs::remove_all(out);
}

}  // namespace
}  // namespace sepadj::drivers
