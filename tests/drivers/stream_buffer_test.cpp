// bytes::StreamBuffer: the fixed reassembly buffer under the Dynamixel and FT 300 parsers.
#include <gtest/gtest.h>

#include <array>
#include <cstdint>
#include <vector>

#include "contourd/drivers/bytes.hpp"

namespace {

using contourd::drivers::bytes::StreamBuffer;

std::vector<std::uint8_t> unread(const StreamBuffer<8>& b) {
  const auto u = b.unread();
  return {u.begin(), u.end()};
}

TEST(StreamBufferTest, FeedAppendsAndReportsWhatItTook) {
  StreamBuffer<8> b;
  const std::array<std::uint8_t, 3> in{1, 2, 3};
  EXPECT_EQ(b.feed(in), 3u);
  EXPECT_EQ(b.size(), 3u);
  EXPECT_EQ(unread(b), (std::vector<std::uint8_t>{1, 2, 3}));
}

TEST(StreamBufferTest, FeedTakesOnlyWhatFitsWhenFull) {
  StreamBuffer<8> b;
  const std::array<std::uint8_t, 10> in{0, 1, 2, 3, 4, 5, 6, 7, 8, 9};
  EXPECT_EQ(b.feed(in), 8u);
  EXPECT_EQ(b.feed(in), 0u);
  EXPECT_EQ(b.size(), StreamBuffer<8>::capacity());
}

TEST(StreamBufferTest, ConsumedBytesMakeRoomAtTheNextFeedAndUnreadBytesMoveToTheFront) {
  StreamBuffer<8> b;
  const std::array<std::uint8_t, 8> first{1, 2, 3, 4, 5, 6, 7, 8};
  ASSERT_EQ(b.feed(first), 8u);
  b.consume(5);
  EXPECT_EQ(unread(b), (std::vector<std::uint8_t>{6, 7, 8}));
  const std::array<std::uint8_t, 6> second{9, 10, 11, 12, 13, 14};
  EXPECT_EQ(b.feed(second), 5u);
  EXPECT_EQ(unread(b), (std::vector<std::uint8_t>{6, 7, 8, 9, 10, 11, 12, 13}));
}

TEST(StreamBufferTest, ClearForgetsTheUnreadBytesAndSaysHowMany) {
  StreamBuffer<8> b;
  const std::array<std::uint8_t, 4> in{1, 2, 3, 4};
  (void)b.feed(in);
  b.consume(1);
  EXPECT_EQ(b.clear(), 3u);
  EXPECT_EQ(b.size(), 0u);
  EXPECT_EQ(b.feed(in), 4u);
}

}  // namespace
