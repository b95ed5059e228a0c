// Link budgets: frame sizes against the packets the codecs build, CAN frame lengths against the
// published worst cases (standard 8-byte frame 135 bits, extended 160, both with the 3-bit
// interframe space: Davis et al. 2007).

#include <gtest/gtest.h>

#include <array>
#include <vector>

#include "contourd/drivers/can/timing.hpp"
#include "contourd/drivers/dynamixel/protocol.hpp"
#include "contourd/drivers/dynamixel/timing.hpp"

namespace dt = contourd::drivers::dynamixel::timing;
namespace dxl = contourd::drivers::dynamixel;
namespace ct = contourd::drivers::can::timing;

TEST(DynamixelTiming, PacketSizesMatchTheBuilders) {
  std::array<std::uint8_t, dxl::kMaxPacketBytes> out{};
  const std::vector<std::uint8_t> ids = {1, 2, 3, 4, 5};
  const std::vector<std::uint8_t> data(5 * 4, 0x10);
  EXPECT_EQ(dxl::build_sync_write(116, 4, ids, data, out), dt::sync_write_bytes(5, 4));
  EXPECT_EQ(dxl::build_sync_read(132, 4, ids, out), dt::sync_read_request_bytes(5));
  const std::vector<std::uint8_t> four(4, 0x10);
  EXPECT_EQ(dxl::build_status(1, 0, four, out), dt::status_bytes(4));
  // The vendor's sync write example (2 servos x 4 bytes) is 24 bytes long.
  EXPECT_EQ(dt::sync_write_bytes(2, 4), 24u);
}

TEST(DynamixelTiming, FiveServosCycleFigures) {
  // Goal position out (4 B), present current + velocity + position in (10 B from 126).
  const auto fast = dt::sync_cycle(5, 4, 10, 1'000'000);
  EXPECT_EQ(fast.bytes, 39u + 19u + 5u * 21u);
  EXPECT_NEAR(fast.time_s, 1.63e-3, 1e-9);
  const auto slow = dt::sync_cycle(5, 4, 10, 57'600);
  EXPECT_NEAR(slow.time_s, 1630.0 / 57600.0, 1e-12);
  EXPECT_LT(slow.max_rate_hz(), 40.0);
  // The factory Return Delay Time (500 us) costs more than the whole 1 Mbps transfer.
  EXPECT_GT(dt::sync_cycle(5, 4, 10, 1'000'000, 500e-6).time_s, 2 * fast.time_s);
}

TEST(CanTiming, FrameLengthsMatchThePublishedWorstCases) {
  EXPECT_EQ(ct::frame_bits(8), 135u);
  EXPECT_EQ(ct::frame_bits(8, true), 160u);
  EXPECT_EQ(ct::frame_bits(8, false, false), 111u);
  EXPECT_EQ(ct::frame_bits(0), 55u);
  EXPECT_EQ(ct::frame_bits(0, false, false), 47u);
  EXPECT_NEAR(ct::frame_time_s(8, 1'000'000), 135e-6, 1e-12);
}

TEST(CanTiming, FiveDrivesAndTheForceBoxPerSyncAtOneMegabit) {
  // SYNC, per drive one 6-byte RPDO (controlword + target) and one 6-byte TPDO (statusword +
  // position), the ATI request (1 B) and its two 8-byte replies.
  const unsigned worst =
      ct::frame_bits(0) + 5 * 2 * ct::frame_bits(6) + ct::frame_bits(1) + 2 * ct::frame_bits(8);
  const unsigned nominal = ct::frame_bits(0, false, false) +
                           5 * 2 * ct::frame_bits(6, false, false) +
                           ct::frame_bits(1, false, false) + 2 * ct::frame_bits(8, false, false);
  EXPECT_EQ(worst, 1540u);
  EXPECT_EQ(nominal, 1274u);
  // So a 1 kHz SYNC with the force box polled every cycle does not fit a 1 Mbit/s bus.
  EXPECT_GT(worst, 1000u);
  // The drives alone fit at 1 kHz only nominally, not with worst-case stuffing.
  EXPECT_LT(ct::frame_bits(0, false, false) + 10 * ct::frame_bits(6, false, false), 1000u);
  EXPECT_GT(ct::frame_bits(0) + 10 * ct::frame_bits(6), 1000u);
}
