#include "drivers/libcamera/libcamera_source.h"

#include <libcamera/libcamera.h>
#include <sys/mman.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <condition_variable>
#include <map>
#include <mutex>
#include <thread>
#include <vector>

namespace sepadj::drivers {
namespace {

namespace lc = libcamera;

// libcamera allows one CameraManager per process; it is started on first
// use and lives until exit.
lc::CameraManager* Manager(std::string* error) {
  static std::mutex mutex;
  static std::unique_ptr<lc::CameraManager> manager;
  static int status = 1;
  std::lock_guard lock(mutex);
  if (status == 1) {
    manager = std::make_unique<lc::CameraManager>();
    status = manager->start();
  }
  if (status != 0) {
    *error = "libcamera: the camera manager did not start (" + std::to_string(status) + ")";
    return nullptr;
  }
  return manager.get();
}

class LibcameraSource final : public FrameSource, private BufferOwner {
 public:
  explicit LibcameraSource(std::string address)
      : FrameSource("libcamera:" + address), address_(std::move(address)) {}
  ~LibcameraSource() override { Close(); }

 protected:
  Status OpenImpl() override {
    Status s = Find();
    if (!s.ok()) return s;
    return Status::Ok();
  }

  Result<ConfigReport> ConfigureImpl(const CameraSettings& s) override {
    if (s.packet_size_bytes || s.packet_delay_ns || s.socket_buffer_bytes != 0) {
      return Error{spec() + ": packet and socket settings are for GigE Vision cameras"};
    }
    if (s.trigger != TriggerMode::kFreeRun) {
      return Error{spec() + ": only free-running capture is supported through libcamera"};
    }
    if (s.roi_x.value_or(0) != 0 || s.roi_y.value_or(0) != 0) {
      return Error{spec() + ": roi_x/roi_y refused: libcamera sets the size only"};
    }
    const lc::ControlInfoMap& controls = camera_->controls();
    if (s.exposure_us && !controls.count(&lc::controls::ExposureTime)) {
      return Error{spec() + ": exposure_us refused: the camera has no ExposureTime control"};
    }
    if (s.gain_db && !controls.count(&lc::controls::AnalogueGain)) {
      return Error{spec() + ": gain_db refused: the camera has no AnalogueGain control"};
    }
    if (s.frame_rate_hz && !controls.count(&lc::controls::FrameDurationLimits)) {
      return Error{spec() + ": frame_rate_hz refused: the camera has no FrameDurationLimits"};
    }
    std::unique_ptr<lc::CameraConfiguration> config =
        camera_->generateConfiguration({lc::StreamRole::Raw});
    if (!config || config->empty()) {
      return Error{spec() + ": the camera offers no stream configuration"};
    }
    lc::StreamConfiguration& stream = config->at(0);
    const bool sixteen = s.pixel_format == CameraSettings::Format::kMono16 ||
                         s.pixel_format == CameraSettings::Format::kMono12;
    // Preference order: true grey, then the luminance plane of YUV.
    std::vector<lc::PixelFormat> wanted =
        sixteen
            ? std::vector<lc::PixelFormat>{lc::formats::R12, lc::formats::R10}
            : std::vector<lc::PixelFormat>{lc::formats::R8, lc::formats::NV12, lc::formats::YUV420};
    const std::vector<lc::PixelFormat> offered = stream.formats().pixelformats();
    auto chosen = std::find_first_of(wanted.begin(), wanted.end(), offered.begin(), offered.end());
    if (chosen == wanted.end()) {
      std::string list;
      for (const lc::PixelFormat& f : offered) list += (list.empty() ? "" : ", ") + f.toString();
      return Error{spec() + ": no " + (sixteen ? "16-bit grey" : "grey or YUV") +
                   " format; the camera offers: " + (list.empty() ? "none" : list)};
    }
    stream.pixelFormat = *chosen;
    if (s.roi_width) stream.size.width = static_cast<unsigned>(*s.roi_width);
    if (s.roi_height) stream.size.height = static_cast<unsigned>(*s.roi_height);
    stream.bufferCount = static_cast<unsigned>(s.buffer_count);
    ConfigReport report;
    const lc::Size asked = stream.size;
    switch (config->validate()) {
      case lc::CameraConfiguration::Invalid:
        return Error{spec() + ": the camera refuses " + asked.toString() + " " +
                     chosen->toString()};
      case lc::CameraConfiguration::Adjusted:
        if (stream.size != asked) {
          report.adjusted.push_back("size " + asked.toString() + " -> " + stream.size.toString());
        }
        if (stream.pixelFormat != *chosen) {
          return Error{spec() + ": the camera replaced " + chosen->toString() + " by " +
                       stream.pixelFormat.toString()};
        }
        if (stream.bufferCount != static_cast<unsigned>(s.buffer_count)) {
          report.adjusted.push_back("buffer_count " + std::to_string(s.buffer_count) + " -> " +
                                    std::to_string(stream.bufferCount));
        }
        break;
      case lc::CameraConfiguration::Valid:
        break;
    }
    if (camera_->configure(config.get()) != 0) {
      return Error{spec() + ": the camera did not accept the configuration"};
    }
    start_controls_ = lc::ControlList(lc::controls::controls);
    if (s.exposure_us) {
      start_controls_.set(lc::controls::AeEnable, false);
      start_controls_.set(lc::controls::ExposureTime, static_cast<int32_t>(*s.exposure_us));
    }
    if (s.gain_db) {
      start_controls_.set(lc::controls::AnalogueGain,
                          static_cast<float>(std::pow(10.0, *s.gain_db / 20.0)));
    }
    if (s.frame_rate_hz) {
      const int64_t us = static_cast<int64_t>(1e6 / *s.frame_rate_hz);
      start_controls_.set(lc::controls::FrameDurationLimits, lc::Span<const int64_t, 2>({us, us}));
    }
    config_ = std::move(config);
    Describe();
    return report;
  }

