// Host time for frames: nanoseconds of CLOCK_MONOTONIC (the clock of
// std::chrono::steady_clock on Linux). Every Frame's capture timestamp is
// in this clock, whatever the camera's own clock, so frames of different
// cameras can be compared directly. A Deadline is a point of the same
// clock. Real-time safe: clock_gettime is a vDSO call, no system call.
#pragma once

#include <chrono>
#include <cstdint>

namespace sepadj::drivers {

using HostClock = std::chrono::steady_clock;
using Deadline = HostClock::time_point;

inline int64_t HostNowNs() noexcept {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(HostClock::now().time_since_epoch())
      .count();
}

inline Deadline DeadlineIn(std::chrono::nanoseconds from_now) noexcept {
  return HostClock::now() + from_now;
}

inline int64_t ToHostNs(Deadline deadline) noexcept {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(deadline.time_since_epoch()).count();
}

}  // namespace sepadj::drivers
