#include "drivers/frame.h"

#include <utility>

namespace sepadj::drivers {

int BytesPerPixel(PixelFormat format) noexcept { return format == PixelFormat::kMono16 ? 2 : 1; }

std::string_view PixelFormatName(PixelFormat format) noexcept {
  return format == PixelFormat::kMono16 ? "Mono16" : "Mono8";
}

std::optional<PixelFormat> PixelFormatFromName(std::string_view name) noexcept {
  if (name == "Mono8") return PixelFormat::kMono8;
  if (name == "Mono16") return PixelFormat::kMono16;
  return std::nullopt;
}

Frame& Frame::operator=(Frame&& other) noexcept {
  if (this == &other) return *this;
  Release();
  camera_id = other.camera_id;
  sequence = other.sequence;
  timestamp_ns = other.timestamp_ns;
  width = other.width;
  height = other.height;
  stride_bytes = other.stride_bytes;
  pixel_format = other.pixel_format;
  significant_bits = other.significant_bits;
  flags = other.flags;
  owner_ = std::exchange(other.owner_, nullptr);
  handle_ = std::exchange(other.handle_, nullptr);
  slot_ = other.slot_;
  data_ = std::exchange(other.data_, nullptr);
  return *this;
}

void Frame::Release() noexcept {
  if (owner_ == nullptr) return;
  BufferOwner* owner = std::exchange(owner_, nullptr);
  owner->ReturnBuffer(handle_, slot_);
  handle_ = nullptr;
  data_ = nullptr;
}

}  // namespace sepadj::drivers
