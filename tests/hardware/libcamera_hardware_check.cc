// Hardware check for the libcamera driver, built but not run by ctest (CI
// has no camera):
//
//   build/release/tests/libcamera_hardware_check CAMERA_ID_OR_model=NAME [FRAMES]
//
// Opens the camera, captures FRAMES frames (default 50) and prints each
// frame's sequence, timestamp and mean grey value; exits non-zero on any
// error, and if sequences or timestamps do not increase.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "drivers/registry.h"

int main(int argc, char** argv) {
  using namespace sepadj::drivers;
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s CAMERA_ID|model=NAME [FRAMES]\n", argv[0]);
    return 2;
  }
  const int frames = argc > 2 ? std::atoi(argv[2]) : 50;
  auto source = CreateSource(std::string("libcamera:") + argv[1]);
  if (!source.ok()) return std::fprintf(stderr, "%s\n", source.error().message.c_str()), 1;
  if (auto s = (*source)->Open(); !s.ok())
    return std::fprintf(stderr, "%s\n", s.message().c_str()), 1;
  auto report = (*source)->Configure(CameraSettings());
  if (!report.ok()) return std::fprintf(stderr, "%s\n", report.error().message.c_str()), 1;
  for (const std::string& a : report->adjusted) std::printf("adjusted: %s\n", a.c_str());
  if (auto s = (*source)->Start(); !s.ok())
    return std::fprintf(stderr, "%s\n", s.message().c_str()), 1;
  uint64_t last_sequence = 0;
  int64_t last_timestamp = 0;
  int bad = 0;
  for (int i = 0; i < frames; ++i) {
    FrameResult r = (*source)->Next(DeadlineIn(std::chrono::seconds(5)));
    if (!r.ok()) {
      std::fprintf(stderr, "frame %d: %s %s\n", i,
                   std::string(SourceErrorKindName(r.kind())).c_str(), r.message().c_str());
      ++bad;
      continue;
    }
    const Frame& f = r.frame();
    double sum = 0;
    for (int y = 0; y < f.height; ++y) {
      for (int x = 0; x < f.width; ++x)
        sum += static_cast<double>(static_cast<uint8_t>(f.row(y)[x]));
    }
    std::printf("%s seq %llu t %lld ns %dx%d stride %d mean %.1f\n",
                std::string(f.camera_id).c_str(), static_cast<unsigned long long>(f.sequence),
                static_cast<long long>(f.timestamp_ns), f.width, f.height, f.stride_bytes,
                sum / (static_cast<double>(f.width) * f.height));
    if (i > 0 && (f.sequence <= last_sequence || f.timestamp_ns <= last_timestamp)) ++bad;
    last_sequence = f.sequence;
    last_timestamp = f.timestamp_ns;
  }
  (*source)->Close();
  return bad == 0 ? 0 : 1;
}
