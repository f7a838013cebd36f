// Frame: one image from a FrameSource, borrowing its pixel buffer.
//
// The pixels are not copied between the driver and the consumer: a Frame
// points into a buffer that belongs to its source's preallocated pool (a
// FramePool slot, or an ArvBuffer the Aravis stream filled) and gives it
// back when it is released or destroyed (RAII, move-only). Row y starts at
// data() + y * stride_bytes; a pixel is one byte (Mono8) or one native-endian
// uint16 (Mono16; `significant_bits` says how many are used, 12 for a Mono12
// camera). `timestamp_ns` is the capture time in host time (host_clock.h);
// `sequence` is the camera's frame counter (gaps are lost frames).
//
// Ownership: the source must outlive its frames. Thread-bound: a Frame is
// released on the thread that calls its source's Next(). Real-time safe:
// moving and releasing a Frame do not allocate, lock or call the system
// (except for the Aravis stream's own queue when the buffer is pushed back).
#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string_view>

namespace sepadj::drivers {

enum class PixelFormat : uint8_t { kMono8, kMono16 };

int BytesPerPixel(PixelFormat format) noexcept;
std::string_view PixelFormatName(PixelFormat format) noexcept;  // "Mono8", "Mono16"
std::optional<PixelFormat> PixelFormatFromName(std::string_view name) noexcept;

// Where a Frame's buffer goes back to. Implemented by FramePool and by
// drivers that hand out their SDK's buffers.
class BufferOwner {
 public:
  virtual void ReturnBuffer(void* handle, uint32_t slot) noexcept = 0;

 protected:
  ~BufferOwner() = default;
};

// Frame flags.
inline constexpr uint32_t kFrameIncomplete = 1u << 0;  // packets missing: content unreliable

class Frame {
 public:
  Frame() = default;
  Frame(BufferOwner* owner, void* handle, uint32_t slot, std::byte* data) noexcept
      : owner_(owner), handle_(handle), slot_(slot), data_(data) {}
  ~Frame() { Release(); }
  Frame(Frame&& other) noexcept { *this = std::move(other); }
  Frame& operator=(Frame&& other) noexcept;
  Frame(const Frame&) = delete;
  Frame& operator=(const Frame&) = delete;

  // Gives the buffer back to its pool; the Frame is empty afterwards.
  void Release() noexcept;
  bool valid() const noexcept { return owner_ != nullptr; }

  std::size_t size_bytes() const noexcept {
    return static_cast<std::size_t>(stride_bytes) * static_cast<std::size_t>(height);
  }
  std::span<const std::byte> bytes() const noexcept { return {data_, size_bytes()}; }
  const std::byte* row(int y) const noexcept {
    return data_ + static_cast<std::ptrdiff_t>(y) * stride_bytes;
  }
  // Writable view, for the source that fills the buffer.
  std::byte* mutable_data() noexcept { return data_; }

  std::string_view camera_id;  // owned by the source
  uint64_t sequence = 0;
  int64_t timestamp_ns = 0;  // capture time, host clock
  int width = 0;
  int height = 0;
  int stride_bytes = 0;
  PixelFormat pixel_format = PixelFormat::kMono8;
  int significant_bits = 8;
  uint32_t flags = 0;

 private:
  BufferOwner* owner_ = nullptr;
  void* handle_ = nullptr;
  uint32_t slot_ = 0;
  std::byte* data_ = nullptr;
};

}  // namespace sepadj::drivers
