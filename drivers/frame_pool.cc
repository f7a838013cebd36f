#include "drivers/frame_pool.h"

#include <bit>
#include <cstdlib>
#include <new>
#include <string>

namespace sepadj::drivers {

Result<std::unique_ptr<FramePool>> FramePool::Create(int count, std::size_t buffer_bytes) {
  if (count < 1 || count > kMaxBuffers) {
    return Error{"frame pool: " + std::to_string(count) + " buffers requested; 1 to " +
                 std::to_string(kMaxBuffers) + " are possible"};
  }
  if (buffer_bytes == 0) return Error{"frame pool: buffer size 0"};
  const std::size_t rounded = (buffer_bytes + 63) / 64 * 64;
  void* memory = std::aligned_alloc(64, rounded * static_cast<std::size_t>(count));
  if (memory == nullptr) {
    return Error{"frame pool: cannot allocate " + std::to_string(count) + " x " +
                 std::to_string(rounded) + " bytes"};
  }
  return std::unique_ptr<FramePool>(new FramePool(count, rounded, static_cast<std::byte*>(memory)));
}

FramePool::FramePool(int count, std::size_t buffer_bytes, std::byte* memory)
    : count_(count),
      buffer_bytes_(buffer_bytes),
      memory_(memory),
      free_mask_(count == 64 ? ~uint64_t{0} : (uint64_t{1} << count) - 1) {}

FramePool::~FramePool() { std::free(memory_); }

Frame FramePool::Acquire() noexcept {
  uint64_t mask = free_mask_.load(std::memory_order_acquire);
  while (mask != 0) {
    const int slot = std::countr_zero(mask);
    const uint64_t taken = mask & ~(uint64_t{1} << slot);
    if (free_mask_.compare_exchange_weak(mask, taken, std::memory_order_acq_rel)) {
      return Frame(this, nullptr, static_cast<uint32_t>(slot),
                   memory_ + static_cast<std::size_t>(slot) * buffer_bytes_);
    }
  }
  return Frame();
}

int FramePool::available() const noexcept {
  return std::popcount(free_mask_.load(std::memory_order_acquire));
}

void FramePool::ReturnBuffer(void*, uint32_t slot) noexcept {
  free_mask_.fetch_or(uint64_t{1} << slot, std::memory_order_acq_rel);
}

}  // namespace sepadj::drivers
