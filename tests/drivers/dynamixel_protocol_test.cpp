// Dynamixel Protocol 2.0 codec against the byte sequences in docs/protocols.md §1
// (ROBOTIS e-Manual "Protocol 2.0" examples; the generated ones there were checked with an
// independent CRC). None of the expected bytes here come from our own encoder.

#include <gtest/gtest.h>

#include <array>
#include <cstdint>
#include <random>
#include <vector>

#include "contourd/drivers/bytes.hpp"
#include "contourd/drivers/dynamixel/control_table.hpp"
#include "contourd/drivers/dynamixel/protocol.hpp"

namespace dxl = contourd::drivers::dynamixel;
using Bytes = std::vector<std::uint8_t>;

namespace {

std::array<std::uint8_t, dxl::kMaxPacketBytes> g_out;

template <class F>
Bytes build(F&& f) {
  const std::size_t n = f(std::span<std::uint8_t>(g_out));
  return Bytes(g_out.begin(), g_out.begin() + static_cast<std::ptrdiff_t>(n));
}

std::vector<dxl::Packet> parse_all(dxl::PacketParser& p, const Bytes& in,
                                   std::vector<Bytes>* params = nullptr) {
  std::vector<dxl::Packet> got;
  std::span<const std::uint8_t> rest(in);
  while (!rest.empty()) {
    rest = rest.subspan(p.feed(rest));
    dxl::Packet pkt;
    while (p.next(pkt)) {
      got.push_back(pkt);
      if (params) params->emplace_back(pkt.params.begin(), pkt.params.end());
    }
  }
  return got;
}

const Bytes kPingReply = {0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00,
                          0x55, 0x00, 0x06, 0x04, 0x26, 0x65, 0x5D};
const Bytes kReadReply = {0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x08, 0x00, 0x55,
                          0x00, 0xA6, 0x00, 0x00, 0x00, 0x8C, 0xC0};
const Bytes kWriteReply = {0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x04, 0x00, 0x55, 0x00, 0xA1, 0x0C};

}  // namespace

TEST(DynamixelCrc, MatchesTheVendorPingExample) {
  const Bytes body = {0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01};
  EXPECT_EQ(dxl::crc16(body), 0x4E19);
}

TEST(DynamixelCrc, ChainsAcrossCalls) {
  const Bytes a = {0xFF, 0xFF, 0xFD, 0x00};
  const Bytes b = {0x01, 0x03, 0x00, 0x01};
  EXPECT_EQ(dxl::crc16(b, dxl::crc16(a)), 0x4E19);
}

TEST(DynamixelBuild, PingMatchesTheVendorExample) {
  EXPECT_EQ(build([](auto o) { return dxl::build_ping(1, o); }),
            (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E}));
  EXPECT_EQ(build([](auto o) { return dxl::build_ping(dxl::kBroadcastId, o); }),
            (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0x03, 0x00, 0x01, 0x31, 0x42}));
}

TEST(DynamixelBuild, ReadMatchesTheVendorExample) {
  EXPECT_EQ(
      build([](auto o) { return dxl::build_read(1, 132, 4, o); }),
      (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x02, 0x84, 0x00, 0x04, 0x00, 0x1D, 0x15}));
}

TEST(DynamixelBuild, WriteMatchesTheVendorExample) {
  const Bytes data = {0x00, 0x02, 0x00, 0x00};  // 512
  EXPECT_EQ(build([&](auto o) { return dxl::build_write(1, 116, data, o); }),
            (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x09, 0x00, 0x03, 0x74, 0x00, 0x00, 0x02, 0x00,
                   0x00, 0xCA, 0x89}));
}

TEST(DynamixelBuild, RebootAndActionMatchTheVendorExamples) {
  EXPECT_EQ(build([](auto o) { return dxl::build_reboot(1, o); }),
            (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x08, 0x2F, 0x4E}));
  EXPECT_EQ(build([](auto o) { return dxl::build_action(1, o); }),
            (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x05, 0x02, 0xCE}));
}

