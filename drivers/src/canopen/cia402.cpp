#include "contourd/drivers/canopen/cia402.hpp"

namespace contourd::drivers::cia402 {

const char* to_string(Mode m) noexcept {
  switch (m) {
    case Mode::kNone:
      return "no mode";
    case Mode::kProfilePosition:
      return "profile position";
    case Mode::kVelocity:
      return "velocity";
    case Mode::kProfileVelocity:
      return "profile velocity";
    case Mode::kProfileTorque:
      return "profile torque";
    case Mode::kHoming:
      return "homing";
    case Mode::kInterpolatedPosition:
      return "interpolated position";
    case Mode::kCyclicSyncPosition:
      return "cyclic synchronous position";
    case Mode::kCyclicSyncVelocity:
      return "cyclic synchronous velocity";
    case Mode::kCyclicSyncTorque:
      return "cyclic synchronous torque";
  }
  return "unknown mode";
}

const char* to_string(Command c) noexcept {
  switch (c) {
    case Command::kShutdown:
      return "shutdown";
    case Command::kSwitchOn:
      return "switch on / disable operation";
    case Command::kEnableOperation:
      return "enable operation";
    case Command::kDisableVoltage:
      return "disable voltage";
    case Command::kQuickStop:
      return "quick stop";
    case Command::kFaultReset:
      return "fault reset";
  }
  return "unknown command";
}

const char* to_string(State s) noexcept {
  switch (s) {
    case State::kUnknown:
      return "unknown";
    case State::kNotReadyToSwitchOn:
      return "not ready to switch on";
    case State::kSwitchOnDisabled:
      return "switch on disabled";
    case State::kReadyToSwitchOn:
      return "ready to switch on";
    case State::kSwitchedOn:
      return "switched on";
    case State::kOperationEnabled:
      return "operation enabled";
    case State::kQuickStopActive:
      return "quick stop active";
    case State::kFaultReactionActive:
      return "fault reaction active";
    case State::kFault:
      return "fault";
  }
  return "unknown";
}

std::uint16_t statusword_bits(State s) noexcept {
  switch (s) {
    case State::kNotReadyToSwitchOn:
      return 0x0000;
    case State::kSwitchOnDisabled:
      return 0x0040;
    case State::kReadyToSwitchOn:
      return 0x0021;
    case State::kSwitchedOn:
      return 0x0023;
    case State::kOperationEnabled:
      return 0x0027;
    case State::kQuickStopActive:
      return 0x0007;
    case State::kFaultReactionActive:
      return 0x000F;
    case State::kFault:
      return 0x0008;
    case State::kUnknown:
      break;
  }
  return 0x0000;
}

namespace {
// Position of the four ordinary states on the way up; -1 for the others.
int rank(State s) noexcept {
  switch (s) {
    case State::kSwitchOnDisabled:
      return 0;
    case State::kReadyToSwitchOn:
      return 1;
    case State::kSwitchedOn:
      return 2;
    case State::kOperationEnabled:
      return 3;
    default:
      return -1;
  }
}
}  // namespace

std::optional<Command> next_command(State current, State target,
                                    std::uint16_t last_controlword) noexcept {
  const int want = rank(target);
  if (want < 0) return std::nullopt;
  switch (current) {
    case State::kFault:
      if (last_controlword & kCwFaultReset) return Command::kDisableVoltage;
      return Command::kFaultReset;
    case State::kQuickStopActive:
      return Command::kDisableVoltage;
    case State::kNotReadyToSwitchOn:
    case State::kFaultReactionActive:
    case State::kUnknown:
      return std::nullopt;
    default:
      break;
  }
  const int have = rank(current);
  if (have == want) return std::nullopt;
  if (have < want) {
    switch (have) {
      case 0:
        return Command::kShutdown;
      case 1:
        return Command::kSwitchOn;
      default:
        return Command::kEnableOperation;
    }
  }
  switch (have) {
    case 3:
      return kDisableOperation;
    case 2:
      return Command::kShutdown;
    default:
      return Command::kDisableVoltage;
  }
}

Command decode_command(std::uint16_t cw) noexcept {
  if (cw & kCwFaultReset) return Command::kFaultReset;
  if ((cw & 0x02) == 0) return Command::kDisableVoltage;
  if ((cw & 0x04) == 0) return Command::kQuickStop;
  if ((cw & 0x01) == 0) return Command::kShutdown;
  if ((cw & 0x08) == 0) return Command::kSwitchOn;
  return Command::kEnableOperation;
}

State device_transition(State current, std::uint16_t cw, std::uint16_t previous_cw,
                        bool fault_cause_gone) noexcept {
  if (current == State::kFault) {
    const bool reset_edge = (cw & kCwFaultReset) && !(previous_cw & kCwFaultReset);
    return reset_edge && fault_cause_gone ? State::kSwitchOnDisabled : State::kFault;
  }
  using C = Command;
  const C c = decode_command(static_cast<std::uint16_t>(cw & ~kCwFaultReset));
  switch (current) {
    case State::kSwitchOnDisabled:
    case State::kNotReadyToSwitchOn:
      return c == C::kShutdown ? State::kReadyToSwitchOn : current;
    case State::kReadyToSwitchOn:
      if (c == C::kSwitchOn) return State::kSwitchedOn;
      if (c == C::kEnableOperation) return State::kOperationEnabled;  // transitions 3 + 4
      if (c == C::kQuickStop || c == C::kDisableVoltage) return State::kSwitchOnDisabled;
      return current;
    case State::kSwitchedOn:
      if (c == C::kEnableOperation) return State::kOperationEnabled;
      if (c == C::kShutdown) return State::kReadyToSwitchOn;
      if (c == C::kQuickStop || c == C::kDisableVoltage) return State::kSwitchOnDisabled;
      return current;
    case State::kOperationEnabled:
      if (c == C::kSwitchOn) return State::kSwitchedOn;
      if (c == C::kShutdown) return State::kReadyToSwitchOn;
      if (c == C::kDisableVoltage) return State::kSwitchOnDisabled;
      if (c == C::kQuickStop) return State::kQuickStopActive;
      return current;
    case State::kQuickStopActive:
      if (c == C::kDisableVoltage) return State::kSwitchOnDisabled;
      if (c == C::kEnableOperation) return State::kOperationEnabled;  // transition 16
      return current;
    default:
      return current;
  }
}

}  // namespace contourd::drivers::cia402
