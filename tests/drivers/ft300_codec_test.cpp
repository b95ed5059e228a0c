// Modbus RTU and FT 300 stream codec against frames from vendor documents:
// - docs/protocols.md §3 (Robotiq FT 300 manual, vendor driver rq_sensor_com.cpp);
// - Robotiq 2-Finger Adaptive Gripper 200 manual p.60 (same Modbus RTU stack, slave 9):
//   FC03 request 09 03 07 D0 00 03 04 0E, reply 09 03 06 39 00 00 FF 0E 0A F7 8B,
//   FC16 echo 09 10 03 E8 00 03 01 30 (manualshive.com/en/manual/robotiq/
//   2-finger-adaptive-robot-gripper-200/1471359?page=60);
// - Bender isoGEN523 manual §7.3.1: exception reply 03 83 04 E1 33
//   (manualshive.com/en/manual/bender/b91016330/b91016330_manual_2731587-30.html).

#include <gtest/gtest.h>

#include <array>
#include <cstdint>
#include <random>
#include <vector>

#include "contourd/drivers/ft300/modbus_rtu.hpp"
#include "contourd/drivers/ft300/stream.hpp"

namespace mb = contourd::drivers::modbus;
namespace ft = contourd::drivers::ft300;
using Bytes = std::vector<std::uint8_t>;

namespace {

Bytes take(const std::array<std::uint8_t, 256>& buf, std::size_t n) {
  return Bytes(buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(n));
}

const Bytes kStreamFrame = {0x20, 0x4E, 0x64, 0x00, 0x06, 0xFF, 0xE8, 0x03,
                            0x64, 0x00, 0xCE, 0xFF, 0x00, 0x00, 0x8C, 0x19};

std::vector<ft::StreamFrame> parse_all(ft::StreamParser& p, const Bytes& in) {
  std::vector<ft::StreamFrame> got;
  std::span<const std::uint8_t> rest(in);
  while (!rest.empty()) {
    rest = rest.subspan(p.feed(rest));
    ft::StreamFrame f;
    while (p.next(f)) got.push_back(f);
  }
  return got;
}

}  // namespace

TEST(ModbusRtu, ReadRequestsMatchTheFt300Manual) {
  std::array<std::uint8_t, 256> buf{};
  EXPECT_EQ(take(buf, mb::build_read_request(ft::kSlaveId, ft::kRegForceX, 1, buf)),
            (Bytes{0x09, 0x03, 0x00, 0xB4, 0x00, 0x01, 0xC5, 0x64}));
  EXPECT_EQ(take(buf, mb::build_read_request(ft::kSlaveId, ft::kRegForceX, 6, buf)),
            (Bytes{0x09, 0x03, 0x00, 0xB4, 0x00, 0x06, 0x84, 0xA6}));
  EXPECT_EQ(take(buf, mb::build_read_request(9, 0x07D0, 3, buf)),
            (Bytes{0x09, 0x03, 0x07, 0xD0, 0x00, 0x03, 0x04, 0x0E}));
}

TEST(ModbusRtu, RefusesRegisterCountsOutsideTheSpec) {
  std::array<std::uint8_t, 256> buf{};
  EXPECT_EQ(mb::build_read_request(9, 0, 0, buf), 0u);
  EXPECT_EQ(mb::build_read_request(9, 0, 126, buf), 0u);
  EXPECT_EQ(mb::build_write_request(9, 0, {}, buf), 0u);
}

TEST(ModbusRtu, StreamStartAndItsEchoMatchTheNotes) {
  std::array<std::uint8_t, 256> buf{};
  EXPECT_EQ(take(buf, ft::build_stream_start(buf)),
            (Bytes{0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x02, 0x02, 0x00, 0xCD, 0xCA}));
  const Bytes echo = {0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x21, 0x52};
  const auto r = mb::decode_write_echo(echo, ft::kSlaveId, ft::kRegStreamControl, 1);
  EXPECT_EQ(r.status, mb::ReplyStatus::kOk);
  EXPECT_EQ(r.frame_bytes, 8u);
  EXPECT_EQ(take(buf, mb::build_write_echo(9, 410, 1, buf)), echo);
}