TEST(DynamixelBuild, RegWriteDiffersFromWriteOnlyInInstructionAndCrc) {
  const Bytes data = {0x00, 0x02, 0x00, 0x00};
  const Bytes w = build([&](auto o) { return dxl::build_write(1, 116, data, o); });
  const Bytes r = build([&](auto o) { return dxl::build_reg_write(1, 116, data, o); });
  ASSERT_EQ(w.size(), r.size());
  EXPECT_EQ(r[7], 0x04);
  EXPECT_TRUE(std::equal(w.begin() + 8, w.end() - 2, r.begin() + 8));
  // The CRC of a reg write is checked independently of our builder: recompute over the bytes.
  EXPECT_EQ(dxl::crc16(std::span(r).first(r.size() - 2)),
            contourd::drivers::bytes::get_u16_le(std::span(r).last(2)));
}

TEST(DynamixelBuild, SyncReadMatchesTheVendorExample) {
  const Bytes ids = {1, 2};
  EXPECT_EQ(build([&](auto o) { return dxl::build_sync_read(132, 4, ids, o); }),
            (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0x09, 0x00, 0x82, 0x84, 0x00, 0x04, 0x00, 0x01,
                   0x02, 0xCE, 0xFA}));
}

TEST(DynamixelBuild, SyncWriteMatchesTheVendorExample) {
  const Bytes ids = {1, 2};
  const Bytes data = {0x96, 0x00, 0x00, 0x00, 0xAA, 0x00, 0x00, 0x00};  // 150, 170
  EXPECT_EQ(build([&](auto o) { return dxl::build_sync_write(116, 4, ids, data, o); }),
            (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0x11, 0x00, 0x83, 0x74, 0x00, 0x04, 0x00,
                   0x01, 0x96, 0x00, 0x00, 0x00, 0x02, 0xAA, 0x00, 0x00, 0x00, 0x82, 0x87}));
}

TEST(DynamixelBuild, SyncWriteRefusesDataOfTheWrongSize) {
  const Bytes ids = {1, 2};
  const Bytes data = {0x96, 0x00, 0x00, 0x00};
  EXPECT_EQ(dxl::build_sync_write(116, 4, ids, data, g_out), 0u);
}

TEST(DynamixelBuild, BulkReadMatchesTheVendorExample) {
  const std::array<dxl::BulkReadEntry, 2> e = {{{1, 0x0090, 2}, {2, 0x0092, 1}}};
  EXPECT_EQ(build([&](auto o) { return dxl::build_bulk_read(e, o); }),
            (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0x0D, 0x00, 0x92, 0x01, 0x90,
                   0x00, 0x02, 0x00, 0x02, 0x92, 0x00, 0x01, 0x00, 0x1A, 0x05}));
}

TEST(DynamixelBuild, StuffsAWriteWhoseDataHoldsAHeader) {
  const Bytes data = {0xFF, 0xFF, 0xFD, 0x00};
  EXPECT_EQ(build([&](auto o) { return dxl::build_write(1, 224, data, o); }),
            (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x0A, 0x00, 0x03, 0xE0, 0x00, 0xFF, 0xFF, 0xFD,
                   0xFD, 0x00, 0x62, 0xFA}));
}

TEST(DynamixelBuild, GeneratedVectorsFromTheNotes) {
  const Bytes on = {0x01};
  EXPECT_EQ(
      build([&](auto o) { return dxl::build_write(1, dxl::xm430::kTorqueEnable.address, on, o); }),
      (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x06, 0x00, 0x03, 0x40, 0x00, 0x01, 0xDB, 0x66}));
  const Bytes mode = {0x03};
  EXPECT_EQ(build([&](auto o) {
              return dxl::build_write(1, dxl::xm430::kOperatingMode.address, mode, o);
            }),
            (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x06, 0x00, 0x03, 0x0B, 0x00, 0x03, 0x48, 0xE3}));
  EXPECT_EQ(
      build([](auto o) {
        return dxl::build_read(1, dxl::xm430::kHardwareErrorStatus.address, 1, o);
      }),
      (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x02, 0x46, 0x00, 0x01, 0x00, 0x3C, 0xA3}));
  EXPECT_EQ(
      build([](auto o) { return dxl::build_read(1, dxl::xm430::kPresentCurrent.address, 2, o); }),
      (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x02, 0x7E, 0x00, 0x02, 0x00, 0x35, 0x49}));
  const Bytes goal = {0x00, 0x08, 0x00, 0x00};
  EXPECT_EQ(build([&](auto o) {
              return dxl::build_write(1, dxl::xm430::kGoalPosition.address, goal, o);
            }),
            (Bytes{0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x09, 0x00, 0x03, 0x74, 0x00, 0x00, 0x08, 0x00,
                   0x00, 0x42, 0x89}));
}

