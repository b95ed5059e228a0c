// The device side of the CiA 402 state machine (cia402::device_transition), the table the
// emulated drives follow, against the transitions of the standard's state diagram; and that it
// takes a drive where the master's next_command() means to go.
#include <gtest/gtest.h>

#include <vector>

#include "contourd/drivers/canopen/cia402.hpp"

namespace {

namespace ds = contourd::drivers::cia402;
using ds::State;

struct Row {
  State from;
  std::uint16_t cw;
  State to;
};

TEST(Cia402Device, FollowsTheTransitionsOfTheStateDiagram) {
  const std::vector<Row> table{
      {State::kSwitchOnDisabled, 0x0006, State::kReadyToSwitchOn},  // 2
      {State::kNotReadyToSwitchOn, 0x0006, State::kReadyToSwitchOn},
      {State::kSwitchOnDisabled, 0x000F, State::kSwitchOnDisabled},  // no such transition
      {State::kReadyToSwitchOn, 0x0007, State::kSwitchedOn},         // 3
      {State::kReadyToSwitchOn, 0x000F, State::kOperationEnabled},   // 3 + 4
      {State::kReadyToSwitchOn, 0x0000, State::kSwitchOnDisabled},   // 7
      {State::kReadyToSwitchOn, 0x0002, State::kSwitchOnDisabled},   // 7 (quick stop)
      {State::kSwitchedOn, 0x000F, State::kOperationEnabled},        // 4
      {State::kSwitchedOn, 0x0006, State::kReadyToSwitchOn},         // 6
      {State::kSwitchedOn, 0x0000, State::kSwitchOnDisabled},        // 10
      {State::kSwitchedOn, 0x0002, State::kSwitchOnDisabled},        // 10
      {State::kOperationEnabled, 0x0007, State::kSwitchedOn},        // 5
      {State::kOperationEnabled, 0x0006, State::kReadyToSwitchOn},   // 8
      {State::kOperationEnabled, 0x0000, State::kSwitchOnDisabled},  // 9
      {State::kOperationEnabled, 0x0002, State::kQuickStopActive},   // 11
      {State::kOperationEnabled, 0x000F, State::kOperationEnabled},
      {State::kOperationEnabled, 0x008F, State::kOperationEnabled},  // bit 7 ignored
      {State::kQuickStopActive, 0x0000, State::kSwitchOnDisabled},   // 12
      {State::kQuickStopActive, 0x000F, State::kOperationEnabled},   // 16
      {State::kQuickStopActive, 0x0006, State::kQuickStopActive},
      {State::kFault, 0x0080, State::kSwitchOnDisabled},  // 15
      {State::kFault, 0x000F, State::kFault},
      {State::kFaultReactionActive, 0x0080, State::kFaultReactionActive},
  };
  for (const auto& r : table) {
    EXPECT_EQ(ds::device_transition(r.from, r.cw, 0x0000), r.to)
        << ds::to_string(r.from) << " + 0x" << std::hex << r.cw;
  }
}

TEST(Cia402Device, LeavesFaultOnlyOnARisingEdgeOfBitSevenOnceTheCauseIsGone) {
  EXPECT_EQ(ds::device_transition(State::kFault, 0x0080, 0x0080), State::kFault);
  EXPECT_EQ(ds::device_transition(State::kFault, 0x0080, 0x0000, false), State::kFault);
  EXPECT_EQ(ds::device_transition(State::kFault, 0x0080, 0x0000, true), State::kSwitchOnDisabled);
}

TEST(Cia402Device, TheMastersNextCommandReachesEveryTargetFromEveryOrdinaryState) {
  const State ordinary[] = {State::kSwitchOnDisabled, State::kReadyToSwitchOn, State::kSwitchedOn,
                            State::kOperationEnabled, State::kQuickStopActive, State::kFault};
  const State targets[] = {State::kSwitchOnDisabled, State::kReadyToSwitchOn, State::kSwitchedOn,
                           State::kOperationEnabled};
  for (const State start : ordinary) {
    for (const State target : targets) {
      State s = start;
      std::uint16_t last_cw = 0x0080;  // a reset left high: the master must clear bit 7 first
      for (int step = 0; step < 8; ++step) {
        const auto c = ds::next_command(s, target, last_cw);
        if (!c) break;
        const std::uint16_t cw = ds::controlword(*c);
        s = ds::device_transition(s, cw, last_cw);
        last_cw = cw;
      }
      EXPECT_EQ(s, target) << ds::to_string(start) << " -> " << ds::to_string(target);
    }
  }
}

}  // namespace
