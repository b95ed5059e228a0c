// ATI Net F/T CAN short format against the manual (9620-05-NET FT-11 §15, Tables 15.2-15.3):
// request 0x02 and bias 0x04 at the base ID, replies at base+5 / base+6, little-endian int16
// (the manual's example: bytes 56 02 are 0x0256).

#include <gtest/gtest.h>

#include "contourd/drivers/ati/netft_can.hpp"

namespace ati = contourd::drivers::ati;
using contourd::drivers::can::Frame;
using contourd::drivers::can::make_frame;

TEST(AtiNetFtCan, RequestAndBiasAreOneByteAtTheBaseId) {
  EXPECT_EQ(ati::request_short_frame(0x100), make_frame(0x100, {0x02}));
  EXPECT_EQ(ati::bias_frame(0x100), make_frame(0x100, {0x04}));
}

TEST(AtiNetFtCan, PairsTheTwoRepliesIntoASample) {
  ati::ShortReplyAssembler a(0x100);
  // Fx = 0x0256 (the manual's example bytes), Tx = -2, Fy = 1000, Ty = -1000.
  EXPECT_FALSE(a.on_frame(make_frame(0x105, {0x56, 0x02, 0xFE, 0xFF, 0xE8, 0x03, 0x18, 0xFC})));
  // Fz = -32768, Tz = 32767, status 0, sample 0x1234.
  const auto s = a.on_frame(make_frame(0x106, {0x00, 0x80, 0xFF, 0x7F, 0x00, 0x00, 0x34, 0x12}));
  ASSERT_TRUE(s.has_value());
  EXPECT_EQ(s->counts[0], 0x0256);
  EXPECT_EQ(s->counts[1], 1000);
  EXPECT_EQ(s->counts[2], -32768);
  EXPECT_EQ(s->counts[3], -2);
  EXPECT_EQ(s->counts[4], -1000);
  EXPECT_EQ(s->counts[5], 32767);
  EXPECT_EQ(s->sample_number, 0x1234);
  EXPECT_TRUE(s->status_ok());
  EXPECT_EQ(a.incomplete(), 0u);
  // The emulator's encoders give the same frames back.
  EXPECT_EQ(ati::reply1_frame(0x100, *s),
            make_frame(0x105, {0x56, 0x02, 0xFE, 0xFF, 0xE8, 0x03, 0x18, 0xFC}));
  EXPECT_EQ(ati::reply2_frame(0x100, *s),
            make_frame(0x106, {0x00, 0x80, 0xFF, 0x7F, 0x00, 0x00, 0x34, 0x12}));
}

TEST(AtiNetFtCan, ScalesCountsWithTheCalibration) {
  ati::ShortSample s;
  s.counts = {1000, -500, 2500, 100, -50, 0};
  const auto ft = ati::to_force_torque(s, 100.0, 1000.0);
  EXPECT_DOUBLE_EQ(ft.fx_n, 10.0);
  EXPECT_DOUBLE_EQ(ft.fy_n, -5.0);
  EXPECT_DOUBLE_EQ(ft.fz_n, 25.0);
  EXPECT_DOUBLE_EQ(ft.tx_nm, 0.1);
  EXPECT_DOUBLE_EQ(ft.ty_nm, -0.05);
  EXPECT_DOUBLE_EQ(ft.tz_nm, 0.0);
}

TEST(AtiNetFtCan, CountsIncompleteSamplesAndIgnoresOtherFrames) {
  ati::ShortReplyAssembler a(0x100);
  EXPECT_FALSE(a.on_frame(make_frame(0x106, {0, 0, 0, 0, 0, 0, 1, 0})));  // reply 2 alone
  EXPECT_EQ(a.incomplete(), 1u);
  EXPECT_FALSE(a.on_frame(make_frame(0x105, {1, 0, 0, 0, 0, 0, 0, 0})));
  EXPECT_FALSE(a.on_frame(make_frame(0x105, {2, 0, 0, 0, 0, 0, 0, 0})));  // replaces the first
  EXPECT_EQ(a.incomplete(), 2u);
  EXPECT_FALSE(a.on_frame(make_frame(0x185, {0, 0, 0, 0, 0, 0, 0, 0})));
  EXPECT_FALSE(a.on_frame(make_frame(0x106, {0, 0, 0})));  // short frame: ignored
  const auto s = a.on_frame(make_frame(0x106, {0, 0, 0, 0, 0x01, 0x80, 2, 0}));
  ASSERT_TRUE(s.has_value());
  EXPECT_EQ(s->counts[0], 2);
  EXPECT_EQ(s->status, 0x8001);
  EXPECT_FALSE(s->status_ok());
}

TEST(AtiNetFtCan, ComputesSampleGapsAcrossTheWrap) {
  EXPECT_EQ(ati::samples_skipped(10, 11), 0);
  EXPECT_EQ(ati::samples_skipped(10, 14), 3);
  EXPECT_EQ(ati::samples_skipped(0xFFFF, 0), 0);
  EXPECT_EQ(ati::samples_skipped(0xFFFE, 1), 2);
}
