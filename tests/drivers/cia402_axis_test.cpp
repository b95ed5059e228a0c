// Cia402Axis: the master's controlword sequencing and profile-position set-point handshake for
// one drive, stepped by hand (statuswords from the CiA 402 patterns), no bus.
#include "contourd/drivers/canopen/cia402_axis.hpp"

#include <gtest/gtest.h>

#include "contourd/drivers/canopen/cia402.hpp"

namespace {

using contourd::drivers::canopen::Cia402Axis;
using contourd::drivers::canopen::SetPointPhase;
namespace cia402 = contourd::drivers::cia402;
using cia402::State;

constexpr std::uint16_t kSwSwitchOnDisabled = 0x0040;
constexpr std::uint16_t kSwReadyToSwitchOn = 0x0021;
constexpr std::uint16_t kSwSwitchedOn = 0x0023;
constexpr std::uint16_t kSwOperationEnabled = 0x0027;
constexpr std::uint16_t kSwFault = 0x0008;

TEST(Cia402AxisTest, WalksUpToOperationEnabledOneTransitionPerSync) {
  Cia402Axis axis;
  axis.set_want(State::kOperationEnabled);
  EXPECT_EQ(axis.cycle(kSwSwitchOnDisabled, false, 0, 0, false).controlword, 0x0006);
  EXPECT_EQ(axis.cycle(kSwReadyToSwitchOn, false, 0, 0, false).controlword, 0x0007);
  EXPECT_EQ(axis.cycle(kSwSwitchedOn, false, 0, 0, false).controlword, 0x000F);
  EXPECT_EQ(axis.cycle(kSwOperationEnabled, true, 0, 0, false).controlword, 0x000F);
}

TEST(Cia402AxisTest, WalksDownToReadyToSwitchOn) {
  Cia402Axis axis;
  axis.set_want(State::kReadyToSwitchOn);
  EXPECT_EQ(axis.cycle(kSwOperationEnabled, true, 0, 0, false).controlword, 0x0007);
  EXPECT_EQ(axis.cycle(kSwSwitchedOn, false, 0, 0, false).controlword, 0x0006);
  EXPECT_EQ(axis.cycle(kSwReadyToSwitchOn, false, 0, 0, false).controlword, 0x0006);
}

TEST(Cia402AxisTest, ADriveInFaultIsNotResetUntilAllowed) {
  Cia402Axis axis;
  axis.set_want(State::kOperationEnabled);
  EXPECT_EQ(axis.cycle(kSwOperationEnabled, true, 0, 0, false).controlword, 0x000F);
  const auto held = axis.cycle(kSwFault, false, 0, 0, false).controlword;
  EXPECT_EQ(held & cia402::kCwFaultReset, 0);
  EXPECT_EQ(held, 0x000F);
  axis.allow_fault_reset(true);
  EXPECT_EQ(axis.cycle(kSwFault, false, 0, 0, false).controlword, 0x0080);
}

TEST(Cia402AxisTest, AFaultResetIsARisingEdge) {
  Cia402Axis axis;
  axis.set_want(State::kOperationEnabled);
  axis.allow_fault_reset(true);
  EXPECT_EQ(axis.cycle(kSwFault, false, 0, 0, false).controlword, 0x0080);
  // Still in fault with bit 7 set last time: first clear it.
  EXPECT_EQ(axis.cycle(kSwFault, false, 0, 0, false).controlword & cia402::kCwFaultReset, 0);
  EXPECT_EQ(axis.cycle(kSwFault, false, 0, 0, false).controlword, 0x0080);
}

TEST(Cia402AxisTest, CyclicSyncPositionSendsTheTargetAsItIs) {
  Cia402Axis axis;
  axis.set_want(State::kOperationEnabled);
  const auto out = axis.cycle(kSwOperationEnabled, true, 1234, 1000, false);
  EXPECT_EQ(out.target_counts, 1234);
  EXPECT_EQ(out.controlword, 0x000F);
}

TEST(Cia402AxisTest, ProfilePositionHandsANewTargetOverWithTheSetPointHandshake) {
  Cia402Axis axis;
  axis.set_want(State::kOperationEnabled);
  axis.seed(1000);
  auto out = axis.cycle(kSwOperationEnabled, true, 1000, 1000, true);
  EXPECT_EQ(axis.phase(), SetPointPhase::kIdle);
  EXPECT_EQ(out.controlword, 0x000F | cia402::kCwChangeImmediately);
  EXPECT_EQ(out.target_counts, 1000);

  out = axis.cycle(kSwOperationEnabled, true, 2000, 1000, true);
  EXPECT_EQ(axis.phase(), SetPointPhase::kNewSetPoint);
  EXPECT_EQ(out.controlword, 0x000F | cia402::kCwChangeImmediately | cia402::kCwNewSetPoint);
  EXPECT_EQ(out.target_counts, 2000);

  // A newer target waits while the set-point is outstanding.
  out = axis.cycle(kSwOperationEnabled, true, 2500, 1100, true);
  EXPECT_EQ(out.target_counts, 2000);
  EXPECT_NE(out.controlword & cia402::kCwNewSetPoint, 0);

  const std::uint16_t acked = kSwOperationEnabled | cia402::kSwSetPointAcknowledge;
  out = axis.cycle(acked, true, 2500, 1200, true);
  EXPECT_EQ(axis.phase(), SetPointPhase::kAcknowledged);
  EXPECT_EQ(out.controlword & cia402::kCwNewSetPoint, 0);
  EXPECT_EQ(out.target_counts, 2000);

  out = axis.cycle(kSwOperationEnabled, true, 2500, 1300, true);
  EXPECT_EQ(axis.phase(), SetPointPhase::kNewSetPoint);
  EXPECT_EQ(out.target_counts, 2500);
  EXPECT_NE(out.controlword & cia402::kCwNewSetPoint, 0);
}

TEST(Cia402AxisTest, ProfilePositionSetPointFollowsTheDriveWhileNotEnabled) {
  Cia402Axis axis;
  axis.set_want(State::kOperationEnabled);
  axis.seed(0);
  (void)axis.cycle(kSwOperationEnabled, true, 500, 0, true);
  ASSERT_EQ(axis.phase(), SetPointPhase::kNewSetPoint);
  const auto out = axis.cycle(kSwSwitchedOn, false, 700, 640, true);
  EXPECT_EQ(axis.phase(), SetPointPhase::kIdle);
  EXPECT_EQ(out.target_counts, 640);
  EXPECT_EQ(out.controlword & cia402::kCwChangeImmediately, 0);
}

TEST(Cia402AxisTest, SeedForgetsAnOutstandingSetPointAndTheLastControlword) {
  Cia402Axis axis;
  axis.set_want(State::kOperationEnabled);
  (void)axis.cycle(kSwOperationEnabled, true, 500, 0, true);
  axis.seed(42);
  EXPECT_EQ(axis.phase(), SetPointPhase::kIdle);
  EXPECT_EQ(axis.set_point_counts(), 42);
  EXPECT_EQ(axis.controlword(), 0);
}

}  // namespace
