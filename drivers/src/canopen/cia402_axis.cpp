#include "contourd/drivers/canopen/cia402_axis.hpp"

namespace contourd::drivers::canopen {

namespace {

using cia402::State;

std::uint16_t steady_controlword(State s) noexcept {
  switch (s) {
    case State::kReadyToSwitchOn:
      return cia402::controlword(cia402::Command::kShutdown);
    case State::kSwitchedOn:
      return cia402::controlword(cia402::Command::kSwitchOn);
    case State::kOperationEnabled:
      return cia402::controlword(cia402::Command::kEnableOperation);
    default:
      return cia402::controlword(cia402::Command::kDisableVoltage);
  }
}

std::uint16_t without_edges(std::uint16_t cw) noexcept {
  return static_cast<std::uint16_t>(cw & ~cia402::kCwFaultReset & ~cia402::kCwNewSetPoint);
}

}  // namespace

std::uint16_t Cia402Axis::next_controlword(State st) const noexcept {
  if ((st == State::kFault || st == State::kFaultReactionActive) && !allow_fault_reset_) {
    return without_edges(controlword_);
  }
  if (const auto cmd = cia402::next_command(st, want_, controlword_)) {
    return cia402::controlword(*cmd);
  }
  if (st == want_) return steady_controlword(st);
  return without_edges(controlword_);
}

AxisCommand Cia402Axis::cycle(std::uint16_t sw, bool enabled, std::int32_t target_counts,
                              std::int32_t actual_counts, bool profile_position) noexcept {
  AxisCommand out{next_controlword(cia402::decode_state(sw)), target_counts};
  if (profile_position) {
    if (!enabled) {
      phase_ = SetPointPhase::kIdle;
      set_point_counts_ = actual_counts;
    } else {
      out.controlword |= cia402::kCwChangeImmediately;
      const bool ack = (sw & cia402::kSwSetPointAcknowledge) != 0;
      if (phase_ == SetPointPhase::kAcknowledged && !ack) phase_ = SetPointPhase::kIdle;
      if (phase_ == SetPointPhase::kNewSetPoint && ack) phase_ = SetPointPhase::kAcknowledged;
      if (phase_ == SetPointPhase::kIdle && target_counts != set_point_counts_) {
        set_point_counts_ = target_counts;
        phase_ = SetPointPhase::kNewSetPoint;
      }
      if (phase_ == SetPointPhase::kNewSetPoint) out.controlword |= cia402::kCwNewSetPoint;
    }
    out.target_counts = set_point_counts_;
  }
  controlword_ = out.controlword;
  return out;
}

}  // namespace contourd::drivers::canopen
