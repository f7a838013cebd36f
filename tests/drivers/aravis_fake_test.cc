// The Aravis driver against Aravis's in-process fake camera (no network):
// configuration, a known fill pattern, frame ids, timestamps, buffer
// return, software trigger.
#include <arv.h>
#include <gtest/gtest.h>

#include <chrono>
#include <cstring>
#include <memory>

#include "drivers/aravis/aravis_source.h"
#include "drivers/registry.h"

namespace sepadj::drivers {
namespace {

using std::chrono::seconds;

// Pixel (x, y) of frame `id`: a pattern that changes with every frame.
uint8_t Expected(uint64_t id, int x, int y) {
  return static_cast<uint8_t>((x * 7 + y * 3 + id * 11) & 0xff);
}

void FillPattern(ArvBuffer* buffer, void*, guint32, guint32, ArvPixelFormat format) {
  if (format != ARV_PIXEL_FORMAT_MONO_8) return;
  // The buffer holds the payload (width * height bytes in Mono8); the size
  // Aravis reports is the received one, not set yet when filling.
  size_t received = 0;
  auto* data = static_cast<uint8_t*>(const_cast<void*>(arv_buffer_get_data(buffer, &received)));
  const int w = arv_buffer_get_image_width(buffer);
  const int h = arv_buffer_get_image_height(buffer);
  const uint64_t id = arv_buffer_get_frame_id(buffer);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      data[y * w + x] = Expected(id, x, y);
    }
  }
}

std::unique_ptr<FrameSource> OpenFake() {
  auto source = CreateSource("aravis:fake");
  EXPECT_TRUE(source.ok()) << source.error().message;
  EXPECT_TRUE((*source)->Open().ok());
  return std::move(*source);
}

TEST(AravisFake, OpensAndDescribesTheCamera) {
  auto source = OpenFake();
  EXPECT_EQ(source->state(), SourceState::kOpen);
  EXPECT_EQ(source->description().camera_id, "GV01");
  EXPECT_GT(source->description().width, 0);
  EXPECT_EQ(source->description().pixel_format, PixelFormat::kMono8);
}

TEST(AravisFake, ConfigureAdjustsTheRoiToTheIncrementAndRefusesOutOfRange) {
  auto source = OpenFake();
  CameraSettings s;
  s.roi_width = 320;
  s.roi_height = 240;
  s.frame_rate_hz = 50;
  auto report = source->Configure(s);
  ASSERT_TRUE(report.ok()) << report.error().message;
  EXPECT_EQ(source->description().width, 320);
  EXPECT_EQ(source->description().height, 240);

  CameraSettings too_big;
  too_big.roi_width = 100000;
  auto refused = source->Configure(too_big);
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.error().message.find("refused"), std::string::npos) << refused.error().message;
  EXPECT_EQ(source->description().width, 320);  // unchanged

  CameraSettings exposure;
  exposure.exposure_us = -5;
  auto bad = source->Configure(exposure);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.error().message.find("exposure_us"), std::string::npos);
}

TEST(AravisFake, StreamsTheFillPatternWithIncreasingIdsAndHostTimestamps) {
  auto source = OpenFake();
  auto* fake = static_cast<AravisSource*>(source.get())->fake_camera();
  ASSERT_NE(fake, nullptr);
  arv_fake_camera_set_fill_pattern(fake, FillPattern, nullptr);
  CameraSettings s;
  s.roi_width = 256;
  s.roi_height = 128;
  s.frame_rate_hz = 100;
  s.buffer_count = 4;
  ASSERT_TRUE(source->Configure(s).ok());
  const int64_t before = HostNowNs();
  ASSERT_TRUE(source->Start().ok());
  uint64_t last_id = 0;
  int64_t last_ts = 0;
  for (int i = 0; i < 20; ++i) {  // more frames than buffers: they are returned
    FrameResult r = source->Next(DeadlineIn(seconds(10)));
    ASSERT_TRUE(r.ok()) << r.message() << " incomplete " << source->stats().frames_incomplete
                        << " lost " << source->stats().frames_lost;
    const Frame& f = r.frame();
    const int64_t received = HostNowNs();
    ASSERT_EQ(f.width, 256);
    ASSERT_EQ(f.height, 128);
    ASSERT_EQ(f.stride_bytes, 256);
    if (i > 0) {
      EXPECT_GT(f.sequence, last_id);
      EXPECT_GT(f.timestamp_ns, last_ts);
    }
    EXPECT_GE(f.timestamp_ns, before);
    EXPECT_LE(f.timestamp_ns, received);
    last_id = f.sequence;
    last_ts = f.timestamp_ns;
    int wrong = 0;
    for (int y = 0; y < f.height; ++y) {
      const auto* row = reinterpret_cast<const uint8_t*>(f.row(y));
      for (int x = 0; x < f.width; ++x) wrong += row[x] != Expected(f.sequence, x, y);
    }
    EXPECT_EQ(wrong, 0) << "frame " << f.sequence;
  }
  EXPECT_EQ(source->stats().frames_delivered, 20u);
  EXPECT_EQ(source->stats().frames_incomplete, 0u);
  ASSERT_TRUE(source->Stop().ok());
  source->Close();
  EXPECT_EQ(source->state(), SourceState::kClosed);
}

TEST(AravisFake, FramesHeldAcrossStopAreFreedWhenReleased) {
  auto source = OpenFake();
  CameraSettings s;
  s.frame_rate_hz = 100;
  ASSERT_TRUE(source->Configure(s).ok());
  ASSERT_TRUE(source->Start().ok());
  FrameResult r = source->Next(DeadlineIn(seconds(10)));
  ASSERT_TRUE(r.ok()) << r.message();
  Frame held = r.take();
  ASSERT_TRUE(source->Stop().ok());
  EXPECT_TRUE(held.valid());
  held.Release();  // its stream is gone: the buffer is freed, not pushed
  EXPECT_FALSE(held.valid());
}

TEST(AravisFake, SoftwareTriggerGivesOneFramePerTrigger) {
  auto source = OpenFake();
  CameraSettings s;
  s.trigger = TriggerMode::kSoftware;
  auto report = source->Configure(s);
  ASSERT_TRUE(report.ok()) << report.error().message;
  ASSERT_TRUE(source->Start().ok());
  for (int i = 0; i < 3; ++i) {
    ASSERT_TRUE(source->SoftwareTrigger().ok());
    FrameResult r = source->Next(DeadlineIn(seconds(10)));
    ASSERT_TRUE(r.ok()) << r.message();
  }
}

TEST(AravisFake, NextBeforeStartIsAWrongStateError) {
  auto source = OpenFake();
  FrameResult r = source->Next(DeadlineIn(seconds(1)));
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.kind(), SourceErrorKind::kWrongState);
}

}  // namespace
}  // namespace sepadj::drivers
