#include "drivers/aravis/aravis_source.h"

#include <arpa/inet.h>
#include <arv.h>
#include <ifaddrs.h>
#include <netinet/in.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <thread>
#include <vector>

namespace sepadj::drivers {
namespace {

enum class AddressKind { kIpv4, kFake, kName };

struct ParsedAddress {
  AddressKind kind;
  std::string value;  // address, fake serial, or name
};

ParsedAddress ParseAddress(const std::string& address) {
  in_addr ignored{};
  if (inet_pton(AF_INET, address.c_str(), &ignored) == 1) return {AddressKind::kIpv4, address};
  if (address == "fake") return {AddressKind::kFake, "GV01"};
  if (address.rfind("fake:", 0) == 0) return {AddressKind::kFake, address.substr(5)};
  return {AddressKind::kName, address};
}

// Takes the GError (may be null) and returns its message.
std::string Take(GError* error) {
  if (error == nullptr) return "unknown Aravis error";
  std::string message = error->message;
  g_error_free(error);
  return message;
}

// The local IPv4 address whose subnet holds `device` (loopback for 127/8).
Result<std::string> InterfaceFor(const std::string& device) {
  in_addr dev{};
  inet_pton(AF_INET, device.c_str(), &dev);
  if ((ntohl(dev.s_addr) >> 24) == 127) return std::string("127.0.0.1");
  ifaddrs* list = nullptr;
  if (getifaddrs(&list) != 0) return Error{"cannot list the network interfaces"};
  std::string found;
  for (ifaddrs* i = list; i != nullptr; i = i->ifa_next) {
    if (i->ifa_addr == nullptr || i->ifa_netmask == nullptr || i->ifa_addr->sa_family != AF_INET) {
      continue;
    }
    const auto* a = reinterpret_cast<const sockaddr_in*>(i->ifa_addr);
    const auto* m = reinterpret_cast<const sockaddr_in*>(i->ifa_netmask);
    if ((a->sin_addr.s_addr & m->sin_addr.s_addr) == (dev.s_addr & m->sin_addr.s_addr)) {
      char text[INET_ADDRSTRLEN];
      inet_ntop(AF_INET, &a->sin_addr, text, sizeof text);
      found = text;
      break;
    }
  }
  freeifaddrs(list);
  if (found.empty()) {
    return Error{"no local network interface is on the subnet of " + device +
                 "; check the camera's IP configuration"};
  }
  return found;
}

ArvPixelFormat ToArv(CameraSettings::Format f) {
  switch (f) {
    case CameraSettings::Format::kMono8:
      return ARV_PIXEL_FORMAT_MONO_8;
    case CameraSettings::Format::kMono12:
      return ARV_PIXEL_FORMAT_MONO_12;
    case CameraSettings::Format::kMono16:
      return ARV_PIXEL_FORMAT_MONO_16;
  }
  return ARV_PIXEL_FORMAT_MONO_8;
}

// Frame format of an Aravis pixel format, or false if not a mono format we
// deliver.
bool FromArv(ArvPixelFormat f, PixelFormat* format, int* bits) {
  if (f == ARV_PIXEL_FORMAT_MONO_8) {
    *format = PixelFormat::kMono8;
    *bits = 8;
    return true;
  }
  if (f == ARV_PIXEL_FORMAT_MONO_10) {
    *format = PixelFormat::kMono16;
    *bits = 10;
    return true;
  }
  if (f == ARV_PIXEL_FORMAT_MONO_12) {
    *format = PixelFormat::kMono16;
    *bits = 12;
    return true;
  }
  if (f == ARV_PIXEL_FORMAT_MONO_16) {
    *format = PixelFormat::kMono16;
    *bits = 16;
    return true;
  }
  return false;
}

}  // namespace

struct AravisSource::Impl {
  AravisOptions options;
  ParsedAddress address;
  ArvCamera* camera = nullptr;
  ArvDevice* device = nullptr;  // borrowed from camera
  ArvStream* stream = nullptr;
  gulong control_lost_handler = 0;
  std::atomic<bool> control_lost{false};
  uint32_t generation = 1;  // of the stream; a Frame's slot
  std::string camera_id;

  CameraSettings settings;  // last applied, re-applied on reconnection
  bool configured = false;
  std::size_t payload = 0;

  // Loss and reconnection.
  bool connected = false;
  int64_t next_attempt_ns = 0;
  int backoff_ms = 0;
  std::string last_connect_error;