TEST(DynamixelBuild, StatusBuilderReproducesTheVendorReplies) {
  const Bytes ping = {0x06, 0x04, 0x26};
  EXPECT_EQ(build([&](auto o) { return dxl::build_status(1, 0, ping, o); }), kPingReply);
  EXPECT_EQ(build([&](auto o) { return dxl::build_status(1, 0, {}, o); }), kWriteReply);
}

TEST(DynamixelBuild, ReturnsZeroWhenTheOutputIsTooSmall) {
  std::array<std::uint8_t, 9> small{};
  EXPECT_EQ(dxl::build_ping(1, small), 0u);
  std::array<std::uint8_t, 10> exact{};
  EXPECT_EQ(dxl::build_ping(1, exact), 10u);
}

TEST(DynamixelStuffing, InsertsAndRemovesFdAfterEveryHeaderPattern) {
  const Bytes raw = {0xFF, 0xFF, 0xFD, 0xFF, 0xFF, 0xFD, 0xFD, 0x01};
  const Bytes stuffed = {0xFF, 0xFF, 0xFD, 0xFD, 0xFF, 0xFF, 0xFD, 0xFD, 0xFD, 0x01};
  std::array<std::uint8_t, 32> buf{};
  ASSERT_EQ(dxl::stuff(raw, buf), stuffed.size());
  EXPECT_TRUE(std::equal(stuffed.begin(), stuffed.end(), buf.begin()));
  std::array<std::uint8_t, 32> back{};
  ASSERT_EQ(dxl::unstuff(stuffed, back), raw.size());
  EXPECT_TRUE(std::equal(raw.begin(), raw.end(), back.begin()));
}

TEST(DynamixelParser, DecodesTheVendorReplies) {
  dxl::StatusParser p;
  Bytes in = kPingReply;
  in.insert(in.end(), kReadReply.begin(), kReadReply.end());
  in.insert(in.end(), kWriteReply.begin(), kWriteReply.end());
  std::vector<Bytes> params;
  const auto got = parse_all(p, in, &params);
  ASSERT_EQ(got.size(), 3u);
  EXPECT_EQ(got[0].id, 1);
  EXPECT_EQ(got[0].error, 0);
  ASSERT_EQ(params[0].size(), 3u);
  EXPECT_EQ(contourd::drivers::bytes::get_u16_le(params[0]), 1030);  // model number
  EXPECT_EQ(params[0][2], 38);                                       // firmware
  ASSERT_EQ(params[1].size(), 4u);
  EXPECT_EQ(contourd::drivers::bytes::get_u32_le(params[1]), 166u);
  EXPECT_TRUE(params[2].empty());
  EXPECT_EQ(p.dropped_bytes(), 0u);
  EXPECT_EQ(p.crc_errors(), 0u);
}

TEST(DynamixelParser, ResynchronisesAfterGarbage) {
  dxl::StatusParser p;
  Bytes in = {0x00, 0xFF, 0x13, 0xFF, 0xFF, 0xFD};  // includes a false header start
  in.insert(in.end(), kReadReply.begin(), kReadReply.end());
  in.insert(in.end(), {0xAB, 0xFF, 0xFF});
  in.insert(in.end(), kWriteReply.begin(), kWriteReply.end());
  std::vector<Bytes> params;
  const auto got = parse_all(p, in, &params);
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(contourd::drivers::bytes::get_u32_le(params[0]), 166u);
  EXPECT_EQ(p.dropped_bytes(), 9u);
}