TEST(ModbusRtu, DecodesTheGripperManualReadReply) {
  const Bytes reply = {0x09, 0x03, 0x06, 0x39, 0x00, 0x00, 0xFF, 0x0E, 0x0A, 0xF7, 0x8B};
  std::array<std::uint16_t, 3> v{};
  const auto r = mb::decode_read_reply(reply, 9, 3, v);
  ASSERT_EQ(r.status, mb::ReplyStatus::kOk);
  EXPECT_EQ(r.frame_bytes, reply.size());
  EXPECT_EQ(v[0], 0x3900);
  EXPECT_EQ(v[1], 0x00FF);
  EXPECT_EQ(v[2], 0x0E0A);
  std::array<std::uint8_t, 256> buf{};
  EXPECT_EQ(take(buf, mb::build_read_reply(9, v, buf)), reply);
}

TEST(ModbusRtu, DecodesTheGripperManualWriteEcho) {
  const Bytes echo = {0x09, 0x10, 0x03, 0xE8, 0x00, 0x03, 0x01, 0x30};
  EXPECT_EQ(mb::decode_write_echo(echo, 9, 0x03E8, 3).status, mb::ReplyStatus::kOk);
  EXPECT_EQ(mb::decode_write_echo(echo, 9, 0x03E8, 2).status, mb::ReplyStatus::kBadLength);
}

TEST(ModbusRtu, DecodesAnExceptionReplyWithItsMeaning) {
  const Bytes exc = {0x03, 0x83, 0x04, 0xE1, 0x33};
  std::array<std::uint16_t, 2> v{};
  const auto r = mb::decode_read_reply(exc, 3, 2, v);
  EXPECT_EQ(r.status, mb::ReplyStatus::kException);
  EXPECT_EQ(r.exception_code, 0x04);
  EXPECT_EQ(r.frame_bytes, 5u);
  EXPECT_STREQ(mb::exception_meaning(r.exception_code), "server device failure");
  EXPECT_STREQ(mb::exception_meaning(0x02), "illegal data address");
  std::array<std::uint8_t, 256> buf{};
  EXPECT_EQ(take(buf, mb::build_exception(3, 0x03, 0x04, buf)), exc);
}

TEST(ModbusRtu, ReportsTruncationBadCrcAndWrongPeers) {
  const Bytes reply = {0x09, 0x03, 0x06, 0x39, 0x00, 0x00, 0xFF, 0x0E, 0x0A, 0xF7, 0x8B};
  std::array<std::uint16_t, 3> v{};
  EXPECT_EQ(mb::decode_read_reply(std::span(reply).first(2), 9, 3, v).status,
            mb::ReplyStatus::kIncomplete);
  EXPECT_EQ(mb::decode_read_reply(std::span(reply).first(10), 9, 3, v).status,
            mb::ReplyStatus::kIncomplete);
  Bytes bad = reply;
  bad[4] ^= 0x40;
  EXPECT_EQ(mb::decode_read_reply(bad, 9, 3, v).status, mb::ReplyStatus::kBadCrc);
  EXPECT_EQ(mb::decode_read_reply(reply, 8, 3, v).status, mb::ReplyStatus::kWrongSlave);
  EXPECT_EQ(mb::decode_read_reply(reply, 9, 2, v).status, mb::ReplyStatus::kBadLength);
  const Bytes echo = {0x09, 0x10, 0x03, 0xE8, 0x00, 0x03, 0x01, 0x30};
  EXPECT_EQ(mb::decode_read_reply(echo, 9, 3, v).status, mb::ReplyStatus::kWrongFunction);
}

TEST(ModbusRtu, TellsTheReplySizeFromItsFirstBytes) {
  EXPECT_EQ(mb::reply_size(Bytes{0x09, 0x03}), 0u);
  EXPECT_EQ(mb::reply_size(Bytes{0x09, 0x03, 0x0C}), 17u);
  EXPECT_EQ(mb::reply_size(Bytes{0x09, 0x10, 0x01}), 8u);
  EXPECT_EQ(mb::reply_size(Bytes{0x09, 0x90, 0x02}), 5u);
  bool unknown = false;
  EXPECT_EQ(mb::reply_size(Bytes{0x09, 0x2B, 0x00}, &unknown), 0u);
  EXPECT_TRUE(unknown);
}