  // Frame ids and clock mapping.
  bool have_last_id = false;
  uint64_t last_id = 0;
  uint64_t incomplete_since_last = 0;  // incomplete buffers since the last complete one
  std::array<int64_t, 64> offsets{};
  std::size_t n_offsets = 0;
  std::size_t next_offset = 0;

  static void OnControlLost(ArvDevice*, gpointer self) {
    static_cast<Impl*>(self)->control_lost.store(true);
  }

  Status Connect() {
    GError* error = nullptr;
    if (address.kind == AddressKind::kIpv4) {
      Result<std::string> iface = InterfaceFor(address.value);
      if (!iface.ok()) return Status(iface.error());
      GInetAddress* iface_address = g_inet_address_new_from_string(iface->c_str());
      GInetAddress* device_address = g_inet_address_new_from_string(address.value.c_str());
      ArvDevice* d = arv_gv_device_new(iface_address, device_address, &error);
      g_object_unref(iface_address);
      g_object_unref(device_address);
      if (d == nullptr) {
        return Error{"aravis:" + options.address + ": no GigE Vision camera answers at " +
                     address.value + " (" + Take(error) + ")"};
      }
      camera = arv_camera_new_with_device(d, &error);
      g_object_unref(d);
    } else if (address.kind == AddressKind::kFake) {
      ArvDevice* d = arv_fake_device_new(address.value.c_str(), &error);
      if (d == nullptr) {
        return Error{"aravis:" + options.address + ": cannot create the fake camera (" +
                     Take(error) + ")"};
      }
      camera = arv_camera_new_with_device(d, &error);
      g_object_unref(d);
    } else {
      camera = arv_camera_new(address.value.c_str(), &error);
    }
    if (camera == nullptr) {
      return Error{"aravis:" + options.address + ": no camera with serial number, user id or " +
                   "address \"" + address.value + "\" (" + Take(error) + ")"};
    }
    device = arv_camera_get_device(camera);
    control_lost = false;
    control_lost_handler =
        g_signal_connect(device, "control-lost", G_CALLBACK(&Impl::OnControlLost), this);
    if (arv_camera_is_gv_device(camera) && !options.packet_socket) {
      arv_camera_gv_set_stream_options(camera, ARV_GV_STREAM_OPTION_PACKET_SOCKET_DISABLED);
    }
    const char* serial = arv_camera_get_device_serial_number(camera, nullptr);
    camera_id = serial != nullptr && *serial != '\0' ? serial : address.value;
    have_last_id = false;
    incomplete_since_last = 0;
    n_offsets = next_offset = 0;
    connected = true;
    return Status::Ok();
  }

  void DestroyStream() noexcept {
    if (stream == nullptr) return;
    GError* error = nullptr;
    arv_camera_stop_acquisition(camera, &error);
    if (error != nullptr) g_error_free(error);
    // Buffers still lent out as Frames belong to this generation; they are
    // freed when released (ReturnBuffer), the queued ones with the stream.
    g_object_unref(stream);
    stream = nullptr;
    ++generation;
  }

  void Disconnect() noexcept {
    DestroyStream();
    if (camera != nullptr) {
      if (control_lost_handler != 0) g_signal_handler_disconnect(device, control_lost_handler);
      control_lost_handler = 0;
      g_object_unref(camera);
    }
    camera = nullptr;
    device = nullptr;
    connected = false;
  }

  Status CreateStream() {
    GError* error = nullptr;
    payload = arv_camera_get_payload(camera, &error);
    if (error != nullptr) return Error{"aravis:" + options.address + ": payload: " + Take(error)};
    stream = arv_camera_create_stream(camera, nullptr, nullptr, &error);
    if (stream == nullptr) {
      return Error{"aravis:" + options.address + ": cannot create the stream (" + Take(error) +
                   ")"};
    }
    if (ARV_IS_GV_STREAM(stream)) {
      const CameraSettings& s = settings;
      g_object_set(
          stream, "packet-resend",
          s.packet_resend ? ARV_GV_STREAM_PACKET_RESEND_ALWAYS : ARV_GV_STREAM_PACKET_RESEND_NEVER,
          nullptr);
      if (s.socket_buffer_bytes == 0) {
        g_object_set(stream, "socket-buffer", ARV_GV_STREAM_SOCKET_BUFFER_AUTO, nullptr);
      } else {
        g_object_set(stream, "socket-buffer", ARV_GV_STREAM_SOCKET_BUFFER_FIXED,
                     "socket-buffer-size", s.socket_buffer_bytes, nullptr);
      }
    }
    for (int i = 0; i < settings.buffer_count; ++i) {
      arv_stream_push_buffer(stream, arv_buffer_new_allocate(payload));
    }
    arv_camera_start_acquisition(camera, &error);
    if (error != nullptr) {
      g_object_unref(stream);
      stream = nullptr;
      return Error{"aravis:" + options.address + ": cannot start the acquisition (" + Take(error) +
                   ")"};
    }
    return Status::Ok();
  }

