// LibcameraSource: a V4L2/UVC (or CSI) camera through libcamera 0.0.3 as
// a FrameSource.
//
// Address (the part after "libcamera:"): a libcamera camera id (as
// `cam --list` prints it), or "model=NAME" for the first camera whose Model
// property is NAME. With no such camera, Open() fails with
// "no camera matching 'X'; cameras found: A, B" (or "none").
//
// Formats: grey (R8, delivered as Mono8), R12/R10 (Mono16 with 12/10
// significant bits, for a Mono12 or Mono16 request), or the luminance
// plane of NV12/YUV420 (Mono8, stride as the camera gives it). Exposure
// (ExposureTime, us) and gain (AnalogueGain, converted from dB) when the
// camera offers the controls; refused otherwise.
//
// Frames borrow the camera's buffers (FrameBufferAllocator, mapped once
// at Start()); a released Frame re-queues its Request. Timestamps are the
// kernel's buffer timestamps (CLOCK_MONOTONIC for V4L2), i.e. host time.
// A camera unplugged ("disconnected" signal) gives kDeviceLost; the
// following Next() calls look for the same id again with back-off.
//
// The completion of a request comes on libcamera's thread and is handed
// over through a short mutex-protected queue; Next() allocates nothing.
// No camera is available in CI: the capture path is exercised by the
// hardware check tests/hardware/libcamera_hardware_check.cc, built but
// not run by default.
#pragma once

#include <memory>
#include <string>

#include "core/common/result.h"
#include "drivers/frame_source.h"

namespace sepadj::drivers {

Result<std::unique_ptr<FrameSource>> CreateLibcameraSource(const std::string& address);

}  // namespace sepadj::drivers
