// Recording: the on-disk format of multi-camera recordings (specified in
// docs/recording-format.md; this header is its reader and writer).
//
//   DIR/manifest.json            cameras, sizes, formats, calibration, truth
//   DIR/<camera>/index.csv       one line per frame: frame,sequence,
//                                timestamp_ns,flags,crc32,file
//   DIR/<camera>/frame_00000000.pgm ...   one binary PGM (P5) per frame,
//                                8-bit, or 16-bit big-endian as PGM demands
//
// Every reader error names the file and, for frames, the frame number and
// the camera's sequence number. Not for the real-time path except
// ReadPgmInto (no allocation) and PgmWriter::Write (no allocation).
#pragma once

#include <cstddef>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <span>
#include <string>
#include <vector>

#include "core/common/result.h"
#include "drivers/frame.h"
#include "drivers/frame_source.h"

namespace sepadj::drivers {

inline constexpr const char* kRecordingFormat = "sepadj.recording/1";

struct RecordedCamera {
  std::string id;      // [A-Za-z0-9_.-]+, also the folder name
  std::string source;  // spec it was recorded from, e.g. "aravis:127.0.0.1"
  int width = 0;
  int height = 0;
  PixelFormat pixel_format = PixelFormat::kMono8;
  int significant_bits = 8;
  double nominal_rate_hz = 0;
  // Written when the recording is finished (the source's own counters).
  SourceStats stats;
};

struct Manifest {
  std::vector<RecordedCamera> cameras;
  nlohmann::json calibration;   // network snapshot (sepadj.network/1) or null
  nlohmann::json ground_truth;  // synthetic recordings: truth, or null
  std::string created_utc;
  bool finished = false;  // false: the recorder did not end normally
};

struct IndexEntry {
  uint64_t frame = 0;     // position in the camera's recording, from 0
  uint64_t sequence = 0;  // camera's frame counter
  int64_t timestamp_ns = 0;
  uint32_t flags = 0;  // kFrameIncomplete
  uint32_t crc32 = 0;  // of the pixel bytes as stored in the file
  std::string file;    // relative to the camera folder
};

struct CameraIndex {
  std::vector<IndexEntry> entries;
  // Lines that could not be read (a recording cut off mid-line, damage):
  // "DIR/cam0/index.csv:17: ..." each; the other lines are kept.
  std::vector<std::string> warnings;
};

Result<Manifest> ReadManifest(const std::string& directory);
Status WriteManifest(const std::string& directory, const Manifest& manifest);  // atomic
Result<CameraIndex> ReadCameraIndex(const std::string& directory, const RecordedCamera& camera);

std::string FrameFileName(uint64_t frame);  // "frame_00000012.pgm"

// Writes frames of one geometry as PGM files. Holds a scratch buffer for
// the 16-bit byte swap, allocated once.
class PgmWriter {
 public:
  PgmWriter(std::string camera_id, int width, int height, PixelFormat format, int significant_bits);
  // Writes `path` (a NUL-terminated path) and returns the CRC-32 of the
  // pixel bytes as stored.
  Result<uint32_t> Write(const char* path, const Frame& frame);

 private:
  std::string camera_id_;
  int width_, height_;
  PixelFormat format_;
  int max_value_;
  std::vector<std::byte> scratch_;
};

// Reads the PGM at `path` into `pixels` (width*height*bpp bytes, rows
// packed, native endian). Checks the header against the expected geometry
// and, if `expected_crc32` is given, the checksum. The error names the file.
struct PgmExpectation {
  int width = 0;
  int height = 0;
  PixelFormat pixel_format = PixelFormat::kMono8;
  int significant_bits = 8;
  const uint32_t* crc32 = nullptr;  // checked when not null
};
Status ReadPgmInto(const char* path, const PgmExpectation& expected, std::span<std::byte> pixels);

}  // namespace sepadj::drivers
