// A fixed-capacity single-producer single-consumer ring of movable values
// (Frames between a camera's acquisition thread and the pipeline thread,
// and back). Lock-free: `head_` is written by the producer only, `tail_`
// by the consumer only. Push and Pop never allocate or block; the slots
// are constructed once.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <utility>
#include <vector>

namespace sepadj::service {

template <class T>
class SpscRing {
 public:
  explicit SpscRing(size_t capacity) : slots_(capacity > 0 ? capacity : 1) {}
  SpscRing(const SpscRing&) = delete;
  SpscRing& operator=(const SpscRing&) = delete;

  // Producer: false (value untouched) when full.
  bool Push(T&& value) noexcept {
    const uint64_t head = head_.load(std::memory_order_relaxed);
    if (head - tail_.load(std::memory_order_acquire) >= slots_.size()) return false;
    slots_[head % slots_.size()] = std::move(value);
    head_.store(head + 1, std::memory_order_release);
    return true;
  }

  // Consumer: false when empty.
  bool Pop(T* value) noexcept {
    const uint64_t tail = tail_.load(std::memory_order_relaxed);
    if (head_.load(std::memory_order_acquire) == tail) return false;
    *value = std::move(slots_[tail % slots_.size()]);
    tail_.store(tail + 1, std::memory_order_release);
    return true;
  }

  bool Empty() const noexcept {
    return head_.load(std::memory_order_acquire) == tail_.load(std::memory_order_acquire);
  }
  size_t capacity() const noexcept { return slots_.size(); }

 private:
  std::vector<T> slots_;
  alignas(64) std::atomic<uint64_t> head_{0};
  alignas(64) std::atomic<uint64_t> tail_{0};
};

}  // namespace sepadj::service
