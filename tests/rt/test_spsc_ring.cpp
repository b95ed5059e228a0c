// SpscRing: order across threads, full and empty, wrap-around of the indices.
#include <gtest/gtest.h>

#include <cstdint>
#include <thread>

#include "contourd/rt/spsc_ring.hpp"

using contourd::rt::SpscRing;

namespace {

TEST(SpscRing, DeliversEverythingInOrderAcrossThreads) {
  SpscRing<std::uint64_t> ring(64);
  constexpr std::uint64_t kN = 200000;
  std::thread producer([&] {
    for (std::uint64_t i = 0; i < kN;)
      if (ring.try_push(i)) ++i;
  });
  std::uint64_t expect = 0, v = 0;
  while (expect < kN)
    if (ring.try_pop(v)) {
      ASSERT_EQ(v, expect++);
    }
  producer.join();
  EXPECT_FALSE(ring.try_pop(v));
}

TEST(SpscRing, RefusesWhenFull) {
  SpscRing<int> ring(4);
  for (int i = 0; i < 4; ++i) EXPECT_TRUE(ring.try_push(i));
  EXPECT_FALSE(ring.try_push(9));
}

TEST(SpscRing, RoundsTheCapacityUpToAPowerOfTwo) {
  EXPECT_EQ(SpscRing<int>(0).capacity(), 2U);
  EXPECT_EQ(SpscRing<int>(3).capacity(), 4U);
  EXPECT_EQ(SpscRing<int>(64).capacity(), 64U);
  EXPECT_EQ(SpscRing<int>(65).capacity(), 128U);
}

TEST(SpscRing, PopsNothingWhenEmptyAndLeavesTheOutputAlone) {
  SpscRing<int> ring(4);
  int out = 42;
  EXPECT_FALSE(ring.try_pop(out));
  EXPECT_EQ(out, 42);
  EXPECT_EQ(ring.size_approx(), 0U);
  ASSERT_TRUE(ring.try_push(7));
  EXPECT_TRUE(ring.try_pop(out));
  EXPECT_EQ(out, 7);
  EXPECT_FALSE(ring.try_pop(out));
}

TEST(SpscRing, TakesPushesAgainOnceAFullRingIsDrained) {
  SpscRing<int> ring(4);
  for (int i = 0; i < 4; ++i) ASSERT_TRUE(ring.try_push(i));
  EXPECT_EQ(ring.size_approx(), 4U);
  int out = 0;
  ASSERT_TRUE(ring.try_pop(out));
  EXPECT_EQ(out, 0);
  EXPECT_TRUE(ring.try_push(4));
  EXPECT_FALSE(ring.try_push(5));
}

TEST(SpscRing, KeepsOrderWhileTheIndicesWrapManyTimes) {
  SpscRing<int> ring(4);
  int next_in = 0, next_out = 0, out = 0;
  // Three in, three out, a thousand times: every slot is reused and the head passes the tail's
  // old positions again and again.
  for (int round = 0; round < 1000; ++round) {
    for (int k = 0; k < 3; ++k) ASSERT_TRUE(ring.try_push(next_in++));
    for (int k = 0; k < 3; ++k) {
      ASSERT_TRUE(ring.try_pop(out));
      ASSERT_EQ(out, next_out++);
    }
    ASSERT_EQ(ring.size_approx(), 0U);
  }
}

}  // namespace