TEST(DynamixelParser, SkipsAHeaderWithBadFieldsOneByteAtATime) {
  dxl::StatusParser p;
  // ID 0xFD is never valid; INST 0x03 is not a status; LEN 0x0500 exceeds 1024.
  Bytes in = {0xFF, 0xFF, 0xFD, 0x00, 0xFD, 0x04, 0x00, 0x55, 0x00, 0xA1, 0x0C,
              0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x04, 0x00, 0x03, 0x00, 0xA1, 0x0C,
              0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x00, 0x05, 0x55, 0x00, 0xA1, 0x0C};
  const std::size_t garbage = in.size();
  in.insert(in.end(), kWriteReply.begin(), kWriteReply.end());
  const auto got = parse_all(p, in);
  ASSERT_EQ(got.size(), 1u);
  EXPECT_EQ(p.dropped_bytes(), garbage);
}

TEST(DynamixelParser, DropsAPacketWithABadCrcAndKeepsTheNext) {
  dxl::StatusParser p;
  Bytes bad = kReadReply;
  bad[9] ^= 0x01;
  Bytes in = bad;
  in.insert(in.end(), kPingReply.begin(), kPingReply.end());
  const auto got = parse_all(p, in);
  ASSERT_EQ(got.size(), 1u);
  EXPECT_EQ(got[0].params.size(), 3u);
  EXPECT_EQ(p.crc_errors(), 1u);
  EXPECT_EQ(p.dropped_bytes(), bad.size());
}

TEST(DynamixelParser, ACorruptedLengthDoesNotSwallowTheNextPacket) {
  dxl::StatusParser p;
  Bytes bad = kWriteReply;
  bad[5] = 0x40;  // claims 64 bytes: would swallow the ping reply if trusted
  Bytes in = bad;
  in.insert(in.end(), kPingReply.begin(), kPingReply.end());
  in.insert(in.end(), 60, 0x00);
  const auto got = parse_all(p, in);
  ASSERT_EQ(got.size(), 1u);
  EXPECT_EQ(got[0].params.size(), 3u);
}

TEST(DynamixelParser, WaitsForATruncatedPacketAndCompletesIt) {
  dxl::StatusParser p;
  dxl::Packet pkt;
  const std::span<const std::uint8_t> all(kReadReply);
  EXPECT_EQ(p.feed(all.first(5)), 5u);
  EXPECT_FALSE(p.next(pkt));
  EXPECT_EQ(p.feed(all.subspan(5, 6)), 6u);
  EXPECT_FALSE(p.next(pkt));
  EXPECT_EQ(p.feed(all.subspan(11)), all.size() - 11);
  ASSERT_TRUE(p.next(pkt));
  EXPECT_EQ(contourd::drivers::bytes::get_u32_le(pkt.params), 166u);
  EXPECT_EQ(p.dropped_bytes(), 0u);
}

TEST(DynamixelParser, ParsesEveryPacketWhateverTheReadSizes) {
  std::mt19937 rng(1234);
  Bytes stream;
  for (int i = 0; i < 50; ++i) {
    const Bytes& r = (i % 3 == 0) ? kPingReply : (i % 3 == 1) ? kReadReply : kWriteReply;
    stream.insert(stream.end(), r.begin(), r.end());
  }
  for (int trial = 0; trial < 20; ++trial) {
    dxl::StatusParser p;
    std::size_t count = 0;
    std::size_t pos = 0;
    while (pos < stream.size()) {
      const std::size_t n = std::min<std::size_t>(1 + rng() % 23, stream.size() - pos);
      std::span<const std::uint8_t> chunk(stream.data() + pos, n);
      while (!chunk.empty()) {
        chunk = chunk.subspan(p.feed(chunk));
        dxl::Packet pkt;
        while (p.next(pkt)) ++count;
      }
      pos += n;
    }
    EXPECT_EQ(count, 50u);
    EXPECT_EQ(p.dropped_bytes(), 0u);
  }
}

