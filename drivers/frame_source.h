// FrameSource: a camera, a recording or a renderer, seen as a stream of
// Frames (frame.h). Every backend (aravis, player, and later synthetic and
// libcamera) implements it; the daemon and the recorder only see this.
//
// Lifecycle, a state machine checked by the public non-virtual methods
// (which call the protected *Impl hooks only in the right state):
//
//     Closed --Open()--> Open --Start()--> Streaming
//        ^                | ^                 |
//        +----Close()-----+ +------Stop()-----+
//
// Configure() is allowed in Open only; it validates the whole request
// first and either refuses it (nothing changed, the message says what is
// wrong and what the device allows) or applies it and reports every value
// it had to adjust (rounded to an increment, the ROI clamped, ...).
// Close() from Streaming stops first. Next() in Streaming waits for a
// frame until the deadline.
//
// Errors are values: kTimeout (no frame before the deadline), kDeviceLost
// (the camera stopped answering; the source reconnects by itself, with
// back-off, and Next() delivers frames again when it is back),
// kBadConfiguration, kCorruptFrame (a damaged recorded frame: the message
// names the file and the frame; the next call goes on with the next frame),
// kEndOfStream, kNotFound, kWrongState, kIo.
//
// Thread-bound: one thread calls the methods of a source and releases its
// frames. Next() is real-time safe on the success and timeout paths (no
// allocation: the message of a timeout is empty); other errors carry a
// formatted message.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "core/common/result.h"
#include "drivers/frame.h"
#include "drivers/host_clock.h"

namespace sepadj::drivers {

enum class SourceState { kClosed, kOpen, kStreaming };
std::string_view SourceStateName(SourceState state) noexcept;

enum class SourceErrorKind {
  kTimeout,
  kDeviceLost,
  kBadConfiguration,
  kCorruptFrame,
  kEndOfStream,
  kNotFound,
  kWrongState,
  kIo,
};
std::string_view SourceErrorKindName(SourceErrorKind kind) noexcept;

// A Frame, or the reason there is none.
class FrameResult {
 public:
  FrameResult(Frame frame) noexcept : frame_(std::move(frame)) {}  // NOLINT: implicit by design
  FrameResult(SourceErrorKind kind, std::string message = {}) noexcept
      : kind_(kind), message_(std::move(message)), ok_(false) {}

  bool ok() const noexcept { return ok_; }
  explicit operator bool() const noexcept { return ok_; }
  SourceErrorKind kind() const noexcept { return kind_; }
  const std::string& message() const noexcept { return message_; }
  Frame& frame() noexcept { return frame_; }
  Frame&& take() noexcept { return std::move(frame_); }

 private:
  Frame frame_;
  SourceErrorKind kind_ = SourceErrorKind::kTimeout;
  std::string message_;
  bool ok_ = true;
};

enum class TriggerMode {
  kFreeRun,   // the camera runs at frame_rate_hz
  kSoftware,  // a frame per SoftwareTrigger()
  kHardware,  // a frame per edge on trigger_line
};

// Camera-side request. An unset optional keeps the device's value.
// Backends that cannot honour a field that is set refuse the request
// (a recording cannot change its exposure).
struct CameraSettings {
  enum class Format { kMono8, kMono12, kMono16 };
  std::optional<Format> pixel_format;
  // Region of interest, sensor pixels.
  std::optional<int> roi_x, roi_y, roi_width, roi_height;
  std::optional<double> exposure_us;
  std::optional<double> gain_db;
  std::optional<double> frame_rate_hz;
  TriggerMode trigger = TriggerMode::kFreeRun;
  std::string trigger_line = "Line1";  // kHardware only
  // GigE Vision transport.
  std::optional<int> packet_size_bytes;
  std::optional<int64_t> packet_delay_ns;
  bool packet_resend = true;
  // Receive socket buffer: 0 = automatic (sized to the payload; required
  // without the packet socket), else fixed bytes.
  int socket_buffer_bytes = 0;
  // Buffers in the driver's pool (frames the consumer may hold + in flight).
  int buffer_count = 8;
  // Deliver frames with missing packets (flagged kFrameIncomplete) instead
  // of dropping and counting them.
  bool deliver_incomplete = false;
};

// What Configure() did: one line per value that differs from the request.
struct ConfigReport {
  std::vector<std::string> adjusted;
};

// What a source delivers after Open()/Configure().
struct StreamDescription {
  std::string camera_id;
  int width = 0;
  int height = 0;
  PixelFormat pixel_format = PixelFormat::kMono8;
  int significant_bits = 8;
  double frame_rate_hz = 0;  // nominal, 0 if unknown
};

// Counters since Open(); never reset by a reconnection.
struct SourceStats {
  uint64_t frames_delivered = 0;
  uint64_t frames_incomplete = 0;  // missing packets (dropped unless delivered)
  uint64_t frames_lost = 0;        // gaps in the sequence, buffer underruns
  uint64_t timeouts = 0;
  uint64_t device_losses = 0;
  uint64_t reconnections = 0;
};

class FrameSource {
 public:
  virtual ~FrameSource() = default;
  FrameSource(const FrameSource&) = delete;
  FrameSource& operator=(const FrameSource&) = delete;

  Status Open();                                                   // Closed -> Open
  Result<ConfigReport> Configure(const CameraSettings& settings);  // Open
  Status Start();                                                  // Open -> Streaming
  Status Stop();                                                   // Streaming -> Open
  void Close() noexcept;                                           // any -> Closed
  FrameResult Next(Deadline deadline) noexcept;                    // Streaming
  Status SoftwareTrigger();                                        // Streaming

  SourceState state() const noexcept { return state_; }
  // Valid from Open() on.
  const StreamDescription& description() const noexcept { return description_; }
  const SourceStats& stats() const noexcept { return stats_; }
  // Backend name and address, e.g. "aravis:127.0.0.1".
  const std::string& spec() const noexcept { return spec_; }

 protected:
  explicit FrameSource(std::string spec) : spec_(std::move(spec)) {}

  virtual Status OpenImpl() = 0;
  virtual Result<ConfigReport> ConfigureImpl(const CameraSettings& settings) = 0;
  virtual Status StartImpl() = 0;
  virtual void StopImpl() noexcept = 0;
  virtual void CloseImpl() noexcept = 0;
  virtual FrameResult NextImpl(Deadline deadline) noexcept = 0;
  virtual Status SoftwareTriggerImpl();

  StreamDescription description_;
  SourceStats stats_;

 private:
  std::string spec_;
  SourceState state_ = SourceState::kClosed;
};

}  // namespace sepadj::drivers
