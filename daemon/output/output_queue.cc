#include "daemon/output/output_queue.h"

#include <chrono>

#include "core/common/thread_role.h"

namespace sepadj::output {

OutputQueue::OutputQueue(const OutputQueueOptions& options, std::vector<FrameSink*> sinks)
    : slots_(static_cast<size_t>(options.capacity > 0 ? options.capacity : 1)),
      sinks_(std::move(sinks)) {
  for (FrameOutput& slot : slots_) slot.Reserve(options.max_targets, options.max_cameras);
  thread_ = std::thread([this] { Run(); });
}

OutputQueue::~OutputQueue() { Stop(); }

bool OutputQueue::TryPush(const FrameOutput& frame) noexcept {
  const uint64_t head = head_.load(std::memory_order_relaxed);
  const uint64_t tail = tail_.load(std::memory_order_acquire);
  if (head - tail >= slots_.size()) {
    dropped_.fetch_add(1, std::memory_order_relaxed);
    return false;
  }
  slots_[head % slots_.size()].CopyFrom(frame);
  head_.store(head + 1, std::memory_order_release);
  work_.release();
  return true;
}

void OutputQueue::Push(const FrameOutput& frame) noexcept {
  const uint64_t head = head_.load(std::memory_order_relaxed);
  while (head - tail_.load(std::memory_order_acquire) >= slots_.size()) {
    std::this_thread::sleep_for(std::chrono::microseconds(50));
  }
  slots_[head % slots_.size()].CopyFrom(frame);
  head_.store(head + 1, std::memory_order_release);
  work_.release();
}

void OutputQueue::PostStatus(const StatusOutput& status) {
  {
    std::lock_guard<std::mutex> lock(status_mutex_);
    status_ = status;
    status_pending_ = true;
  }
  work_.release();
}

void OutputQueue::Run() {
  EnterThreadRole(ThreadRole::kOutput, "output");
  StatusOutput status;  // the consumer's copy, written without the lock
  for (;;) {
    work_.acquire();
    // Frames first, in order.
    for (;;) {
      const uint64_t tail = tail_.load(std::memory_order_relaxed);
      if (tail == head_.load(std::memory_order_acquire)) break;
      FrameOutput& slot = slots_[tail % slots_.size()];
      bool all = true;
      for (FrameSink* sink : sinks_) all = sink->WriteFrame(slot) && all;
      (all ? written_ : write_failures_).fetch_add(1, std::memory_order_relaxed);
      tail_.store(tail + 1, std::memory_order_release);
    }
    bool have_status = false;
    {
      std::lock_guard<std::mutex> lock(status_mutex_);
      if (status_pending_) {
        status = status_;
        status_pending_ = false;
        have_status = true;
      }
    }
    if (have_status) {
      status.frames_published = written_.load(std::memory_order_relaxed);
      status.frames_dropped = dropped_.load(std::memory_order_relaxed);
      for (FrameSink* sink : sinks_) sink->WriteStatus(status);
      statuses_written_.fetch_add(1, std::memory_order_relaxed);
    }
    if (stopping_.load(std::memory_order_acquire) &&
        tail_.load(std::memory_order_relaxed) == head_.load(std::memory_order_acquire)) {
      bool pending;
      {
        std::lock_guard<std::mutex> lock(status_mutex_);
        pending = status_pending_;
      }
      if (!pending) return;
    }
  }
}

void OutputQueue::Stop() {
  if (!thread_.joinable()) return;
  stopping_.store(true, std::memory_order_release);
  work_.release();
  thread_.join();
}

OutputCounters OutputQueue::counters() const {
  OutputCounters c;
  c.pushed = head_.load(std::memory_order_acquire);
  c.dropped = dropped_.load(std::memory_order_relaxed);
  c.written = written_.load(std::memory_order_relaxed);
  c.write_failures = write_failures_.load(std::memory_order_relaxed);
  c.statuses_written = statuses_written_.load(std::memory_order_relaxed);
  return c;
}

}  // namespace sepadj::output