  Status StartImpl() override {
    if (!config_) {
      CameraSettings defaults;
      Result<ConfigReport> r = ConfigureImpl(defaults);
      if (!r.ok()) return Status(r.error());
    }
    lc::Stream* stream = config_->at(0).stream();
    allocator_ = std::make_unique<lc::FrameBufferAllocator>(camera_);
    if (allocator_->allocate(stream) < 0) return Error{spec() + ": cannot allocate buffers"};
    for (const std::unique_ptr<lc::FrameBuffer>& buffer : allocator_->buffers(stream)) {
      const lc::FrameBuffer::Plane& plane = buffer->planes()[0];
      const std::size_t offset =
          plane.offset == lc::FrameBuffer::Plane::kInvalidOffset ? 0 : plane.offset;
      void* map = ::mmap(nullptr, plane.length + offset, PROT_READ, MAP_SHARED, plane.fd.get(), 0);
      if (map == MAP_FAILED) return Error{spec() + ": cannot map a frame buffer"};
      maps_.push_back({map, plane.length + offset});
      std::unique_ptr<lc::Request> request = camera_->createRequest(requests_.size());
      if (!request || request->addBuffer(stream, buffer.get()) != 0) {
        return Error{spec() + ": cannot create a capture request"};
      }
      planes_.push_back(static_cast<std::byte*>(map) + offset);
      requests_.push_back(std::move(request));
    }
    camera_->requestCompleted.connect(this, &LibcameraSource::OnCompleted);
    if (camera_->start(&start_controls_) != 0) return Error{spec() + ": cannot start the camera"};
    for (auto& r : requests_) camera_->queueRequest(r.get());
    return Status::Ok();
  }

  void StopImpl() noexcept override {
    if (camera_) {
      camera_->stop();
      camera_->requestCompleted.disconnect(this, &LibcameraSource::OnCompleted);
    }
    {
      std::lock_guard lock(mutex_);
      n_completed_ = 0;
    }
    requests_.clear();
    planes_.clear();
    for (auto& [map, length] : maps_) ::munmap(map, length);
    maps_.clear();
    allocator_.reset();
  }

  void CloseImpl() noexcept override {
    if (camera_) {
      camera_->disconnected.disconnect(this, &LibcameraSource::OnDisconnected);
      camera_->release();
    }
    camera_.reset();
    config_.reset();
  }

  FrameResult NextImpl(Deadline deadline) noexcept override {
    if (lost_) {
      StopImpl();
      CloseImpl();
      lost_ = false;
      ++stats_.device_losses;
      return FrameResult(SourceErrorKind::kDeviceLost,
                         spec() + ": camera disconnected; looking for it again");
    }
    if (!camera_) {
      // Reconnect: the same id, with the last configuration's size.
      while (HostClock::now() < deadline) {
        if (Find().ok() && StartImpl().ok()) {
          ++stats_.reconnections;
          break;
        }
        StopImpl();
        CloseImpl();
        std::this_thread::sleep_until(
            std::min(deadline, HostClock::now() + std::chrono::seconds(1)));
      }
      if (!camera_) return FrameResult(SourceErrorKind::kDeviceLost, spec() + ": still lost");
    }
    lc::Request* request = nullptr;
    {
      std::unique_lock lock(mutex_);
      if (!ready_.wait_until(lock, deadline, [&] { return n_completed_ > 0 || lost_; })) {
        return FrameResult(SourceErrorKind::kTimeout);
      }
      if (lost_) {
        lock.unlock();
        return NextImpl(deadline);
      }
      request = completed_[first_completed_];
      first_completed_ = (first_completed_ + 1) % completed_.size();
      --n_completed_;
    }
    const lc::StreamConfiguration& sc = config_->at(0);
    const lc::FrameBuffer* buffer = request->buffers().begin()->second;
    const lc::FrameMetadata& meta = buffer->metadata();
    Frame frame(this, request, 0, planes_[request->cookie()]);
    frame.camera_id = description_.camera_id;
    frame.sequence = meta.sequence;
    frame.timestamp_ns = static_cast<int64_t>(meta.timestamp);
    frame.width = static_cast<int>(sc.size.width);
    frame.height = static_cast<int>(sc.size.height);
    frame.stride_bytes = static_cast<int>(sc.stride);
    frame.pixel_format = description_.pixel_format;
    frame.significant_bits = description_.significant_bits;
    frame.flags = meta.status == lc::FrameMetadata::FrameSuccess ? 0 : kFrameIncomplete;
    if (frame.flags != 0) {
      ++stats_.frames_incomplete;
      frame.Release();
      return FrameResult(SourceErrorKind::kTimeout);
    }
    if (have_sequence_ && meta.sequence > last_sequence_ + 1) {
      stats_.frames_lost += meta.sequence - last_sequence_ - 1;
    }
    have_sequence_ = true;
    last_sequence_ = meta.sequence;
    return frame;
  }

