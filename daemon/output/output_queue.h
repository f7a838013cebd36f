// The bounded queue between the frame path and the output sinks: the frame
// path hands each FrameOutput over with TryPush and never waits; one
// output thread takes the frames in order and writes them to the sinks
// (DDS, results file), which may be slow. When the queue is full the new
// frame is dropped and counted — a slow subscriber or disk never stalls
// measurement.
//
//   frame path ──TryPush──► [slot 0 .. capacity-1] ──output thread──► sinks
//
// Single producer, single consumer, lock-free: `head_` (next slot to fill)
// is written only by the producer and `tail_` (next slot to take) only by
// the consumer; a slot belongs to the consumer from its push until the
// sinks are done with it. The consumer sleeps on a semaphore that TryPush
// releases (no lock on the frame path). Slots are FrameOutputs reserved at
// construction, so TryPush allocates nothing within that capacity.
// Status samples (not real-time, about once a second) go through PostStatus,
// a mailbox guarded by a mutex that the output thread holds only to copy.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <semaphore>
#include <thread>
#include <vector>

#include "daemon/output/frame_output.h"

namespace sepadj::output {

struct OutputQueueOptions {
  int capacity = 64;  // frames
  size_t max_targets = 512;
  size_t max_cameras = 16;
};

struct OutputCounters {
  uint64_t pushed = 0;          // accepted by TryPush
  uint64_t dropped = 0;         // refused by TryPush: queue full
  uint64_t written = 0;         // frames every sink accepted
  uint64_t write_failures = 0;  // frames a sink refused
  uint64_t statuses_written = 0;
};

class OutputQueue {
 public:
  // Sinks are borrowed and must outlive the queue; the thread starts here.
  OutputQueue(const OutputQueueOptions& options, std::vector<FrameSink*> sinks);
  ~OutputQueue();  // Stop()
  OutputQueue(const OutputQueue&) = delete;
  OutputQueue& operator=(const OutputQueue&) = delete;

  // Frame path: copies `frame` into a free slot, or counts it dropped.
  // Never blocks, no allocation within the reserved sizes. One producer
  // thread only.
  bool TryPush(const FrameOutput& frame) noexcept;
  // Replay and validation, where no frame may be lost: waits (polling)
  // until a slot is free. Never on a live camera's frame path.
  void Push(const FrameOutput& frame) noexcept;

  // Any thread: the latest status, written after the frames queued before
  // it; the queue fills in frames_published and frames_dropped.
  void PostStatus(const StatusOutput& status);

  // Writes what is queued (and the last posted status), then ends the
  // thread. Idempotent.
  void Stop();

  OutputCounters counters() const;
  int capacity() const { return static_cast<int>(slots_.size()); }

 private:
  void Run();

  std::vector<FrameOutput> slots_;
  std::vector<FrameSink*> sinks_;
  alignas(64) std::atomic<uint64_t> head_{0};
  alignas(64) std::atomic<uint64_t> tail_{0};
  std::atomic<uint64_t> dropped_{0};
  std::atomic<uint64_t> written_{0};
  std::atomic<uint64_t> write_failures_{0};
  std::atomic<uint64_t> statuses_written_{0};
  std::counting_semaphore<> work_{0};
  std::atomic<bool> stopping_{false};

  std::mutex status_mutex_;
  bool status_pending_ = false;
  StatusOutput status_;

  std::thread thread_;
};

}  // namespace sepadj::output
