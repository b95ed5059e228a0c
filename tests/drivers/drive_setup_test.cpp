// The SDO boot script of a CiA 402 drive (drive_setup_writes and the object checks), read
// without a bus.
#include "contourd/drivers/canopen/drive_setup.hpp"

#include <gtest/gtest.h>

#include <algorithm>

namespace {

namespace co = contourd::drivers::canopen;
namespace cia402 = contourd::drivers::cia402;

bool has(const std::vector<co::SdoWrite>& w, std::uint16_t index, std::uint8_t sub,
         std::uint32_t value) {
  return std::any_of(w.begin(), w.end(), [&](const co::SdoWrite& x) {
    return x.index == index && x.sub == sub && x.value == value;
  });
}

TEST(DriveSetupTest, MapsThePdosWhileInvalidThenValidAndEndsWithTheMode) {
  co::CanopenArmConfig cfg;
  cfg.mode = co::CanopenMode::kCyclicSyncPosition;
  cfg.sync_period_s = 0.002;
  const auto w = co::drive_setup_writes(cfg, 5);
  ASSERT_GE(w.size(), 2u);
  EXPECT_EQ(w.front().index, 0x1400);
  EXPECT_EQ(w.front().sub, 1);
  EXPECT_EQ(w.front().value, 0x80000205u);
  EXPECT_TRUE(has(w, 0x1400, 1, 0x205));
  EXPECT_TRUE(has(w, 0x1800, 1, 0x40000185u));
  EXPECT_TRUE(has(w, 0x1600, 1, 0x60400010u));
  EXPECT_TRUE(has(w, 0x1600, 2, 0x607A0020u));
  EXPECT_TRUE(has(w, 0x1A00, 1, 0x60410010u));
  EXPECT_TRUE(has(w, 0x1A00, 2, 0x60640020u));
  EXPECT_TRUE(has(w, 0x60C2, 1, 2));
  EXPECT_EQ(w.back().index, cia402::kModesOfOperation);
  EXPECT_EQ(w.back().value, 8u);
}

TEST(DriveSetupTest, HeartbeatConsumerNamesTheMaster) {
  co::CanopenArmConfig cfg;
  cfg.master_node_id = 0x7F;
  cfg.node_heartbeat_consumer_s = 0.25;
  cfg.node_heartbeat_period_s = 0.1;
  const auto w = co::drive_setup_writes(cfg, 3);
  EXPECT_TRUE(has(w, 0x1016, 1, (0x7Fu << 16) | 250u));
  EXPECT_TRUE(has(w, 0x1017, 0, 100));
}

TEST(DriveSetupTest, ProfilePositionAddsTheProfileParametersOnlyInThatMode) {
  co::CanopenArmConfig cfg;
  cfg.mode = co::CanopenMode::kProfilePosition;
  cfg.profile_velocity_counts_s = 1000;
  cfg.profile_acceleration_counts_s2 = 2000;
  auto w = co::drive_setup_writes(cfg, 1);
  EXPECT_TRUE(has(w, cia402::kProfileVelocity, 0, 1000));
  EXPECT_TRUE(has(w, cia402::kProfileAcceleration, 0, 2000));
  EXPECT_TRUE(has(w, cia402::kProfileDeceleration, 0, 2000));
  EXPECT_EQ(w.back().value, 1u);
  cfg.mode = co::CanopenMode::kCyclicSyncPosition;
  w = co::drive_setup_writes(cfg, 1);
  EXPECT_FALSE(has(w, cia402::kProfileVelocity, 0, 1000));
}

TEST(DriveSetupTest, ChecksNameTheNodeAndWhatItReported) {
  EXPECT_EQ(co::check_device_type(4, 0x00020192), "");
  EXPECT_EQ(co::check_device_type(4, 0x00000191),
            "node 4: device type 0x00000191 is not a CiA 402 drive");
  EXPECT_EQ(co::check_drive_modes(4, 1u << 7, cia402::Mode::kCyclicSyncPosition), "");
  const std::string modes = co::check_drive_modes(4, 1u << 0, cia402::Mode::kCyclicSyncPosition);
  EXPECT_EQ(modes.rfind("node 4: supported drive modes 0x00000001", 0), 0u) << modes;
  EXPECT_EQ(co::check_mode_display(4, 8, cia402::Mode::kCyclicSyncPosition), "");
  EXPECT_EQ(co::check_mode_display(4, 1, cia402::Mode::kCyclicSyncPosition),
            "node 4: modes of operation display 1 after writing 8");
}

}  // namespace
