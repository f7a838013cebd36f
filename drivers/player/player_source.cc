#include "drivers/player/player_source.h"

#include <algorithm>
#include <charconv>
#include <cstdio>
#include <thread>

#include "drivers/address_options.h"

namespace sepadj::drivers {

Status PlayerOptions::Validate() const {
  if (directory.empty()) return Error{"player: no recording folder given"};
  if (!(speed > 0)) return Error{"player: speed must be > 0"};
  if (!(start_offset_s >= 0)) return Error{"player: start_s must be >= 0"};
  if (buffer_count < 2 || buffer_count > FramePool::kMaxBuffers) {
    return Error{"player: buffer_count must be 2..64"};
  }
  return Status::Ok();
}

Result<PlayerOptions> ParsePlayerAddress(const std::string& address) {
  PlayerOptions o;
  const std::size_t q = address.find('?');
  o.directory = address.substr(0, q);
  if (q != std::string::npos) {
    const std::string where = "player:" + address + ": ";
    Status parsed = ForEachAddressOption(
        std::string_view(address).substr(q + 1),
        [&](const std::string& key, const std::string& value) -> Status {
          if (key == "camera") {
            o.camera = value;
          } else if (key == "pace") {
            if (value == "recorded") {
              o.pace = PlayerOptions::Pace::kRecorded;
            } else if (value == "fast") {
              o.pace = PlayerOptions::Pace::kFast;
            } else {
              return Error{where + "pace \"" + value + "\": expected recorded or fast"};
            }
          } else if (key == "loop") {
            o.loop = value != "0";
          } else if (key == "speed") {
            if (!ParseAddressNumber(value, &o.speed)) {
              return Error{where + "speed \"" + value + "\" is not a number"};
            }
          } else if (key == "start_s") {
            if (!ParseAddressNumber(value, &o.start_offset_s)) {
              return Error{where + "start_s \"" + value + "\" is not a number"};
            }
          } else {
            return Error{where + "unknown option \"" + key +
                         "\" (known: camera, pace, speed, loop, start_s)"};
          }
          return Status::Ok();
        });
    if (!parsed.ok()) return Error{parsed.message()};
  }
  if (Status s = o.Validate(); !s.ok()) return Error{s.message()};
  return o;
}

Result<std::unique_ptr<FrameSource>> CreatePlayerSource(const std::string& address) {
  Result<PlayerOptions> o = ParsePlayerAddress(address);
  if (!o.ok()) return o.error();
  return std::unique_ptr<FrameSource>(new PlayerSource(std::move(*o)));
}

PlayerSource::PlayerSource(PlayerOptions options)
    : FrameSource("player:" + options.directory), options_(std::move(options)) {}

PlayerSource::~PlayerSource() { Close(); }

Status PlayerSource::OpenImpl() {
  if (Status s = options_.Validate(); !s.ok()) return s;
  Result<Manifest> m = ReadManifest(options_.directory);
  if (!m.ok()) return Status(m.error());
  manifest_ = std::move(*m);
  indexes_.clear();
  order_.clear();
  warnings_.clear();
  bool camera_found = options_.camera.empty();
  std::size_t max_bytes = 0;
  for (const RecordedCamera& c : manifest_.cameras) {
    camera_found = camera_found || c.id == options_.camera;
  }
  if (!camera_found) {
    std::string ids;
    for (const RecordedCamera& c : manifest_.cameras) ids += (ids.empty() ? "" : ", ") + c.id;
    return Error{options_.directory + "/manifest.json: no camera \"" + options_.camera +
                 "\" (cameras: " + ids + ")"};
  }
  indexes_.resize(manifest_.cameras.size());
  for (std::size_t i = 0; i < manifest_.cameras.size(); ++i) {
    const RecordedCamera& c = manifest_.cameras[i];
    if (!options_.camera.empty() && c.id != options_.camera) continue;
    Result<CameraIndex> index = ReadCameraIndex(options_.directory, c);
    if (!index.ok()) return Status(index.error());
    indexes_[i] = std::move(*index);
    for (std::string& w : indexes_[i].warnings) warnings_.push_back(std::move(w));
    max_bytes = std::max(
        max_bytes, static_cast<std::size_t>(c.width) * c.height * BytesPerPixel(c.pixel_format));
    if (description_.camera_id.empty()) {
      description_ = {
          c.id, c.width, c.height, c.pixel_format, c.significant_bits, c.nominal_rate_hz};
    }
  }
  for (std::size_t i = 0; i < indexes_.size(); ++i) {
    for (const IndexEntry& e : indexes_[i].entries) order_.push_back({static_cast<int>(i), &e});
  }
  if (order_.empty()) {
    return Error{options_.directory + ": the recording has no readable frames" +
                 (warnings_.empty() ? std::string() : " (" + warnings_.front() + ")")};
  }
  std::stable_sort(order_.begin(), order_.end(), [](const Entry& a, const Entry& b) {
    return a.index->timestamp_ns < b.index->timestamp_ns;
  });
  first_timestamp_ns_ = order_.front().index->timestamp_ns;
  const int64_t offset_ns = static_cast<int64_t>(options_.start_offset_s * 1e9);
  first_ = 0;
  while (first_ < order_.size() &&
         order_[first_].index->timestamp_ns < first_timestamp_ns_ + offset_ns) {
    ++first_;
  }
  if (first_ == order_.size()) {
    return Error{options_.directory + ": start offset " + std::to_string(options_.start_offset_s) +
                 " s is past the end of the recording"};
  }
  const int64_t span = order_.back().index->timestamp_ns - order_[first_].index->timestamp_ns;
  const std::size_t n = order_.size() - first_;
  pass_span_ns_ = span + (n > 1 ? span / static_cast<int64_t>(n - 1) : 1);
  Result<std::unique_ptr<FramePool>> pool = FramePool::Create(options_.buffer_count, max_bytes);
  if (!pool.ok()) return Status(pool.error());
  pool_ = std::move(*pool);
  path_.assign(options_.directory.size() + 512, '\0');
  return Status::Ok();
}

Result<ConfigReport> PlayerSource::ConfigureImpl(const CameraSettings& s) {
  // A recording is what it is: refuse anything that asks to change it.
  std::string refused;
  if (s.pixel_format) refused += " pixel_format";
  if (s.roi_x || s.roi_y || s.roi_width || s.roi_height) refused += " roi";
  if (s.exposure_us) refused += " exposure_us";
  if (s.gain_db) refused += " gain_db";
  if (s.frame_rate_hz) refused += " frame_rate_hz (use pace and speed)";
  if (s.trigger != TriggerMode::kFreeRun) refused += " trigger";
  if (!refused.empty()) {
    return Error{spec() + ": a recording cannot change:" + refused};
  }
  ConfigReport report;
  if (s.buffer_count != options_.buffer_count) {
    Result<std::unique_ptr<FramePool>> pool =
        FramePool::Create(s.buffer_count, pool_->buffer_bytes());
    if (!pool.ok()) return pool.error();
    pool_ = std::move(*pool);
    options_.buffer_count = s.buffer_count;
  }
  return report;
}

Status PlayerSource::StartImpl() {
  cursor_ = first_;
  loop_shift_ns_ = 0;
  play_start_host_ns_ = HostNowNs();
  return Status::Ok();
}

void PlayerSource::StopImpl() noexcept {}

void PlayerSource::CloseImpl() noexcept {
  order_.clear();
  indexes_.clear();
  pool_.reset();
}

FrameResult PlayerSource::NextImpl(Deadline deadline) noexcept {
  if (cursor_ == order_.size()) {
    if (!options_.loop) {
      return FrameResult(SourceErrorKind::kEndOfStream, spec() + ": end of the recording");
    }
    cursor_ = first_;
    loop_shift_ns_ += pass_span_ns_;
  }
  const Entry& e = order_[cursor_];
  const RecordedCamera& cam = manifest_.cameras[static_cast<std::size_t>(e.camera)];
  if (options_.pace == PlayerOptions::Pace::kRecorded) {
    const double since_first = static_cast<double>(e.index->timestamp_ns + loop_shift_ns_ -
                                                   order_[first_].index->timestamp_ns);
    const int64_t due_ns = play_start_host_ns_ + static_cast<int64_t>(since_first / options_.speed);
    if (due_ns > ToHostNs(deadline)) {
      std::this_thread::sleep_until(deadline);
      return FrameResult(SourceErrorKind::kTimeout);
    }
    std::this_thread::sleep_until(Deadline(std::chrono::nanoseconds(due_ns)));
  }
  Frame frame = pool_->Acquire();
  if (!frame.valid()) {
    return FrameResult(SourceErrorKind::kWrongState,
                       spec() + ": all " + std::to_string(pool_->count()) +
                           " frame buffers are held by the consumer; release frames");
  }
  ++cursor_;
  std::snprintf(path_.data(), path_.size(), "%s/%s/%s", options_.directory.c_str(), cam.id.c_str(),
                e.index->file.c_str());
  const PgmExpectation expected{cam.width, cam.height, cam.pixel_format, cam.significant_bits,
                                options_.verify_checksums ? &e.index->crc32 : nullptr};
  const std::size_t bytes =
      static_cast<std::size_t>(cam.width) * cam.height * BytesPerPixel(cam.pixel_format);
  if (Status s = ReadPgmInto(path_.data(), expected, {frame.mutable_data(), bytes}); !s.ok()) {
    ++stats_.frames_lost;
    return FrameResult(SourceErrorKind::kCorruptFrame,
                       s.message() + " (camera " + cam.id + ", frame " +
                           std::to_string(e.index->frame) + ", sequence " +
                           std::to_string(e.index->sequence) + ")");
  }
  frame.camera_id = cam.id;
  frame.sequence = e.index->sequence;
  frame.timestamp_ns = e.index->timestamp_ns + loop_shift_ns_;
  frame.width = cam.width;
  frame.height = cam.height;
  frame.stride_bytes = cam.width * BytesPerPixel(cam.pixel_format);
  frame.pixel_format = cam.pixel_format;
  frame.significant_bits = cam.significant_bits;
  frame.flags = e.index->flags;
  return frame;
}

}  // namespace sepadj::drivers