  // Validates everything, then applies; nothing is changed on refusal.
  Result<ConfigReport> Apply(const CameraSettings& s, StreamDescription* description) {
    const std::string where = "aravis:" + options.address + ": ";
    ConfigReport report;
    GError* error = nullptr;
    auto failed = [&](const std::string& what) -> Error {
      return Error{where + what + ": " + Take(error)};
    };
    // --- validate
    if (s.pixel_format) {
      const ArvPixelFormat f = ToArv(*s.pixel_format);
      guint n = 0;
      gint64* formats = arv_camera_dup_available_pixel_formats(camera, &n, nullptr);
      bool available = false;
      for (guint i = 0; i < n; ++i) available = available || formats[i] == f;
      g_free(formats);
      if (!available) {
        const char** names = arv_camera_dup_available_pixel_formats_as_strings(camera, &n, nullptr);
        std::string list;
        for (guint i = 0; i < n; ++i) list += (i ? ", " : "") + std::string(names[i]);
        g_free(names);
        static constexpr const char* kNames[] = {"Mono8", "Mono12", "Mono16"};
        return Error{where + "pixel format " + kNames[static_cast<int>(*s.pixel_format)] +
                     " refused; the camera offers: " + list};
      }
    }
    int sensor_w = 0, sensor_h = 0;
    arv_camera_get_sensor_size(camera, &sensor_w, &sensor_h, nullptr);
    int x = 0, y = 0, w = 0, h = 0;
    arv_camera_get_region(camera, &x, &y, &w, &h, nullptr);
    const bool roi = s.roi_x || s.roi_y || s.roi_width || s.roi_height;
    if (roi) {
      auto round_to = [&](const char* name, int value, int increment, int* out) {
        increment = std::max(1, increment);
        *out = value / increment * increment;
        if (*out != value) {
          report.adjusted.push_back(std::string(name) + " " + std::to_string(value) + " -> " +
                                    std::to_string(*out) + " (increment " +
                                    std::to_string(increment) + ")");
        }
      };
      if (s.roi_width)
        round_to("roi_width", *s.roi_width, arv_camera_get_width_increment(camera, nullptr), &w);
      if (s.roi_height)
        round_to("roi_height", *s.roi_height, arv_camera_get_height_increment(camera, nullptr), &h);
      if (s.roi_x)
        round_to("roi_x", *s.roi_x, arv_camera_get_x_offset_increment(camera, nullptr), &x);
      if (s.roi_y)
        round_to("roi_y", *s.roi_y, arv_camera_get_y_offset_increment(camera, nullptr), &y);
      if (!s.roi_x) x = 0;
      if (!s.roi_y) y = 0;
      if (w <= 0 || h <= 0 || x < 0 || y < 0 || x + w > sensor_w || y + h > sensor_h) {
        return Error{where + "region of interest " + std::to_string(w) + "x" + std::to_string(h) +
                     "+" + std::to_string(x) + "+" + std::to_string(y) +
                     " refused: it must lie within the " + std::to_string(sensor_w) + "x" +
                     std::to_string(sensor_h) + " sensor"};
      }
    }
    auto check_range = [&](const char* name, double value,
                           void (*bounds)(ArvCamera*, double*, double*, GError**),
                           gboolean (*available)(ArvCamera*, GError**)) -> Status {
      if (available != nullptr && !available(camera, nullptr)) {
        return Error{where + name + " refused: the camera has no such control"};
      }
      double lo = 0, hi = 0;
      bounds(camera, &lo, &hi, nullptr);
      if (!(value >= lo && value <= hi)) {
        return Error{where + name + " " + std::to_string(value) + " refused: the camera allows " +
                     std::to_string(lo) + " to " + std::to_string(hi)};
      }
      return Status::Ok();
    };
    if (s.exposure_us) {
      if (Status st =
              check_range("exposure_us", *s.exposure_us, arv_camera_get_exposure_time_bounds,
                          arv_camera_is_exposure_time_available);
          !st.ok())
        return Error{st.message()};
    }
    if (s.gain_db) {
      if (Status st = check_range("gain_db", *s.gain_db, arv_camera_get_gain_bounds,
                                  arv_camera_is_gain_available);
          !st.ok())
        return Error{st.message()};
    }
    if (s.frame_rate_hz) {
      if (Status st =
              check_range("frame_rate_hz", *s.frame_rate_hz, arv_camera_get_frame_rate_bounds,
                          arv_camera_is_frame_rate_available);
          !st.ok())
        return Error{st.message()};
    }
    if (s.trigger == TriggerMode::kSoftware &&
        !arv_camera_is_software_trigger_supported(camera, nullptr)) {
      return Error{where + "software trigger refused: the camera has none"};
    }
    const bool gv = arv_camera_is_gv_device(camera);
    if ((s.packet_size_bytes || s.packet_delay_ns) && !gv) {
      return Error{where + "packet_size_bytes / packet_delay_ns refused: not a GigE Vision camera"};
    }
    // --- apply
    if (s.pixel_format) {
      arv_camera_set_pixel_format(camera, ToArv(*s.pixel_format), &error);
      if (error != nullptr) return failed("pixel format");
    }
    if (roi) {
      arv_camera_set_region(camera, x, y, w, h, &error);
      if (error != nullptr) return failed("region of interest");
    }
    auto read_back = [&](const char* name, double wanted, double got) {
      if (std::abs(got - wanted) > 1e-6 * std::max(1.0, std::abs(wanted))) {
        char line[160];
        std::snprintf(line, sizeof line, "%s %g -> %g (the camera's resolution)", name, wanted,
                      got);
        report.adjusted.emplace_back(line);
      }
    };
    if (s.trigger == TriggerMode::kFreeRun) {
      arv_camera_clear_triggers(camera, &error);
      if (error != nullptr) g_clear_error(&error);  // cameras without triggers
      arv_camera_set_acquisition_mode(camera, ARV_ACQUISITION_MODE_CONTINUOUS, &error);
      if (error != nullptr) return failed("acquisition mode");
    } else {
      arv_camera_set_trigger(
          camera, s.trigger == TriggerMode::kSoftware ? "Software" : s.trigger_line.c_str(),
          &error);
      if (error != nullptr) return failed("trigger");
    }
    if (s.exposure_us) {
      arv_camera_set_exposure_time(camera, *s.exposure_us, &error);
      if (error != nullptr) return failed("exposure");
      read_back("exposure_us", *s.exposure_us, arv_camera_get_exposure_time(camera, nullptr));
    }
    if (s.gain_db) {
      arv_camera_set_gain(camera, *s.gain_db, &error);
      if (error != nullptr) return failed("gain");
      read_back("gain_db", *s.gain_db, arv_camera_get_gain(camera, nullptr));
    }
    if (s.frame_rate_hz) {
      arv_camera_set_frame_rate(camera, *s.frame_rate_hz, &error);
      if (error != nullptr) return failed("frame rate");
      read_back("frame_rate_hz", *s.frame_rate_hz, arv_camera_get_frame_rate(camera, nullptr));
    }
    if (s.packet_size_bytes) {
      arv_camera_gv_set_packet_size(camera, *s.packet_size_bytes, &error);
      if (error != nullptr) return failed("packet size");
      read_back("packet_size_bytes", *s.packet_size_bytes,
                arv_camera_gv_get_packet_size(camera, nullptr));
    }
    if (s.packet_delay_ns) {
      arv_camera_gv_set_packet_delay(camera, *s.packet_delay_ns, &error);
      if (error != nullptr) return failed("packet delay");
    }
    if (Status st = Describe(description); !st.ok()) return Error{st.message()};
    return report;
  }

