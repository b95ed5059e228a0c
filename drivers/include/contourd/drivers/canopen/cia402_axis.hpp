#pragma once
/// @file
/// The master's side of one CiA 402 drive, without a bus: the controlword that walks the drive
/// toward the wanted state, and the profile-position set-point handshake (new set-point ->
/// set-point acknowledge -> acknowledge released). The arm driver keeps one per node and asks
/// it, at every SYNC, for the RPDO1 (controlword, target) from the drive's last statusword.
/// Pure code: RT-safe (noexcept, no allocation). Thread: one owner (the I/O thread).

#include <cstdint>

#include "contourd/drivers/canopen/cia402.hpp"

namespace contourd::drivers::canopen {

/// Where a profile-position set-point is in its handshake with the drive.
enum class SetPointPhase : std::uint8_t {
  kIdle,          ///< nothing outstanding: a changed target is sent as a new set-point
  kNewSetPoint,   ///< new set-point bit raised, waiting for the drive's acknowledge
  kAcknowledged,  ///< acknowledged (bit lowered), waiting for the acknowledge to drop
};

/// One RPDO1 toward a drive.
struct AxisCommand {
  std::uint16_t controlword = 0;
  std::int32_t target_counts = 0;
};

class Cia402Axis {
 public:
  /// The controlword toward want() from `st` (the drive's decoded state), given the last one
  /// sent: a transition command, the steady controlword of the wanted state once there, or
  /// the last controlword with fault reset and new set-point cleared (a drive in fault stays
  /// there until allow_fault_reset()).
  [[nodiscard]] std::uint16_t next_controlword(cia402::State st) const noexcept;

  /// One SYNC: the RPDO1 for target `target_counts` given the statusword `sw`. `enabled`: the
  /// drive is in Operation enabled and has reported. In profile position the target goes out
  /// through the set-point handshake (change immediately set; while not enabled the set-point
  /// follows `actual_counts`); in cyclic synchronous position it goes out as it is.
  AxisCommand cycle(std::uint16_t sw, bool enabled, std::int32_t target_counts,
                    std::int32_t actual_counts, bool profile_position) noexcept;

  /// The drive starts again from its present position (NMT start): nothing outstanding.
  void seed(std::int32_t actual_counts) noexcept {
    set_point_counts_ = actual_counts;
    phase_ = SetPointPhase::kIdle;
    controlword_ = 0;
  }
  void set_want(cia402::State want) noexcept { want_ = want; }
  void allow_fault_reset(bool allow) noexcept { allow_fault_reset_ = allow; }

  [[nodiscard]] cia402::State want() const noexcept { return want_; }
  [[nodiscard]] bool fault_reset_allowed() const noexcept { return allow_fault_reset_; }
  [[nodiscard]] std::uint16_t controlword() const noexcept { return controlword_; }
  [[nodiscard]] SetPointPhase phase() const noexcept { return phase_; }
  /// The profile-position set-point last sent (counts).
  [[nodiscard]] std::int32_t set_point_counts() const noexcept { return set_point_counts_; }

 private:
  std::uint16_t controlword_ = 0;
  cia402::State want_ = cia402::State::kSwitchOnDisabled;
  bool allow_fault_reset_ = false;
  SetPointPhase phase_ = SetPointPhase::kIdle;
  std::int32_t set_point_counts_ = 0;
};

}  // namespace contourd::drivers::canopen
