// Unit tests of the API's varint32 length-delimited framing (contour/v1/framing.hpp).
#include <gtest/gtest.h>

#include <random>
#include <string>
#include <vector>

#include "contour/v1/api.pb.h"
#include "contour/v1/framing.hpp"

namespace {

using contourd::wire::append_varint32;
using contourd::wire::encode_frame;
using contourd::wire::FrameDecoder;

TEST(Framing, SplitsFramesFedInRandomPieces) {
  std::mt19937 rng(42);
  std::string stream;
  std::vector<std::string> sent;
  for (int i = 0; i < 300; ++i) {
    std::string payload(std::uniform_int_distribution<int>(0, 40000)(rng), '\0');
    for (auto& ch : payload) ch = static_cast<char>(rng());
    append_varint32(stream, static_cast<std::uint32_t>(payload.size()));
    stream += payload;
    sent.push_back(std::move(payload));
  }
  FrameDecoder d(1 << 20);
  std::vector<std::string> got;
  std::size_t pos = 0;
  while (pos < stream.size()) {
    const std::size_t n = std::min<std::size_t>(stream.size() - pos,
                                                std::uniform_int_distribution<int>(1, 9000)(rng));
    d.append(stream.data() + pos, n);
    pos += n;
    for (;;) {
      const auto r = d.next();
      if (r == FrameDecoder::Result::kNeedMore) break;
      ASSERT_EQ(r, FrameDecoder::Result::kFrame);
      got.emplace_back(d.frame());
    }
  }
  EXPECT_EQ(got, sent);
  EXPECT_EQ(d.buffered(), 0U);
}

TEST(Framing, RejectsOversizedAndInvalidPrefixes) {
  FrameDecoder d(1000);
  std::string s;
  append_varint32(s, 1001);
  d.append(s.data(), s.size());
  EXPECT_EQ(d.next(), FrameDecoder::Result::kTooLarge);
  EXPECT_EQ(d.declared_size(), 1001U);
  FrameDecoder bad(1000);
  const char junk[] = {'\xff', '\xff', '\xff', '\xff', '\xff', '\x01'};
  bad.append(junk, sizeof junk);
  EXPECT_EQ(bad.next(), FrameDecoder::Result::kBadPrefix);
  FrameDecoder partial(1000);
  partial.append(junk, 3);
  EXPECT_EQ(partial.next(), FrameDecoder::Result::kNeedMore);
}

TEST(Framing, EmptyFrameIsAFrame) {
  FrameDecoder d(10);
  const char zero = 0;
  d.append(&zero, 1);
  EXPECT_EQ(d.next(), FrameDecoder::Result::kFrame);
  EXPECT_TRUE(d.frame().empty());
}

TEST(Framing, AnEncodedMessageDecodesToTheSameMessage) {
  contour::v1::Request req;
  req.set_request_id(77);
  req.mutable_start_trace()->set_name("part A");
  const std::string bytes = encode_frame(req);
  FrameDecoder d(1 << 20);
  d.append(bytes.data(), bytes.size());
  ASSERT_EQ(d.next(), FrameDecoder::Result::kFrame);
  contour::v1::Request back;
  ASSERT_TRUE(back.ParseFromArray(d.frame().data(), static_cast<int>(d.frame().size())));
  EXPECT_EQ(back.request_id(), 77U);
  EXPECT_EQ(back.start_trace().name(), "part A");
  EXPECT_EQ(d.buffered(), 0U);
}

TEST(Framing, VarintsUseSevenBitsPerByteLeastSignificantFirst) {
  std::string s;
  append_varint32(s, 0);
  append_varint32(s, 127);
  append_varint32(s, 300);
  append_varint32(s, 0xFFFFFFFFU);
  EXPECT_EQ(s, std::string("\x00\x7f\xac\x02\xff\xff\xff\xff\x0f", 9));
}

TEST(Framing, ATruncatedFrameWaitsForItsRestAndSaysHowLongItIs) {
  std::string s;
  append_varint32(s, 10);
  s += "abcd";
  FrameDecoder d(100);
  d.append(s.data(), s.size());
  EXPECT_EQ(d.next(), FrameDecoder::Result::kNeedMore);
  EXPECT_EQ(d.pending_size(), 10U);
  EXPECT_EQ(d.buffered(), 5U);
  d.append("efghij", 6);
  ASSERT_EQ(d.next(), FrameDecoder::Result::kFrame);
  EXPECT_EQ(d.frame(), "abcdefghij");
}

TEST(Framing, AFifthPrefixByteAbove32BitsIsABadPrefix) {
  FrameDecoder d(1000);
  const char big[] = {'\xff', '\xff', '\xff', '\xff', '\x7f'};  // 35 bits
  d.append(big, sizeof big);
  EXPECT_EQ(d.next(), FrameDecoder::Result::kBadPrefix);
}

TEST(Framing, AFrameOfExactlyTheLimitIsAccepted) {
  std::string s;
  append_varint32(s, 1000);
  s += std::string(1000, 'x');
  FrameDecoder d(1000);
  d.append(s.data(), s.size());
  EXPECT_EQ(d.next(), FrameDecoder::Result::kFrame);
  EXPECT_EQ(d.frame().size(), 1000U);
}

}  // namespace
