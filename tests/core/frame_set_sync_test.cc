// Frame-set synchronisation: complete, partial, dropped, late and duplicate
// frames, both modes, ordering, and that every frame is either handed out
// in a set or given back as discarded (none lost).
#include "core/sync/frame_set_sync.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <random>
#include <set>
#include <vector>

#include "tests/support/allocation_counter.h"

namespace sepadj {
namespace {

constexpr int64_t kMs = 1'000'000;

FrameSetSync Make(const SyncOptions& options, int cameras) {
  auto sync = FrameSetSync::Create(options, cameras);
  EXPECT_TRUE(sync.ok()) << (sync.ok() ? "" : sync.error().message);
  return std::move(sync).value();
}

TEST(FrameSetSync, CompleteSetsLeaveAtOnceInOrder) {
  FrameSetSync sync = Make({}, 3);
  FrameSet set = sync.MakeFrameSet();
  int handle = 0;
  // Two instants interleaved, cameras in a different order each time.
  for (int c : {2, 0}) ASSERT_TRUE(sync.Add({c, 10, 1000 + c, handle++}, 0).ok());
  for (int c : {1, 0, 2}) ASSERT_TRUE(sync.Add({c, 11, 2000 + c, handle++}, 0).ok());
  // Set 10 lacks camera 1, which already delivered 11: as complete as it gets.
  ASSERT_TRUE(sync.Pop(0, &set));
  EXPECT_EQ(set.key, 10);
  EXPECT_EQ(set.present, 2);
  EXPECT_EQ(set.handle[0], 1);
  EXPECT_EQ(set.handle[1], -1);
  EXPECT_EQ(set.handle[2], 0);
  EXPECT_EQ(set.timestamp_ns, 1001);  // mean of 1000 and 1002
  ASSERT_TRUE(sync.Pop(0, &set));
  EXPECT_EQ(set.key, 11);
  EXPECT_EQ(set.present, 3);
  EXPECT_EQ(set.sequence, 11u);
  EXPECT_FALSE(sync.Pop(0, &set));
  EXPECT_EQ(sync.stats().complete, 1u);
  EXPECT_EQ(sync.stats().partial, 1u);
}

TEST(FrameSetSync, IncompleteSetWaitsThenPartialOrDropped) {
  for (bool partial : {true, false}) {
    SyncOptions o;
    o.max_wait_ns = 20 * kMs;
    o.partial = partial;
    o.min_cameras = 2;
    FrameSetSync sync = Make(o, 3);
    FrameSet set = sync.MakeFrameSet();
    ASSERT_TRUE(sync.Add({0, 5, 0, 100}, 0).ok());
    ASSERT_TRUE(sync.Add({1, 5, 0, 101}, 1 * kMs).ok());
    EXPECT_FALSE(sync.Pop(19 * kMs, &set));  // camera 2 may still come
    if (partial) {
      ASSERT_TRUE(sync.Pop(20 * kMs, &set));
      EXPECT_EQ(set.present, 2);
      EXPECT_EQ(set.handle[2], -1);
      EXPECT_TRUE(sync.discarded().empty());
    } else {
      EXPECT_FALSE(sync.Pop(20 * kMs, &set));
      const std::vector<int> d(sync.discarded().begin(), sync.discarded().end());
      EXPECT_EQ(d, (std::vector<int>{100, 101}));
      EXPECT_EQ(sync.stats().dropped, 1u);
    }
    // Camera 2's frame arrives after the set has gone: late, given back.
    sync.ClearDiscarded();
    ASSERT_TRUE(sync.Add({2, 5, 0, 102}, 25 * kMs).ok());
    EXPECT_EQ(sync.stats().late, 1u);
    ASSERT_EQ(sync.discarded().size(), 1u);
    EXPECT_EQ(sync.discarded()[0], 102);
  }
}

TEST(FrameSetSync, TooFewCamerasIsDroppedEvenWhenPartial) {
  SyncOptions o;
  o.min_cameras = 2;
  o.max_wait_ns = 0;
  FrameSetSync sync = Make(o, 3);
  FrameSet set = sync.MakeFrameSet();
  ASSERT_TRUE(sync.Add({1, 7, 0, 9}, 0).ok());
  EXPECT_FALSE(sync.Pop(0, &set));
  EXPECT_EQ(sync.stats().dropped, 1u);
  ASSERT_EQ(sync.discarded().size(), 1u);
}

TEST(FrameSetSync, DuplicateFrameOfACameraIsDiscarded) {
  FrameSetSync sync = Make({}, 2);
  ASSERT_TRUE(sync.Add({0, 3, 0, 1}, 0).ok());
  ASSERT_TRUE(sync.Add({0, 3, 0, 2}, 0).ok());
  EXPECT_EQ(sync.stats().duplicates, 1u);
  ASSERT_EQ(sync.discarded().size(), 1u);
  EXPECT_EQ(sync.discarded()[0], 2);
}

TEST(FrameSetSync, SequenceOffsetsAlignCameras) {
  SyncOptions o;
  o.sequence_offset = {0, -1000};  // camera 1's counter started at 1000
  FrameSetSync sync = Make(o, 2);
  FrameSet set = sync.MakeFrameSet();
  ASSERT_TRUE(sync.Add({0, 4, 0, 1}, 0).ok());
  ASSERT_TRUE(sync.Add({1, 1004, 0, 2}, 0).ok());
  ASSERT_TRUE(sync.Pop(0, &set));
  EXPECT_EQ(set.key, 4);
  EXPECT_EQ(set.present, 2);
}

TEST(FrameSetSync, TimestampModeGroupsWithinTolerance) {
  SyncOptions o;
  o.mode = SyncMode::kTimestamp;
  o.tolerance_ns = 500'000;  // 0.5 ms
  FrameSetSync sync = Make(o, 3);
  FrameSet set = sync.MakeFrameSet();
  // 30 Hz, each camera's clock jittered by up to 0.2 ms; sequences unrelated.
  const int64_t period = 33'333'333;
  int handle = 0;
  for (int k = 0; k < 3; ++k) {
    for (int c = 0; c < 3; ++c) {
      const int64_t jitter = (c - 1) * 200'000;
      ASSERT_TRUE(
          sync.Add({c, static_cast<uint64_t>(77 * c + k), k * period + jitter, handle++}, 0).ok());
    }
  }
  for (int k = 0; k < 3; ++k) {
    ASSERT_TRUE(sync.Pop(0, &set)) << k;
    EXPECT_EQ(set.present, 3);
    EXPECT_EQ(set.timestamp_ns, k * period);
    for (int c = 0; c < 3; ++c) EXPECT_EQ(set.handle[c], 3 * k + c);
  }
  // Frames 1 ms apart are two instants, each alone below min_cameras.
  ASSERT_TRUE(sync.Add({0, 0, 3 * period, 50}, 0).ok());
  ASSERT_TRUE(sync.Add({1, 0, 3 * period + 1'000'000, 51}, 0).ok());
  EXPECT_FALSE(sync.Flush(&set));
  EXPECT_EQ(sync.stats().dropped, 2u);
  EXPECT_EQ(sync.discarded().size(), 2u);
}

TEST(FrameSetSync, FullSlotsEvictTheOldestSet) {
  SyncOptions o;
  o.max_pending = 2;
  o.max_wait_ns = 1000 * kMs;
  FrameSetSync sync = Make(o, 2);
  FrameSet set = sync.MakeFrameSet();
  ASSERT_TRUE(sync.Add({0, 1, 0, 1}, 0).ok());
  ASSERT_TRUE(sync.Add({0, 2, 0, 2}, 0).ok());
  ASSERT_TRUE(sync.Add({0, 3, 0, 3}, 0).ok());  // no slot: set 1 is evicted
  EXPECT_EQ(sync.stats().evicted, 1u);
  ASSERT_EQ(sync.discarded().size(), 1u);
  EXPECT_EQ(sync.discarded()[0], 1);
  sync.ClearDiscarded();
  ASSERT_TRUE(sync.Add({1, 2, 0, 4}, 0).ok());
  ASSERT_TRUE(sync.Pop(0, &set));
  EXPECT_EQ(set.key, 2);
  EXPECT_EQ(set.present, 2);
}

TEST(FrameSetSync, EveryFrameIsHandedOutOrDiscardedAndSetsAreOrdered) {
  // Random arrival order, losses and delays over 4 cameras: each frame's
  // handle comes back exactly once, sets leave in increasing key order.
  SyncOptions o;
  o.max_wait_ns = 5 * kMs;
  o.max_pending = 4;
  FrameSetSync sync = Make(o, 4);
  FrameSet set = sync.MakeFrameSet();
  std::mt19937_64 rng(11);
  std::bernoulli_distribution lost(0.1);
  std::uniform_int_distribution<int> delay(0, 3);
  struct Arrival {
    int64_t at;
    SyncFrame f;
  };
  std::vector<Arrival> arrivals;
  int handle = 0;
  int64_t last_arrival[4] = {};  // each camera delivers in order
  for (int k = 0; k < 400; ++k) {
    for (int c = 0; c < 4; ++c) {
      if (lost(rng)) continue;
      const int64_t at = std::max(last_arrival[c], k * kMs + delay(rng) * kMs);
      last_arrival[c] = at;
      arrivals.push_back({at, {c, static_cast<uint64_t>(k), k, handle++}});
    }
  }
  std::stable_sort(arrivals.begin(), arrivals.end(),
                   [](const Arrival& a, const Arrival& b) { return a.at < b.at; });
  std::multiset<int> returned;
  int64_t last_key = -1;
  auto drain = [&](int64_t now) {
    while (sync.Pop(now, &set)) {
      EXPECT_GT(set.key, last_key);
      last_key = set.key;
      for (int h : set.handle) {
        if (h >= 0) returned.insert(h);
      }
    }
    for (int h : sync.discarded()) returned.insert(h);
    sync.ClearDiscarded();
  };
  for (const Arrival& a : arrivals) {
    ASSERT_TRUE(sync.Add(a.f, a.at).ok());
    drain(a.at);
  }
  while (sync.Flush(&set)) {
    EXPECT_GT(set.key, last_key);
    last_key = set.key;
    for (int h : set.handle) {
      if (h >= 0) returned.insert(h);
    }
  }
  for (int h : sync.discarded()) returned.insert(h);
  ASSERT_EQ(returned.size(), arrivals.size());
  for (const Arrival& a : arrivals) EXPECT_EQ(returned.count(a.f.handle), 1u) << a.f.handle;
  // With 10 % of the frames lost, 0.9^4 of the sets are complete (262 of
  // 400 expected); none is closed before its frames could arrive.
  const SyncStats& s = sync.stats();
  EXPECT_GT(s.complete, 230u);
  EXPECT_GT(s.partial, 90u);
  EXPECT_EQ(s.complete + s.partial + s.dropped, 400u);
}

TEST(FrameSetSync, RestartedCounterIsRealignedByTime) {
  // Three cameras at 30 Hz; camera 2 is power-cycled before instant 10 and
  // counts from 0 again. Its first restart_after - 1 frames are late; the
  // next is placed by its capture time and the rest follow.
  SyncOptions o;
  o.max_wait_ns = 5 * kMs;
  o.restart_after = 3;
  FrameSetSync sync = Make(o, 3);
  FrameSet set = sync.MakeFrameSet();
  const int64_t period = 33'333'333;
  std::vector<int> present;
  int handle = 0;
  for (int k = 0; k < 20; ++k) {
    const int64_t now = k * period;
    for (int c = 0; c < 3; ++c) {
      const uint64_t sequence = c == 2 && k >= 10 ? k - 10 : k;
      ASSERT_TRUE(sync.Add({c, sequence, now + c * 1000, handle++}, now).ok());
    }
    while (sync.Pop(now + period / 2, &set)) present.push_back(set.present);
    sync.ClearDiscarded();
  }
  while (sync.Flush(&set)) present.push_back(set.present);
  ASSERT_EQ(present.size(), 20u);
  for (int k = 0; k < 20; ++k) {
    EXPECT_EQ(present[k], k == 10 || k == 11 ? 2 : 3) << "instant " << k;
  }
  EXPECT_EQ(sync.stats().restarts, 1u);
  EXPECT_EQ(sync.stats().late, 2u);
}

TEST(FrameSetSync, ClockOffsetsOfTheCamerasAreEstimated) {
  // Camera 1's timestamps run 200 us late, camera 0's and 2's are right:
  // against the mean of each set, 1 is +133 us and the others -67 us.
  SyncOptions o;
  o.mode = SyncMode::kTimestamp;
  o.tolerance_ns = 1'000'000;
  FrameSetSync sync = Make(o, 3);
  FrameSet set = sync.MakeFrameSet();
  std::mt19937_64 rng(4);
  std::normal_distribution<double> jitter(0, 5000);  // 5 us
  int handle = 0;
  for (int k = 0; k < 200; ++k) {
    for (int c = 0; c < 3; ++c) {
      const int64_t ts =
          k * 33'333'333LL + (c == 1 ? 200'000 : 0) + static_cast<int64_t>(jitter(rng));
      ASSERT_TRUE(sync.Add({c, 0, ts, handle++}, 0).ok());
    }
    ASSERT_TRUE(sync.Pop(0, &set));
  }
  const std::vector<double>& offset = sync.stats().clock_offset_ns;
  ASSERT_EQ(offset.size(), 3u);
  EXPECT_NEAR(offset[0], -66'667, 5000);
  EXPECT_NEAR(offset[1], 133'333, 5000);
  EXPECT_NEAR(offset[2], -66'667, 5000);
}

TEST(FrameSetSync, AddAndPopAllocateNothing) {
  FrameSetSync sync = Make({}, 4);
  FrameSet set = sync.MakeFrameSet();
  int handle = 0;
  test_support::AllocationScope allocations;
  for (int k = 0; k < 100; ++k) {
    for (int c = 0; c < 4; ++c) {
      ASSERT_TRUE(sync.Add({c, static_cast<uint64_t>(k), 0, handle++}, 0).ok());
    }
    ASSERT_TRUE(sync.Pop(0, &set));
    sync.ClearDiscarded();
  }
  EXPECT_EQ(allocations.count(), 0);
}

// A camera that sends nothing for absent_after sets is absent: the next
// sets wait absent_wait for it, not max_wait; its first frame back joins
// its set and the sets wait for it fully again. With absent_after 0 (replay)
// every set waits the whole max_wait.
TEST(FrameSetSync, AbsentCameraIsNotWaitedForAndRejoinsWithItsNextFrame) {
  for (int absent_after : {2, 0}) {
    SyncOptions o;
    o.max_wait_ns = 20 * kMs;
    o.absent_after = absent_after;
    o.absent_wait_ns = 5 * kMs;
    FrameSetSync sync = Make(o, 3);
    FrameSet set = sync.MakeFrameSet();
    int handle = 0;
    // Sets 0-4 at 100 ms intervals; camera 2 sends nothing in sets 0-2.
    // Returns the time the set left at (-1: not by 20 ms).
    auto play = [&](uint64_t k, bool camera2, int64_t camera2_at) -> int64_t {
      const int64_t t0 = static_cast<int64_t>(k) * 100 * kMs;
      EXPECT_TRUE(sync.Add({0, k, 0, handle++}, t0).ok());
      EXPECT_TRUE(sync.Add({1, k, 0, handle++}, t0).ok());
      for (int64_t t = t0; t <= t0 + 20 * kMs; t += kMs / 2) {
        if (camera2 && t == t0 + camera2_at) {
          EXPECT_TRUE(sync.Add({2, k, 0, handle++}, t).ok());
        }
        if (sync.Pop(t, &set)) {
          EXPECT_EQ(set.sequence, k);
          EXPECT_EQ(set.present, camera2 && t >= t0 + camera2_at ? 3 : 2) << k;
          return t - t0;
        }
      }
      return -1;
    };
    EXPECT_EQ(play(0, false, 0), 20 * kMs);
    EXPECT_EQ(play(1, false, 0), 20 * kMs);
    EXPECT_EQ(sync.absent(2), absent_after == 2);
    EXPECT_EQ(sync.stats().absences, absent_after == 2 ? 1u : 0u);
    EXPECT_EQ(play(2, false, 0), absent_after == 2 ? 5 * kMs : 20 * kMs);
    // Back, 3 ms after the others: its frame is in the set, which leaves then.
    EXPECT_EQ(play(3, true, 3 * kMs), 3 * kMs);
    EXPECT_FALSE(sync.absent(2));
    // Missing once: waited for the whole max_wait again.
    EXPECT_EQ(play(4, false, 0), 20 * kMs);
    EXPECT_EQ(sync.stats().partial, 4u);
    EXPECT_EQ(sync.stats().complete, 1u);
  }
}

TEST(FrameSetSync, InvalidOptionsAreNamed) {
  SyncOptions o;
  o.min_cameras = 5;
  auto sync = FrameSetSync::Create(o, 4);
  ASSERT_FALSE(sync.ok());
  EXPECT_EQ(sync.error().message, "sync: min_cameras must be 1..4, got 5");
  o.min_cameras = 2;
  o.absent_wait_ns = -1;
  EXPECT_EQ(FrameSetSync::Create(o, 4).error().message,
            "sync: absent_wait must not be negative, got -1 ns");
}

}  // namespace
}  // namespace sepadj