TEST(DynamixelParser, UnstuffsParametersOfAStatusPacket) {
  // A read reply carrying FF FF FD 00, built with stuffing by hand: LEN = 4 + 5 = 9, CRC over the
  // stuffed bytes (checked against the independent bitwise form of the CRC below).
  Bytes pkt = {0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x09, 0x00, 0x55, 0x00, 0xFF, 0xFF, 0xFD, 0xFD, 0x00};
  std::uint16_t crc = 0;
  for (auto b : pkt) {
    crc ^= static_cast<std::uint16_t>(b << 8);
    for (int i = 0; i < 8; ++i) {
      crc = (crc & 0x8000) ? static_cast<std::uint16_t>((crc << 1) ^ 0x8005)
                           : static_cast<std::uint16_t>(crc << 1);
    }
  }
  pkt.push_back(static_cast<std::uint8_t>(crc & 0xFF));
  pkt.push_back(static_cast<std::uint8_t>(crc >> 8));
  dxl::StatusParser p;
  std::vector<Bytes> params;
  ASSERT_EQ(parse_all(p, pkt, &params).size(), 1u);
  EXPECT_EQ(params[0], (Bytes{0xFF, 0xFF, 0xFD, 0x00}));
}

TEST(DynamixelParser, InstructionModeAcceptsWhatTheMasterSends) {
  dxl::PacketParser p(dxl::PacketParser::Mode::kInstruction);
  Bytes in = {0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x0A, 0x00, 0x03, 0xE0,
              0x00, 0xFF, 0xFF, 0xFD, 0xFD, 0x00, 0x62, 0xFA};
  in.insert(in.end(), kWriteReply.begin(), kWriteReply.end());  // a status: not for an emulator
  const Bytes sync = {0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0x09, 0x00, 0x82,
                      0x84, 0x00, 0x04, 0x00, 0x01, 0x02, 0xCE, 0xFA};
  in.insert(in.end(), sync.begin(), sync.end());
  std::vector<Bytes> params;
  const auto got = parse_all(p, in, &params);
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(got[0].instruction, 0x03);
  EXPECT_EQ(params[0], (Bytes{0xE0, 0x00, 0xFF, 0xFF, 0xFD, 0x00}));
  EXPECT_EQ(got[1].id, dxl::kBroadcastId);
  EXPECT_EQ(got[1].instruction, 0x82);
  EXPECT_EQ(p.dropped_bytes(), kWriteReply.size());
}

TEST(DynamixelErrors, DecodesTheAlertBitAndTheErrorNumber) {
  const auto e = dxl::decode_status_error(0x84);
  EXPECT_TRUE(e.alert);
  EXPECT_EQ(e.number, 0x04);
  EXPECT_TRUE(dxl::decode_status_error(0).ok());
  EXPECT_EQ(dxl::describe_status_error(0), "ok");
  const std::string s = dxl::describe_status_error(0x84);
  EXPECT_NE(s.find("alert"), std::string::npos);
  EXPECT_NE(s.find("data range"), std::string::npos);
  EXPECT_NE(dxl::describe_status_error(0x07).find("access"), std::string::npos);
  EXPECT_NE(dxl::describe_status_error(0x02).find("instruction"), std::string::npos);
  EXPECT_EQ(dxl::describe_status_error(0x80).find(";"), std::string::npos);
}

TEST(DynamixelErrors, NamesHardwareErrorBits) {
  EXPECT_EQ(dxl::describe_hardware_error(0), "none");
  EXPECT_EQ(dxl::describe_hardware_error(0x21), "input voltage error, overload");
  EXPECT_EQ(dxl::describe_hardware_error(0x34), "overheating, electrical shock, overload");
  EXPECT_EQ(dxl::describe_hardware_error(dxl::kHwMotorEncoder), "motor encoder error");
}

TEST(DynamixelControlTable, HoldsTheAddressesTheDriverUses) {
  EXPECT_EQ(dxl::xm430::kTorqueEnable.address, 64);
  EXPECT_EQ(dxl::xm430::kOperatingMode.address, 11);
  EXPECT_EQ(dxl::xm430::kGoalPosition.address, 116);
  EXPECT_EQ(dxl::xm430::kPresentPosition.address, 132);
  EXPECT_EQ(dxl::xm430::kPresentCurrent.address, 126);
  EXPECT_EQ(dxl::xm430::kHardwareErrorStatus.address, 70);
  EXPECT_EQ(dxl::xm430::baud_rate_bps(1), 57600u);
  EXPECT_EQ(dxl::xm430::baud_rate_bps(3), 1000000u);
  EXPECT_FALSE(dxl::xm430::baud_rate_bps(8).has_value());
}
