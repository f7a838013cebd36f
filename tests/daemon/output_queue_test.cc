// The output queue: frames reach the sinks in order, a full queue drops and
// counts instead of blocking the producer, the producer's hand-over
// allocates nothing, and statuses carry the queue's counters.
#include "daemon/output/output_queue.h"

#include <gtest/gtest.h>

#include <atomic>
#include <condition_variable>
#include <mutex>

#include "tests/support/allocation_counter.h"

namespace sepadj::output {
namespace {

// A sink that blocks in WriteFrame until released: the slow subscriber.
class BlockingSink : public FrameSink {
 public:
  bool WriteFrame(const FrameOutput& frame) override {
    std::unique_lock<std::mutex> lock(mutex_);
    ++entered_;
    entered_cv_.notify_all();
    release_cv_.wait(lock, [&] { return released_; });
    sequences_.push_back(frame.sequence);
    targets_.push_back(frame.targets.size());
    return !fail_;
  }
  bool WriteStatus(const StatusOutput& status) override {
    std::lock_guard<std::mutex> lock(mutex_);
    statuses_.push_back(status);
    return true;
  }
  void WaitEntered(int n) {
    std::unique_lock<std::mutex> lock(mutex_);
    entered_cv_.wait(lock, [&] { return entered_ >= n; });
  }
  void Release() {
    std::lock_guard<std::mutex> lock(mutex_);
    released_ = true;
    release_cv_.notify_all();
  }
  void set_fail(bool fail) { fail_ = fail; }

  std::mutex mutex_;
  std::condition_variable entered_cv_, release_cv_;
  int entered_ = 0;
  bool released_ = false;
  bool fail_ = false;
  std::vector<uint64_t> sequences_;
  std::vector<size_t> targets_;
  std::vector<StatusOutput> statuses_;
};

FrameOutput Frame(uint64_t sequence, int targets) {
  FrameOutput f;
  f.sequence = sequence;
  f.targets.resize(static_cast<size_t>(targets));
  for (int i = 0; i < targets; ++i) f.targets[i].id = i;
  return f;
}

TEST(OutputQueue, FullQueueDropsAndCountsWithoutBlocking) {
  BlockingSink sink;
  OutputQueueOptions options;
  options.capacity = 4;
  options.max_targets = 100;
  OutputQueue queue(options, {&sink});
  ASSERT_TRUE(queue.TryPush(Frame(1, 10)));
  sink.WaitEntered(1);  // the output thread holds frame 1 in the slow sink
  std::vector<FrameOutput> frames;
  for (uint64_t seq = 2; seq <= 9; ++seq) frames.push_back(Frame(seq, 100));
  int accepted = 0;
  long allocations = 0;
  {
    test_support::AllocationScope scope;
    for (const FrameOutput& f : frames) accepted += queue.TryPush(f) ? 1 : 0;
    allocations = scope.count();
  }
  // Slots: frame 1 (being written) + 2, 3, 4; frames 5..9 are dropped.
  EXPECT_EQ(accepted, 3);
  EXPECT_EQ(allocations, 0);
  OutputCounters c = queue.counters();
  EXPECT_EQ(c.pushed, 4u);
  EXPECT_EQ(c.dropped, 5u);
  EXPECT_EQ(c.written, 0u);
  StatusOutput status;
  status.frame_sets = 9;
  status.message = "after the drops";
  queue.PostStatus(status);
  sink.Release();
  queue.Stop();
  EXPECT_EQ(sink.sequences_, (std::vector<uint64_t>{1, 2, 3, 4}));
  EXPECT_EQ(sink.targets_, (std::vector<size_t>{10, 100, 100, 100}));
  c = queue.counters();
  EXPECT_EQ(c.written, 4u);
  EXPECT_EQ(c.write_failures, 0u);
  ASSERT_EQ(sink.statuses_.size(), 1u);
  EXPECT_EQ(sink.statuses_[0].frames_published, 4u);
  EXPECT_EQ(sink.statuses_[0].frames_dropped, 5u);
  EXPECT_EQ(sink.statuses_[0].frame_sets, 9u);
  EXPECT_EQ(sink.statuses_[0].message, "after the drops");
}

TEST(OutputQueue, FreedSlotsAreReusedInOrder) {
  BlockingSink sink;
  sink.Release();  // a fast sink
  OutputQueueOptions options;
  options.capacity = 2;
  OutputQueue queue(options, {&sink});
  // The producer waits for room here only to make the test deterministic;
  // the frame path never does.
  for (uint64_t seq = 1; seq <= 50; ++seq) {
    while (!queue.TryPush(Frame(seq, 3))) {
    }
  }
  queue.Stop();
  ASSERT_EQ(sink.sequences_.size(), 50u);
  for (uint64_t i = 0; i < 50; ++i) EXPECT_EQ(sink.sequences_[i], i + 1);
  EXPECT_EQ(queue.counters().written, 50u);
  // `pushed` counts accepted frames only (the refused spins are drops).
  EXPECT_EQ(queue.counters().pushed, 50u);
}

TEST(OutputQueue, SinkFailuresAreCounted) {
  BlockingSink sink;
  sink.set_fail(true);
  sink.Release();
  OutputQueue queue(OutputQueueOptions{}, {&sink});
  ASSERT_TRUE(queue.TryPush(Frame(1, 1)));
  ASSERT_TRUE(queue.TryPush(Frame(2, 1)));
  queue.Stop();
  EXPECT_EQ(queue.counters().write_failures, 2u);
  EXPECT_EQ(queue.counters().written, 0u);
}

TEST(OutputQueue, StopWritesWhatIsQueued) {
  BlockingSink sink;
  OutputQueue queue(OutputQueueOptions{}, {&sink});
  for (uint64_t seq = 1; seq <= 5; ++seq) ASSERT_TRUE(queue.TryPush(Frame(seq, 2)));
  sink.Release();
  queue.Stop();
  queue.Stop();  // idempotent
  EXPECT_EQ(sink.sequences_.size(), 5u);
}

}  // namespace
}  // namespace sepadj::output
