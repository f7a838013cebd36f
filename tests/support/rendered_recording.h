// Test support: the rendered cell of rendered_cell.h written as a
// recording (drivers/player/recorder.h) of `frames` frame sets, with the
// true coordinates per frame, and a cell file whose cameras play it.
#pragma once

#include <algorithm>
#include <cstring>
#include <fstream>
#include <functional>
#include <string>
#include <vector>

#include "core/geometry/rotation.h"
#include "drivers/frame_pool.h"
#include "drivers/player/recorder.h"
#include "tests/support/rendered_cell.h"

namespace sepadj::testing {

struct CellRecording {
  std::string directory;
  // truth[k][t]: target t (cell order) at frame set k (sequence k).
  std::vector<std::vector<Eigen::Vector3d>> truth;
};

struct RecordingOptions {
  double rate_hz = 30;
  // A pause in the recording: from frame set gap_after + 1 on, the
  // timestamps are gap_s later.
  int gap_after = -1;
  double gap_s = 0;
  // missing(j, k) true leaves camera j's frame of set k out (a camera that
  // stopped delivering).
  std::function<bool(int, int)> missing;
  // Rendering is the slow part of the set-up (the more so under ASan): the
  // part's positions 0 .. distinct - 1 are rendered once each and the
  // recording moves back and forth over them (0, 1, .., d-1, d-2, .., 0, 1,
  // ..), so the part never jumps between frame sets; the truth follows.
  int distinct = 10;
};

// Writes `frames` frame sets into `directory` (created); frame set k has
// sequence k. Aborts on error (test set-up).
inline CellRecording WriteCellRecording(const Cell& cell, int frames, const std::string& directory,
                                        const RecordingOptions& o = {}) {
  CellRecording rec;
  rec.directory = directory;
  auto recorder = drivers::Recorder::Create(directory, {});
  if (!recorder.ok()) {
    std::fprintf(stderr, "recorder: %s\n", recorder.error().message.c_str());
    std::abort();
  }
  const Camera& first = cell.cameras.front();
  auto pool = drivers::FramePool::Create(2, static_cast<size_t>(first.width) * first.height);
  if (!pool.ok()) std::abort();
  for (const Camera& c : cell.cameras) {
    drivers::StreamDescription d;
    d.camera_id = c.id;
    d.width = c.width;
    d.height = c.height;
    d.frame_rate_hz = o.rate_hz;
    if (!(*recorder)->AddCamera(c.id, "render:" + c.id, d).ok()) std::abort();
  }
  std::vector<FrameSetImages> rendered;
  const int distinct = std::max(1, std::min(o.distinct, frames));
  for (int k = 0; k < distinct; ++k) rendered.push_back(RenderCell(cell, k, 1000 + k));
  for (int k = 0; k < frames; ++k) {
    const int period = std::max(1, 2 * (distinct - 1));
    const int phase = k % period;
    const FrameSetImages& set = rendered[phase < distinct ? phase : period - phase];
    rec.truth.push_back(set.truth);
    for (size_t j = 0; j < cell.cameras.size(); ++j) {
      if (o.missing && o.missing(static_cast<int>(j), k)) continue;
      drivers::Frame f = (*pool)->Acquire();
      const RenderedFrame& r = set.frames[j];
      std::memcpy(f.mutable_data(), r.mono8.data(), r.mono8.size());
      f.camera_id = cell.cameras[j].id;
      f.sequence = static_cast<uint64_t>(k);
      f.timestamp_ns =
          1'000'000'000 + static_cast<int64_t>(k * 1e9 / o.rate_hz) +
          (o.gap_after >= 0 && k > o.gap_after ? static_cast<int64_t>(o.gap_s * 1e9) : 0);
      f.width = r.width;
      f.height = r.height;
      f.stride_bytes = r.width;
      f.pixel_format = drivers::PixelFormat::kMono8;
      f.significant_bits = 8;
      if (Status s = (*recorder)->Write(static_cast<int>(j), f); !s.ok()) {
        std::fprintf(stderr, "recorder: %s\n", s.message().c_str());
        std::abort();
      }
    }
  }
  std::vector<drivers::SourceStats> stats(cell.cameras.size());
  if (!(*recorder)->Finish(stats).ok()) std::abort();
  return rec;
}

// The cell file: cameras playing `recording` (`pace`: max or recorded),
// at the start poses `cameras` (the truth unless given), the control
// targets with sigma `control_sigma` (0: fixed), `extra` appended verbatim
// (solver, outputs, ...).
inline std::string CellYaml(const Cell& cell, const std::string& recording, const std::string& pace,
                            double control_sigma, const std::vector<Camera>* cameras = nullptr,
                            const std::string& extra = "") {
  const std::vector<Camera>& cams = cameras ? *cameras : cell.cameras;
  std::string y = "system_id: test-cell\ncameras:\n";
  char line[512];
  for (const Camera& c : cams) {
    const Eigen::Vector3d rv = VectorFromRotation(c.cam_from_world.rotation);
    const Eigen::Vector3d& t = c.cam_from_world.translation;
    std::snprintf(line, sizeof line,
                  "  - id: %s\n    driver: player\n    settings: {recording: %s, pace: %s}\n"
                  "    calibration:\n      model: opencv\n      width: %d\n      height: %d\n"
                  "      intrinsics: {fx: %.17g, fy: %.17g, cx: %.17g, cy: %.17g, k1: %.17g}\n"
                  "    pose: {rotation_vector: [%.17g, %.17g, %.17g], translation: [%.17g, %.17g, "
                  "%.17g]}\n",
                  c.id.c_str(), recording.c_str(), pace.c_str(), c.width, c.height,
                  c.intrinsics[opencv_index::kFx], c.intrinsics[opencv_index::kFy],
                  c.intrinsics[opencv_index::kCx], c.intrinsics[opencv_index::kCy],
                  c.intrinsics[opencv_index::kK1], rv[0], rv[1], rv[2], t[0], t[1], t[2]);
    y += line;
  }
  y += "control:\n  points:\n";
  for (const CellTarget& t : cell.targets) {
    if (!t.control) continue;
    std::snprintf(line, sizeof line, "    - {id: %lld, xyz: [%.17g, %.17g, %.17g]",
                  static_cast<long long>(t.id), t.xyz[0], t.xyz[1], t.xyz[2]);
    y += line;
    if (control_sigma > 0) {
      std::snprintf(line, sizeof line, ", sigma: [%g, %g, %g]", control_sigma, control_sigma,
                    control_sigma);
      y += line;
    }
    y += "}\n";
  }
  return y + extra;
}

}  // namespace sepadj::testing
