// The two latest-value mailboxes: SeqlockMailbox (many readers) and TripleBuffer (one reader).
#include <gtest/gtest.h>

#include <atomic>
#include <cstdint>
#include <thread>

#include "contourd/rt/seqlock_mailbox.hpp"
#include "contourd/rt/triple_buffer.hpp"

using contourd::rt::SeqlockMailbox;
using contourd::rt::TripleBuffer;

namespace {

// Larger than one word, so a torn copy would show as a pair that does not match.
struct Pair {
  std::uint64_t a = 0;
  char pad[200] = {};
  std::uint64_t b = 0;
};

TEST(SeqlockMailbox, ReadersNeverSeeATornValue) {
  SeqlockMailbox<Pair> box;
  std::atomic<bool> stop{false};
  std::thread writer([&] {
    Pair p;
    for (std::uint64_t i = 1; !stop.load(); ++i) {
      p.a = i;
      p.b = i * 3;
      box.publish(p);
    }
  });
  std::uint64_t last = 0;
  for (int i = 0; i < 200000; ++i) {
    const Pair p = box.read();
    ASSERT_EQ(p.b, p.a * 3);
    ASSERT_GE(p.a, last);
    last = p.a;
  }
  stop = true;
  writer.join();
}

TEST(SeqlockMailbox, ReadsAValueInitialisedStateBeforeAnyPublish) {
  const SeqlockMailbox<Pair> box;
  const Pair p = box.read();
  EXPECT_EQ(p.a, 0U);
  EXPECT_EQ(p.b, 0U);
}

TEST(SeqlockMailbox, ReadsTheLastPublishedValueAgainAndAgain) {
  SeqlockMailbox<int> box;
  box.publish(1);
  box.publish(2);
  EXPECT_EQ(box.read(), 2);
  EXPECT_EQ(box.read(), 2);
}

TEST(TripleBuffer, TakesNothingBeforeTheFirstPublish) {
  TripleBuffer<int> buffer;
  int out = 42;
  EXPECT_FALSE(buffer.take(out));
  EXPECT_EQ(out, 42);
}

TEST(TripleBuffer, TheLatestPublishedValueWins) {
  TripleBuffer<int> buffer;
  buffer.publish(1);
  buffer.publish(2);
  buffer.publish(3);
  int out = 0;
  ASSERT_TRUE(buffer.take(out));
  EXPECT_EQ(out, 3);
}

TEST(TripleBuffer, TakesEachPublishedValueOnlyOnce) {
  TripleBuffer<int> buffer;
  buffer.publish(5);
  int out = 0;
  ASSERT_TRUE(buffer.take(out));
  out = 0;
  EXPECT_FALSE(buffer.take(out));
  EXPECT_EQ(out, 0);
  buffer.publish(6);
  ASSERT_TRUE(buffer.take(out));
  EXPECT_EQ(out, 6);
}

TEST(TripleBuffer, TheConsumerSeesWholeValuesInPublishOrderAcrossThreads) {
  TripleBuffer<Pair> buffer;
  constexpr std::uint64_t kLast = 200000;
  std::thread producer([&] {
    Pair p;
    for (std::uint64_t i = 1; i <= kLast; ++i) {
      p.a = i;
      p.b = i * 3;
      buffer.publish(p);
    }
  });
  std::uint64_t last = 0;
  Pair p;
  while (last < kLast) {
    if (!buffer.take(p)) continue;
    ASSERT_EQ(p.b, p.a * 3);
    ASSERT_GT(p.a, last);  // never an older value, never the same one twice
    last = p.a;
  }
  producer.join();
  EXPECT_FALSE(buffer.take(p));
}

}  // namespace
