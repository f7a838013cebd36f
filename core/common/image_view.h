// A borrowed, read-only view of a monochrome frame's pixels: the driver's
// (or a renderer's) buffer, never copied. Pixel (u, v) is at
// data + v * stride_bytes + u * BytesPerPixel(format); u to the right, v
// down, the centre of the top-left pixel at (0, 0) (network-format.md).
//
// Mono16 frames carry `bit_depth` significant bits in the low bits of each
// little-endian 16-bit word (12-bit cameras: 0..4095), so the saturation
// level is 2^bit_depth - 1. The view owns nothing; the caller keeps the
// buffer alive while it is used. Real-time safe.
#pragma once

#include <cstddef>
#include <cstdint>

namespace sepadj {

enum class PixelFormat { kMono8, kMono16 };

inline int BytesPerPixel(PixelFormat format) { return format == PixelFormat::kMono8 ? 1 : 2; }

struct ImageView {
  const std::byte* data = nullptr;
  int width = 0;
  int height = 0;
  std::ptrdiff_t stride_bytes = 0;  // >= width * BytesPerPixel(format)
  PixelFormat format = PixelFormat::kMono8;
  int bit_depth = 8;  // Mono8: 8; Mono16: 9..16

  int MaxValue() const { return (1 << bit_depth) - 1; }
  const uint8_t* Row8(int v) const {
    return reinterpret_cast<const uint8_t*>(data + v * stride_bytes);
  }
  const uint16_t* Row16(int v) const {
    return reinterpret_cast<const uint16_t*>(data + v * stride_bytes);
  }
  // Whether the fields describe a usable frame (not whether `data` is valid).
  bool IsConsistent() const {
    const bool depth_ok =
        format == PixelFormat::kMono8 ? bit_depth == 8 : (bit_depth >= 9 && bit_depth <= 16);
    return data != nullptr && width > 0 && height > 0 && depth_ok &&
           stride_bytes >= static_cast<std::ptrdiff_t>(width) * BytesPerPixel(format);
  }
};

}  // namespace sepadj
