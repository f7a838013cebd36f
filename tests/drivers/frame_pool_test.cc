// FramePool and Frame: buffers are lent and returned, never copied, and a
// steady stream of frames allocates nothing.
#include "drivers/frame_pool.h"

#include <gtest/gtest.h>

#include <utility>
#include <vector>

#include "tests/support/allocation_counter.h"

namespace sepadj::drivers {
namespace {

TEST(FramePool, LendsEveryBufferOnceAndTakesThemBack) {
  auto pool = FramePool::Create(3, 100);
  ASSERT_TRUE(pool.ok());
  FramePool& p = **pool;
  EXPECT_EQ(p.buffer_bytes(), 128u);  // rounded to 64
  std::vector<Frame> held;
  for (int i = 0; i < 3; ++i) {
    held.push_back(p.Acquire());
    ASSERT_TRUE(held.back().valid());
  }
  EXPECT_NE(held[0].mutable_data(), held[1].mutable_data());
  EXPECT_EQ(reinterpret_cast<uintptr_t>(held[0].mutable_data()) % 64, 0u);
  EXPECT_FALSE(p.Acquire().valid());  // exhausted
  EXPECT_EQ(p.available(), 0);
  held[1].Release();
  EXPECT_EQ(p.available(), 1);
  Frame again = p.Acquire();
  ASSERT_TRUE(again.valid());
  held.clear();
  EXPECT_EQ(p.available(), 2);
}

TEST(FramePool, RefusesImpossibleSizes) {
  EXPECT_FALSE(FramePool::Create(0, 10).ok());
  EXPECT_FALSE(FramePool::Create(65, 10).ok());
  EXPECT_FALSE(FramePool::Create(2, 0).ok());
}

TEST(Frame, MovingTransfersTheBufferWithoutCopy) {
  auto pool = FramePool::Create(2, 64);
  ASSERT_TRUE(pool.ok());
  Frame a = (*pool)->Acquire();
  std::byte* data = a.mutable_data();
  a.width = 8;
  a.height = 8;
  a.stride_bytes = 8;
  a.sequence = 42;
  Frame b = std::move(a);
  EXPECT_FALSE(a.valid());  // NOLINT(bugprone-use-after-move): the point of the test
  ASSERT_TRUE(b.valid());
  EXPECT_EQ(b.mutable_data(), data);
  EXPECT_EQ(b.sequence, 42u);
  EXPECT_EQ(b.bytes().size(), 64u);
  EXPECT_EQ((*pool)->available(), 1);
  b = Frame();
  EXPECT_EQ((*pool)->available(), 2);
}

TEST(FramePool, SteadyStateAcquireAndReleaseAllocateNothing) {
  auto pool = FramePool::Create(4, 1 << 20);
  ASSERT_TRUE(pool.ok());
  FramePool& p = **pool;
  test_support::AllocationScope scope;
  for (int i = 0; i < 1000; ++i) {
    Frame f = p.Acquire();
    ASSERT_TRUE(f.valid());
    f.mutable_data()[0] = std::byte{1};
    Frame moved = std::move(f);
  }
  EXPECT_EQ(scope.count(), 0);
}

}  // namespace
}  // namespace sepadj::drivers
