#include "drivers/player/recording_info.h"

#include <algorithm>

namespace sepadj::drivers {

bool RecordingSummary::damaged() const {
  for (const CameraSummary& c : cameras) {
    if (!c.damaged.empty()) return true;
  }
  return !warnings.empty();
}

nlohmann::json RecordingSummary::ToJson() const {
  nlohmann::json cams = nlohmann::json::array();
  for (const CameraSummary& c : cameras) {
    nlohmann::json j = {{"id", c.camera.id},
                        {"source", c.camera.source},
                        {"width", c.camera.width},
                        {"height", c.camera.height},
                        {"pixel_format", std::string(PixelFormatName(c.camera.pixel_format))},
                        {"significant_bits", c.camera.significant_bits},
                        {"frames", c.frames},
                        {"first_timestamp_ns", c.first_timestamp_ns},
                        {"last_timestamp_ns", c.last_timestamp_ns},
                        {"span_s", c.span_s},
                        {"rate_hz", c.rate_hz},
                        {"incomplete", c.incomplete},
                        {"lost", c.lost},
                        {"sequence_gaps", c.sequence_gaps},
                        {"device_losses", c.camera.stats.device_losses},
                        {"reconnections", c.camera.stats.reconnections}};
    j["damaged"] = c.damaged;
    j["verified"] = c.verified;
    cams.push_back(std::move(j));
  }
  return {
      {"directory", directory}, {"finished", finished}, {"cameras", cams}, {"warnings", warnings}};
}

Result<RecordingSummary> SummarizeRecording(const std::string& directory, bool verify) {
  Result<Manifest> m = ReadManifest(directory);
  if (!m.ok()) return m.error();
  RecordingSummary summary;
  summary.directory = directory;
  summary.finished = m->finished;
  for (const RecordedCamera& cam : m->cameras) {
    Result<CameraIndex> index = ReadCameraIndex(directory, cam);
    if (!index.ok()) return index.error();
    CameraSummary c;
    c.camera = cam;
    c.frames = index->entries.size();
    for (std::string& w : index->warnings) summary.warnings.push_back(std::move(w));
    uint64_t flagged = 0;
    for (std::size_t i = 0; i < index->entries.size(); ++i) {
      const IndexEntry& e = index->entries[i];
      flagged += (e.flags & kFrameIncomplete) != 0;
      // A sequence that goes back is a camera restarted after a loss.
      if (i > 0 && e.sequence > index->entries[i - 1].sequence + 1) {
        c.sequence_gaps += e.sequence - index->entries[i - 1].sequence - 1;
      }
    }
    if (!index->entries.empty()) {
      c.first_timestamp_ns = index->entries.front().timestamp_ns;
      c.last_timestamp_ns = index->entries.back().timestamp_ns;
      c.span_s = static_cast<double>(c.last_timestamp_ns - c.first_timestamp_ns) * 1e-9;
      if (c.frames > 1 && c.span_s > 0) c.rate_hz = static_cast<double>(c.frames - 1) / c.span_s;
    }
    // Frames the source dropped as incomplete are not in the index.
    c.incomplete = std::max<uint64_t>(flagged, cam.stats.frames_incomplete);
    c.lost = cam.stats.frames_lost;
    if (verify) {
      std::vector<std::byte> pixels(static_cast<std::size_t>(cam.width) * cam.height *
                                    BytesPerPixel(cam.pixel_format));
      for (const IndexEntry& e : index->entries) {
        const std::string path = directory + "/" + cam.id + "/" + e.file;
        const PgmExpectation expected{cam.width, cam.height, cam.pixel_format, cam.significant_bits,
                                      &e.crc32};
        Status s = ReadPgmInto(path.c_str(), expected, pixels);
        if (s.ok()) {
          ++c.verified;
        } else {
          c.damaged.push_back(s.message() + " (frame " + std::to_string(e.frame) + ", sequence " +
                              std::to_string(e.sequence) + ")");
        }
      }
    }
    summary.cameras.push_back(std::move(c));
  }
  return summary;
}

}  // namespace sepadj::drivers