TEST(ModbusRtu, DecodesRequestsOnTheServerSide) {
  const Bytes start = {0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x02, 0x02, 0x00, 0xCD, 0xCA};
  mb::Request req;
  ASSERT_EQ(mb::decode_request(start, req), mb::ReplyStatus::kOk);
  EXPECT_EQ(req.slave, 9);
  EXPECT_EQ(req.function, 0x10);
  EXPECT_EQ(req.address, 410);
  EXPECT_EQ(req.count, 1);
  ASSERT_EQ(req.values.size(), 2u);
  EXPECT_EQ(req.values[0], 0x02);
  EXPECT_EQ(req.values[1], 0x00);
  const Bytes read = {0x09, 0x03, 0x00, 0xB4, 0x00, 0x06, 0x84, 0xA6};
  ASSERT_EQ(mb::decode_request(read, req), mb::ReplyStatus::kOk);
  EXPECT_EQ(req.address, 180);
  EXPECT_EQ(req.count, 6);
  EXPECT_EQ(mb::decode_request(std::span(start).first(7), req), mb::ReplyStatus::kIncomplete);
}

TEST(Ft300Stream, DecodesTheFrameVectorAndScalesIt) {
  ft::StreamParser p;
  const auto got = parse_all(p, kStreamFrame);
  ASSERT_EQ(got.size(), 1u);
  const auto w = ft::to_wrench(got[0].counts);
  EXPECT_DOUBLE_EQ(w.fx_n, 1.00);
  EXPECT_DOUBLE_EQ(w.fy_n, -2.50);
  EXPECT_DOUBLE_EQ(w.fz_n, 10.00);
  EXPECT_DOUBLE_EQ(w.mx_nm, 0.100);
  EXPECT_DOUBLE_EQ(w.my_nm, -0.050);
  EXPECT_DOUBLE_EQ(w.mz_nm, 0.0);
  EXPECT_EQ(p.dropped_bytes(), 0u);
  std::array<std::uint8_t, 16> out{};
  ASSERT_EQ(ft::build_stream_frame(got[0], out), 16u);
  EXPECT_TRUE(std::equal(out.begin(), out.end(), kStreamFrame.begin()));
}

TEST(Ft300Stream, ResynchronisesAfterGarbageAndCountsTheDrop) {
  ft::StreamParser p;
  Bytes in = {0x01, 0x20, 0x20, 0x4E, 0x00};  // a false header among the garbage
  in.insert(in.end(), kStreamFrame.begin(), kStreamFrame.end());
  in.insert(in.end(), {0xFF, 0xFF, 0x20});
  in.insert(in.end(), kStreamFrame.begin(), kStreamFrame.end());
  const auto got = parse_all(p, in);
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(p.dropped_bytes(), 8u);
  EXPECT_GE(p.crc_errors(), 1u);
}

TEST(Ft300Stream, RecoversFromALostByteInsideAFrame) {
  ft::StreamParser p;
  Bytes in;
  for (int i = 0; i < 3; ++i) in.insert(in.end(), kStreamFrame.begin(), kStreamFrame.end());
  in.erase(in.begin() + 16 + 7);  // second frame loses a byte
  const auto got = parse_all(p, in);
  EXPECT_EQ(got.size(), 2u);
  EXPECT_EQ(p.dropped_bytes(), 15u);
}

TEST(Ft300Stream, RejectsACorruptedFrame) {
  ft::StreamParser p;
  Bytes in = kStreamFrame;
  in[6] ^= 0x10;
  EXPECT_TRUE(parse_all(p, in).empty());
  EXPECT_EQ(p.crc_errors(), 1u);
  EXPECT_EQ(p.dropped_bytes(), 16u);
}

TEST(Ft300Stream, HandlesFramesSplitAcrossReads) {
  std::mt19937 rng(77);
  Bytes stream;
  for (int i = 0; i < 40; ++i)
    stream.insert(stream.end(), kStreamFrame.begin(), kStreamFrame.end());
  ft::StreamParser p;
  std::size_t frames = 0;
  std::size_t pos = 0;
  while (pos < stream.size()) {
    const std::size_t n = std::min<std::size_t>(1 + rng() % 20, stream.size() - pos);
    std::span<const std::uint8_t> chunk(stream.data() + pos, n);
    while (!chunk.empty()) {
      chunk = chunk.subspan(p.feed(chunk));
      ft::StreamFrame f;
      while (p.next(f)) ++frames;
    }
    pos += n;
  }
  EXPECT_EQ(frames, 40u);
  EXPECT_EQ(p.dropped_bytes(), 0u);
}

TEST(Ft300Stream, StopIsABurstOfFf) {
  std::array<std::uint8_t, 64> buf{};
  ASSERT_EQ(ft::build_stream_stop(buf), ft::kStopBurstBytes);
  EXPECT_TRUE(std::all_of(buf.begin(), buf.begin() + 50, [](auto b) { return b == 0xFF; }));
  EXPECT_EQ(buf[50], 0);
}
