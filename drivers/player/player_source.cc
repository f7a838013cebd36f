#include "drivers/player/player_source.h"

#include <algorithm>
#include <charconv>
#include <cstdio>
#include <cstdlib>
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
          } else if (key == "preload") {
            o.preload = value != "0";
          } else if (key == "start_s") {
            if (!ParseAddressNumber(value, &o.start_offset_s)) {
              return Error{where + "start_s \"" + value + "\" is not a number"};
            }
          } else {
            return Error{where + "unknown option \"" + key +
                         "\" (known: camera, pace, speed, loop, start_s, preload)"};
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
  if (options_.preload) return Preload();
  Result<std::unique_ptr<FramePool>> pool = FramePool::Create(options_.buffer_count, max_bytes);
  if (!pool.ok()) return Status(pool.error());
  pool_ = std::move(*pool);
  path_.assign(options_.directory.size() + 512, '\0');
  return Status::Ok();
}

void PlayerSource::FreeAligned::operator()(std::byte* p) const noexcept { std::free(p); }

const RecordedCamera& PlayerSource::CameraOf(const Entry& e) const {
  return manifest_.cameras[static_cast<std::size_t>(e.camera)];
}

std::size_t PlayerSource::FrameBytes(const Entry& e) const {
  const RecordedCamera& cam = CameraOf(e);
  return static_cast<std::size_t>(cam.width) * cam.height * BytesPerPixel(cam.pixel_format);
}

PgmExpectation PlayerSource::Expectation(const Entry& e) const {
  const RecordedCamera& cam = CameraOf(e);
  return {cam.width, cam.height, cam.pixel_format, cam.significant_bits,
          options_.verify_checksums ? &e.index->crc32 : nullptr};
}

std::string PlayerSource::DamagedFrame(const Status& read, const Entry& e) const {
  return read.message() + " (camera " + CameraOf(e).id + ", frame " +
         std::to_string(e.index->frame) + ", sequence " + std::to_string(e.index->sequence) + ")";
}

Status PlayerSource::Preload() {
  // Each frame at a 64-byte boundary, as the pool's buffers are.
  std::size_t total = 0;
  preloaded_offset_.assign(order_.size(), 0);
  for (std::size_t k = first_; k < order_.size(); ++k) {
    preloaded_offset_[k] = total;
    total += (FrameBytes(order_[k]) + 63) / 64 * 64;
  }
  auto mib = [](std::size_t bytes) {
    char text[32];
    if (bytes < (std::size_t{1} << 20)) {
      std::snprintf(text, sizeof text, "%zu bytes", bytes);
    } else {
      std::snprintf(text, sizeof text, "%.1f MiB", static_cast<double>(bytes) / (1 << 20));
    }
    return std::string(text);
  };
  if (total > options_.preload_limit_bytes) {
    return Error{options_.directory + ": preload: one pass is " + mib(total) +
                 ", more than the limit of " + mib(options_.preload_limit_bytes) +
                 "; play it from disk (without preload)"};
  }
  preloaded_.reset(
      static_cast<std::byte*>(std::aligned_alloc(64, std::max<std::size_t>(total, 64))));
  if (!preloaded_) {
    return Error{options_.directory + ": preload: cannot allocate " + mib(total)};
  }
  preload_errors_.assign(order_.size(), std::string());
  for (std::size_t k = first_; k < order_.size(); ++k) {
    const Entry& e = order_[k];
    const std::string path = options_.directory + "/" + CameraOf(e).id + "/" + e.index->file;
    if (Status s = ReadPgmInto(path.c_str(), Expectation(e),
                               {preloaded_.get() + preloaded_offset_[k], FrameBytes(e)});
        !s.ok()) {
      preload_errors_[k] = DamagedFrame(s, e);
      warnings_.push_back(preload_errors_[k]);
    }
  }
  return Status::Ok();
}

void PlayerSource::ReturnBuffer(void*, uint32_t) noexcept {
  lent_.fetch_sub(1, std::memory_order_release);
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
  if (s.buffer_count != options_.buffer_count && pool_) {
    Result<std::unique_ptr<FramePool>> pool =
        FramePool::Create(s.buffer_count, pool_->buffer_bytes());
    if (!pool.ok()) return pool.error();
    pool_ = std::move(*pool);
  }
  options_.buffer_count = s.buffer_count;  // preload: how many frames may be lent at once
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
  preloaded_.reset();
  preloaded_offset_.clear();
  preload_errors_.clear();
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
  Frame frame;
  if (preloaded_) {
    // Lent from memory: as many at once as the pool would hold.
    if (lent_.load(std::memory_order_acquire) < options_.buffer_count) {
      lent_.fetch_add(1, std::memory_order_acq_rel);
      frame = Frame(this, nullptr, static_cast<uint32_t>(cursor_),
                    preloaded_.get() + preloaded_offset_[cursor_]);
    }
  } else {
    frame = pool_->Acquire();
  }
  if (!frame.valid()) {
    return FrameResult(SourceErrorKind::kWrongState,
                       spec() + ": all " + std::to_string(options_.buffer_count) +
                           " frame buffers are held by the consumer; release frames");
  }
  const std::size_t played = cursor_++;
  if (preloaded_ && !preload_errors_[played].empty()) {
    ++stats_.frames_lost;
    return FrameResult(SourceErrorKind::kCorruptFrame, preload_errors_[played]);
  }
  if (!preloaded_) {
    std::snprintf(path_.data(), path_.size(), "%s/%s/%s", options_.directory.c_str(),
                  cam.id.c_str(), e.index->file.c_str());
    if (Status s = ReadPgmInto(path_.data(), Expectation(e), {frame.mutable_data(), FrameBytes(e)});
        !s.ok()) {
      ++stats_.frames_lost;
      return FrameResult(SourceErrorKind::kCorruptFrame, DamagedFrame(s, e));
    }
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