 private:
  Status Find() {
    std::string error;
    lc::CameraManager* manager = Manager(&error);
    if (manager == nullptr) {
      return Error{"no camera matching '" + address_ + "'; cameras found: none (" + error + ")"};
    }
    std::shared_ptr<lc::Camera> camera;
    const bool by_model = address_.rfind("model=", 0) == 0;
    std::string found;
    for (const std::shared_ptr<lc::Camera>& c : manager->cameras()) {
      found += (found.empty() ? "" : ", ") + c->id();
      const auto model = c->properties().get(lc::properties::Model);
      if (!camera && (by_model ? model && *model == address_.substr(6) : c->id() == address_)) {
        camera = c;
      }
    }
    if (!camera) {
      return Error{"no camera matching '" + address_ +
                   "'; cameras found: " + (found.empty() ? "none" : found)};
    }
    if (camera->acquire() != 0) {
      return Error{spec() + ": camera " + camera->id() + " is in use by another process"};
    }
    camera_ = std::move(camera);
    camera_->disconnected.connect(this, &LibcameraSource::OnDisconnected);
    description_.camera_id = camera_->id();
    if (config_) {  // reconnecting: configure as before
      if (camera_->configure(config_.get()) != 0) return Error{spec() + ": reconfigure failed"};
    }
    return Status::Ok();
  }

  void Describe() {
    const lc::StreamConfiguration& sc = config_->at(0);
    description_.width = static_cast<int>(sc.size.width);
    description_.height = static_cast<int>(sc.size.height);
    // R10/R12: one little-endian 16-bit word per pixel, 10 or 12 bits used.
    const bool r12 = sc.pixelFormat == lc::formats::R12;
    const bool r10 = sc.pixelFormat == lc::formats::R10;
    description_.pixel_format = r12 || r10 ? PixelFormat::kMono16 : PixelFormat::kMono8;
    description_.significant_bits = r12 ? 12 : r10 ? 10 : 8;
  }

  void OnCompleted(lc::Request* request) {
    if (request->status() == lc::Request::RequestCancelled) return;
    {
      // At most one entry per request, and there are at most 64 requests.
      std::lock_guard lock(mutex_);
      completed_[(first_completed_ + n_completed_) % completed_.size()] = request;
      ++n_completed_;
    }
    ready_.notify_one();
  }

  void OnDisconnected() {
    {
      std::lock_guard lock(mutex_);
      lost_ = true;
    }
    ready_.notify_one();  // wakes a Next() waiting for a frame
  }

  void ReturnBuffer(void* handle, uint32_t) noexcept override {
    auto* request = static_cast<lc::Request*>(handle);
    if (!camera_ || requests_.empty()) return;  // stopped: the request is gone with its camera
    request->reuse(lc::Request::ReuseBuffers);
    camera_->queueRequest(request);
  }

  std::string address_;
  std::shared_ptr<lc::Camera> camera_;
  std::unique_ptr<lc::CameraConfiguration> config_;
  lc::ControlList start_controls_;
  std::unique_ptr<lc::FrameBufferAllocator> allocator_;
  std::vector<std::unique_ptr<lc::Request>> requests_;
  std::vector<std::byte*> planes_;
  std::vector<std::pair<void*, std::size_t>> maps_;
  std::mutex mutex_;
  std::condition_variable ready_;
  std::array<lc::Request*, 64> completed_{};  // ring, guarded by mutex_
  std::size_t first_completed_ = 0;
  std::size_t n_completed_ = 0;
  std::atomic<bool> lost_{false};
  bool have_sequence_ = false;
  uint64_t last_sequence_ = 0;
};

}  // namespace

Result<std::unique_ptr<FrameSource>> CreateLibcameraSource(const std::string& address) {
  if (address.empty()) return Error{"libcamera: no camera id or model=NAME given"};
  return std::unique_ptr<FrameSource>(new LibcameraSource(address));
}

}  // namespace sepadj::drivers
