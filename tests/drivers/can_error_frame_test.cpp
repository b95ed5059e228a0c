// SocketCAN error frames built per linux/can/error.h and decoded to state and text.

#include <gtest/gtest.h>
#include <linux/can/error.h>

#include "contourd/drivers/can/error_frame.hpp"

namespace can = contourd::drivers::can;

TEST(CanErrorFrame, DecodesBusOff) {
  can::Frame f;
  f.id = 0x20000040;  // CAN_ERR_FLAG | CAN_ERR_BUSOFF, as docs/protocols.md §2.6 says
  f.len = 8;
  const auto e = can::decode_error_frame(f);
  ASSERT_TRUE(e.has_value());
  EXPECT_TRUE(e->bus_off);
  EXPECT_EQ(e->state(), can::BusState::kBusOff);
  EXPECT_TRUE(e->is_fault());
  EXPECT_EQ(can::describe(*e), "bus-off");
}

TEST(CanErrorFrame, DecodesErrorPassiveAndWarningWithCounters) {
  const auto passive = can::decode_error_frame(
      can::make_error_frame(CAN_ERR_CRTL | CAN_ERR_CNT, CAN_ERR_CRTL_TX_PASSIVE, 130, 5));
  ASSERT_TRUE(passive.has_value());
  EXPECT_EQ(passive->state(), can::BusState::kErrorPassive);
  EXPECT_FALSE(passive->is_fault());
  EXPECT_EQ(passive->tx_error_count, 130);
  EXPECT_EQ(can::describe(*passive), "controller: TX error passive; counters tx 130 rx 5");
  const auto warning =
      can::decode_error_frame(can::make_error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_RX_WARNING));
  ASSERT_TRUE(warning.has_value());
  EXPECT_EQ(warning->state(), can::BusState::kErrorWarning);
}

TEST(CanErrorFrame, DecodesRestartAndBackToActive) {
  const auto r = can::decode_error_frame(can::make_error_frame(CAN_ERR_RESTARTED));
  ASSERT_TRUE(r.has_value());
  EXPECT_EQ(r->state(), can::BusState::kErrorActive);
  EXPECT_EQ(can::describe(*r), "controller restarted");
  const auto a = can::decode_error_frame(can::make_error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE));
  EXPECT_EQ(a->state(), can::BusState::kErrorActive);
}

TEST(CanErrorFrame, DecodesLostArbitrationAndProtocolDetails) {
  can::Frame f;
  f.id = CAN_ERR_FLAG | CAN_ERR_LOSTARB | CAN_ERR_PROT;
  f.len = 8;
  f.data[0] = 12;  // bit position
  f.data[2] = CAN_ERR_PROT_STUFF | CAN_ERR_PROT_TX;
  f.data[3] = CAN_ERR_PROT_LOC_DATA;
  const auto e = can::decode_error_frame(f);
  ASSERT_TRUE(e.has_value());
  EXPECT_TRUE(e->lost_arbitration);
  EXPECT_EQ(e->lost_arbitration_bit, 12);
  EXPECT_FALSE(e->state().has_value());
  EXPECT_EQ(
      can::describe(*e),
      "lost arbitration at bit 12; protocol violation: stuff error, on transmission (location 10)");
}

TEST(CanErrorFrame, TreatsOverflowAndTxTimeoutAsFaults) {
  EXPECT_TRUE(can::decode_error_frame(can::make_error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_RX_OVERFLOW))
                  ->is_fault());
  EXPECT_TRUE(can::decode_error_frame(can::make_error_frame(CAN_ERR_TX_TIMEOUT))->is_fault());
  EXPECT_FALSE(can::decode_error_frame(can::make_error_frame(CAN_ERR_ACK))->is_fault());
  EXPECT_EQ(can::describe(*can::decode_error_frame(can::make_error_frame(CAN_ERR_ACK))),
            "no ACK on transmission");
}

TEST(CanErrorFrame, IgnoresDataFrames) {
  EXPECT_FALSE(can::decode_error_frame(can::make_frame(0x040, {1, 2})).has_value());
}
