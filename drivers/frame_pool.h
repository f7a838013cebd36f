// FramePool: a fixed set of equally sized, 64-byte aligned pixel buffers,
// allocated once, lent out as Frames and taken back when they are released.
//
// Acquire() and the release of a Frame are lock-free (one atomic bit mask,
// at most 64 buffers) and never allocate, so a source built on a pool runs
// on the real-time path; they may be called from different threads. An
// exhausted pool is the consumer holding too many frames: Acquire() then
// returns an empty Frame and the source reports the frame as lost.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <memory>

#include "core/common/result.h"
#include "drivers/frame.h"

namespace sepadj::drivers {

class FramePool final : public BufferOwner {
 public:
  static constexpr int kMaxBuffers = 64;

  // `count` buffers of `buffer_bytes` each (1..kMaxBuffers).
  static Result<std::unique_ptr<FramePool>> Create(int count, std::size_t buffer_bytes);
  ~FramePool();
  FramePool(const FramePool&) = delete;
  FramePool& operator=(const FramePool&) = delete;

  // A Frame over a free buffer (geometry fields left for the caller to
  // set), or an empty Frame when every buffer is lent out.
  Frame Acquire() noexcept;

  int count() const noexcept { return count_; }
  std::size_t buffer_bytes() const noexcept { return buffer_bytes_; }
  int available() const noexcept;

  void ReturnBuffer(void* handle, uint32_t slot) noexcept override;

 private:
  FramePool(int count, std::size_t buffer_bytes, std::byte* memory);

  int count_;
  std::size_t buffer_bytes_;  // rounded up to 64
  std::byte* memory_;
  std::atomic<uint64_t> free_mask_;
};

}  // namespace sepadj::drivers