  Status Describe(StreamDescription* d) {
    GError* error = nullptr;
    int x = 0, y = 0;
    arv_camera_get_region(camera, &x, &y, &d->width, &d->height, &error);
    if (error != nullptr) return Error{"aravis:" + options.address + ": region: " + Take(error)};
    const ArvPixelFormat f = arv_camera_get_pixel_format(camera, nullptr);
    if (!FromArv(f, &d->pixel_format, &d->significant_bits)) {
      d->pixel_format = PixelFormat::kMono8;
      d->significant_bits = 0;  // not deliverable until configured
    }
    d->camera_id = camera_id;
    d->frame_rate_hz = arv_camera_is_frame_rate_available(camera, nullptr)
                           ? arv_camera_get_frame_rate(camera, nullptr)
                           : 0;
    return Status::Ok();
  }

  int64_t MapTimestamp(ArvBuffer* buffer) noexcept {
    // System timestamps are CLOCK_REALTIME (g_get_real_time); convert to
    // the host clock with the current realtime-monotonic difference.
    timespec rt{}, mono{};
    clock_gettime(CLOCK_REALTIME, &rt);
    clock_gettime(CLOCK_MONOTONIC, &mono);
    const int64_t rt_minus_mono =
        (rt.tv_sec - mono.tv_sec) * 1000000000LL + (rt.tv_nsec - mono.tv_nsec);
    const int64_t system_ns = static_cast<int64_t>(arv_buffer_get_system_timestamp(buffer));
    const int64_t received_ns = system_ns != 0 ? system_ns - rt_minus_mono : HostNowNs();
    const int64_t camera_ns = static_cast<int64_t>(arv_buffer_get_timestamp(buffer));
    if (camera_ns == 0) return received_ns;
    offsets[next_offset] = received_ns - camera_ns;
    next_offset = (next_offset + 1) % offsets.size();
    n_offsets = std::min(n_offsets + 1, offsets.size());
    const int64_t offset = *std::min_element(offsets.begin(), offsets.begin() + n_offsets);
    return camera_ns + offset;
  }
};

Result<std::unique_ptr<FrameSource>> CreateAravisSource(const std::string& address) {
  if (address.empty()) return Error{"aravis: no camera address, serial number or user id given"};
  AravisOptions options;
  options.address = address;
  return std::unique_ptr<FrameSource>(new AravisSource(std::move(options)));
}

AravisSource::AravisSource(AravisOptions options)
    : FrameSource("aravis:" + options.address), impl_(std::make_unique<Impl>()) {
  impl_->address = ParseAddress(options.address);
  impl_->options = std::move(options);
}

AravisSource::~AravisSource() { Close(); }

_ArvFakeCamera* AravisSource::fake_camera() const {
  if (impl_->device == nullptr || !ARV_IS_FAKE_DEVICE(impl_->device)) return nullptr;
  return arv_fake_device_get_fake_camera(ARV_FAKE_DEVICE(impl_->device));
}

Status AravisSource::OpenImpl() {
  if (Status s = impl_->Connect(); !s.ok()) return s;
  impl_->configured = false;
  impl_->settings = CameraSettings();
  if (Status s = impl_->Describe(&description_); !s.ok()) {
    impl_->Disconnect();
    return s;
  }
  return Status::Ok();
}

Result<ConfigReport> AravisSource::ConfigureImpl(const CameraSettings& settings) {
  Result<ConfigReport> report = impl_->Apply(settings, &description_);
  if (report.ok()) {
    impl_->settings = settings;
    impl_->configured = true;
  }
  return report;
}

Status AravisSource::StartImpl() {
  if (description_.significant_bits == 0) {
    return Error{spec() + ": the camera's pixel format is not Mono8, Mono12 or Mono16; " +
                 "configure one (pixel_format)"};
  }
  return impl_->CreateStream();
}

void AravisSource::StopImpl() noexcept { impl_->DestroyStream(); }

void AravisSource::CloseImpl() noexcept { impl_->Disconnect(); }

Status AravisSource::SoftwareTriggerImpl() {
  if (impl_->camera == nullptr) return Error{spec() + ": camera lost, reconnecting"};
  GError* error = nullptr;
  arv_camera_software_trigger(impl_->camera, &error);
  if (error != nullptr) return Error{spec() + ": software trigger: " + Take(error)};
  return Status::Ok();
}

void AravisSource::ReturnBuffer(void* handle, uint32_t slot) noexcept {
  auto* buffer = static_cast<ArvBuffer*>(handle);
  if (slot == impl_->generation && impl_->stream != nullptr) {
    arv_stream_push_buffer(impl_->stream, buffer);
  } else {
    g_object_unref(buffer);  // its stream is gone (stopped or camera lost)
  }
}

FrameResult AravisSource::NextImpl(Deadline deadline) noexcept {
  Impl& m = *impl_;
  if (m.connected && m.control_lost.load()) {
    m.Disconnect();
    ++stats_.device_losses;
    m.backoff_ms = m.options.initial_backoff_ms;
    m.next_attempt_ns = HostNowNs() + int64_t{m.backoff_ms} * 1000000;
    return FrameResult(SourceErrorKind::kDeviceLost,
                       spec() + ": camera " + description_.camera_id +
                           " lost (no answer to the heartbeat); reconnecting");
  }
  while (!m.connected) {
    const int64_t now = HostNowNs();
    if (now >= m.next_attempt_ns) {
      Status s = m.Connect();
      if (s.ok() && m.configured) {
        StreamDescription d;
        Result<ConfigReport> r = m.Apply(m.settings, &d);
        if (!r.ok()) s = Status(r.error());
      }
      if (s.ok()) s = m.CreateStream();
      if (s.ok()) {
        ++stats_.reconnections;
        break;
      }
      m.last_connect_error = s.message();
      m.Disconnect();
      m.backoff_ms = std::min(m.backoff_ms * 2, m.options.max_backoff_ms);
      m.next_attempt_ns = HostNowNs() + int64_t{m.backoff_ms} * 1000000;
    }
    if (HostNowNs() >= ToHostNs(deadline)) {
      return FrameResult(
          SourceErrorKind::kDeviceLost,
          spec() + ": still lost, reconnecting (last attempt: " + m.last_connect_error + ")");
    }
    std::this_thread::sleep_until(
        std::min(deadline, Deadline(std::chrono::nanoseconds(m.next_attempt_ns))));
  }
  for (;;) {
    const int64_t remaining_ns = ToHostNs(deadline) - HostNowNs();
    ArvBuffer* buffer = remaining_ns > 0 ? arv_stream_timeout_pop_buffer(
                                               m.stream, static_cast<guint64>(remaining_ns / 1000))
                                         : arv_stream_try_pop_buffer(m.stream);
    // Frames lost for want of a free buffer show up as gaps in the frame
    // ids below. (Aravis's own n_underruns counts packets, not frames: the
    // GV stream thread counts one for every packet of a frame that found
    // no input buffer.)
    if (buffer == nullptr) {
      if (m.control_lost.load()) return NextImpl(deadline);  // reports the loss
      return FrameResult(SourceErrorKind::kTimeout);
    }
    // GigE Vision 1.x block ids are 16 bits and wrap from 65535 to 1; a
    // jump of more than half the range is a restart, not a loss. Only
    // complete buffers carry an id to count from (a failed one may carry
    // 0); the incomplete frames between two complete ones are in the gap
    // but counted as incomplete, not lost.
    const uint64_t id = arv_buffer_get_frame_id(buffer);
    const bool complete = arv_buffer_get_status(buffer) == ARV_BUFFER_STATUS_SUCCESS;
    if (complete) {
      if (m.have_last_id && id != m.last_id) {
        const uint64_t gap = id > m.last_id ? id - m.last_id - 1 : id + 65535 - m.last_id - 1;
        if (gap < 32768 && gap > m.incomplete_since_last) {
          stats_.frames_lost += gap - m.incomplete_since_last;
        }
      }
      m.have_last_id = true;
      m.last_id = id;
      m.incomplete_since_last = 0;
    } else {
      ++m.incomplete_since_last;
    }
    if (!complete) {
      ++stats_.frames_incomplete;
      if (!m.settings.deliver_incomplete) {
        arv_stream_push_buffer(m.stream, buffer);
        if (HostNowNs() >= ToHostNs(deadline)) return FrameResult(SourceErrorKind::kTimeout);
        continue;
      }
    }
    // The bound is the buffer's allocation (every buffer holds `payload`
    // bytes): the sizes Aravis reports are the received ones, which a custom
    // fake-camera fill pattern cannot set.
    size_t image_size = 0, received = 0;
    const void* data = arv_buffer_get_image_data(buffer, &image_size);
    const void* base = arv_buffer_get_data(buffer, &received);
    const size_t offset =
        static_cast<size_t>(static_cast<const char*>(data) - static_cast<const char*>(base));
    const size_t size = offset < m.payload ? m.payload - offset : 0;
    Frame frame(this, buffer, m.generation, static_cast<std::byte*>(const_cast<void*>(data)));
    frame.camera_id = description_.camera_id;
    frame.sequence = id;
    frame.timestamp_ns = m.MapTimestamp(buffer);
    frame.width = arv_buffer_get_image_width(buffer);
    frame.height = arv_buffer_get_image_height(buffer);
    frame.pixel_format = description_.pixel_format;
    frame.significant_bits = description_.significant_bits;
    frame.stride_bytes = frame.width * BytesPerPixel(frame.pixel_format);
    frame.flags = complete ? 0 : kFrameIncomplete;
    if (complete && size < frame.size_bytes()) {
      // The payload does not hold the image it announces: never deliver it.
      frame.Release();
      ++stats_.frames_incomplete;
      continue;
    }
    return frame;
  }
}

}  // namespace sepadj::drivers
