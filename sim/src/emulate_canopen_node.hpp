#pragma once
// Private to sim/: one emulated CANopen drive (CanopenServer::Node), shared by the CiA 301 node
// (emulate_canopen.cpp: object dictionary, NMT, heartbeat, SDO server, PDOs, SYNC, EMCY) and the
// CiA 402 drive on it (emulate_cia402.cpp: device control, profile position, following error).
// Choices the standards leave open follow docs/canopen-bring-up.md; sim/README.md summarises them.
#include <array>
#include <cstdint>
#include <vector>

#include "contourd/drivers/canopen/sdo.hpp"
#include "contourd/drivers/canopen/slave_od.hpp"
#include "contourd/drivers/canopen/slave_sdo.hpp"
#include "emulate_can.hpp"

namespace contourd::sim::detail {

namespace co = drivers::canopen;
namespace ds = drivers::cia402;
using co::NmtState;
using ds::State;

using Access = co::OdAccess;
using co::OdEntry;

/// An SDO abort code as it goes on the wire (0: no abort).
using A = co::SdoAbort;
inline constexpr std::uint32_t abort_code(A a) noexcept { return static_cast<std::uint32_t>(a); }

inline constexpr std::uint16_t kEmcyHeartbeat = 0x8130;
inline constexpr std::uint16_t kEmcyPdoLength = 0x8210;
inline constexpr std::uint16_t kEmcyFollowing = 0x8611;

inline constexpr int kPdos = 4;
inline constexpr const char* kDeviceName = "contourd emulated CiA 402 drive";
inline constexpr const char* kHardwareVersion = "ODE 1";
inline constexpr const char* kSoftwareVersion = "contour-sim 1.0";

inline bool powered(State s) noexcept {
  return s == State::kReadyToSwitchOn || s == State::kSwitchedOn || s == State::kOperationEnabled ||
         s == State::kQuickStopActive || s == State::kFaultReactionActive;
}

struct CanopenServer::Node {
  EmulatedDrive cfg;
  double lower_rad = -1e9, upper_rad = 1e9;
  co::ObjectDictionary od;

  // NMT
  NmtState nmt = NmtState::kPreOperational;
  bool booting = false;
  double boot_at_s = 0.0;
  double boot_late_s = -1.0;  // armed for the next reset when >= 0
  bool silent = false;
  bool heartbeat_stopped = false;
  double next_heartbeat_s = 0.0;
  // Heartbeat consumer (the master)
  bool master_seen = false;
  bool master_lost = false;
  double master_heartbeat_s = 0.0;

  // SDO server
  co::SdoServer sdo;

  // PDOs
  struct Rpdo {
    std::array<std::uint8_t, 8> data{};
    bool pending = false;
  };
  std::array<Rpdo, kPdos> rpdo{};
  struct Tpdo {
    std::uint32_t syncs = 0;
    std::array<std::uint8_t, 8> last{};
    std::uint8_t last_len = 0;
    bool sent = false;
    double last_sent_s = -1e9;
  };
  std::array<Tpdo, kPdos> tpdo{};

  // CiA 402 drive
  State state = State::kSwitchOnDisabled;
  std::uint16_t cw = 0;
  std::uint16_t error_code = 0;
  std::uint8_t error_register = 0;
  bool have_present = false;
  double present_rad = 0.0, velocity_rad_s = 0.0;
  std::int32_t actual = 0, velocity_counts = 0;
  double hold_rad = 0.0;
  double demand_counts = 0.0;
  bool limit = false;
  bool following_error = false;
  double following_ms = 0.0;
  // Profile position
  double pp_pos = 0.0, pp_vel = 0.0, pp_goal = 0.0;
  bool pp_has_next = false;
  double pp_next = 0.0;
  bool pp_ack = false;

  // ---- object dictionary ----
  void add(std::uint16_t index, std::uint8_t sub, std::uint8_t size, Access a, std::uint32_t def,
           bool mappable = false, bool is_signed = false, const char* text = nullptr) {
    od.add(index, sub, size, a, def, mappable, is_signed, text);
  }

  void build(std::int32_t min_counts, std::int32_t max_counts) {
    const std::uint32_t n = cfg.node_id;
    add(0x1000, 0, 4, Access::kConst, kDeviceType);
    add(0x1001, 0, 1, Access::kRo, 0);
    add(0x1008, 0, 0, Access::kConst, 0, false, false, kDeviceName);
    add(0x1009, 0, 0, Access::kConst, 0, false, false, kHardwareVersion);
    add(0x100A, 0, 0, Access::kConst, 0, false, false, kSoftwareVersion);
    add(0x1016, 0, 1, Access::kConst, 1);
    add(0x1016, 1, 4, Access::kRw, 0);
    add(0x1017, 0, 2, Access::kRw, 0);
    add(0x1018, 0, 1, Access::kConst, 4);
    add(0x1018, 1, 4, Access::kConst, kVendorId);
    add(0x1018, 2, 4, Access::kConst, kProductCode);
    add(0x1018, 3, 4, Access::kConst, 0x00010000);
    add(0x1018, 4, 4, Access::kConst, 0x00C1A000 + n);
    add(0x1019, 0, 1, Access::kRw, 0);
    for (std::uint16_t k = 0; k < kPdos; ++k) {
      add(static_cast<std::uint16_t>(0x1400 + k), 0, 1, Access::kConst, 2);
      add(static_cast<std::uint16_t>(0x1400 + k), 1, 4, Access::kRw,
          co::kPdoCobIdInvalid | (0x200U + 0x100U * k + n));
      add(static_cast<std::uint16_t>(0x1400 + k), 2, 1, Access::kRw, co::kPdoEventDriven);
    }
    for (std::uint16_t k = 0; k < kPdos; ++k) {
      add(static_cast<std::uint16_t>(0x1600 + k), 0, 1, Access::kRw, 0);
      for (std::uint8_t s = 1; s <= 8; ++s)
        add(static_cast<std::uint16_t>(0x1600 + k), s, 4, Access::kRw, 0);
    }
    for (std::uint16_t k = 0; k < kPdos; ++k) {
      const auto i = static_cast<std::uint16_t>(0x1800 + k);
      add(i, 0, 1, Access::kConst, 5);
      add(i, 1, 4, Access::kRw,
          co::kPdoCobIdInvalid | co::kPdoCobIdNoRtr | (0x180U + 0x100U * k + n));
      add(i, 2, 1, Access::kRw, co::kPdoEventDriven);
      add(i, 3, 2, Access::kRw, 0);
      add(i, 5, 2, Access::kRw, 0);
    }
    for (std::uint16_t k = 0; k < kPdos; ++k) {
      add(static_cast<std::uint16_t>(0x1A00 + k), 0, 1, Access::kRw, 0);
      for (std::uint8_t s = 1; s <= 8; ++s)
        add(static_cast<std::uint16_t>(0x1A00 + k), s, 4, Access::kRw, 0);
    }
    add(ds::kErrorCode, 0, 2, Access::kRo, 0);
    add(ds::kControlword, 0, 2, Access::kRw, 0, true);
    add(ds::kStatusword, 0, 2, Access::kRo, 0, true);
    add(ds::kModesOfOperation, 0, 1, Access::kRw, 0, true, true);
    add(ds::kModesOfOperationDisplay, 0, 1, Access::kRo, 0, true, true);
    add(ds::kPositionActualValue, 0, 4, Access::kRo, 0, true, true);
    add(ds::kFollowingErrorWindow, 0, 4, Access::kRw, 0x7FFFFFFF);
    add(0x6066, 0, 2, Access::kRw, 10);
    add(0x6067, 0, 4, Access::kRw, 20);
    add(ds::kVelocityActualValue, 0, 4, Access::kRo, 0, true, true);
    add(ds::kTargetPosition, 0, 4, Access::kRw, 0, true, true);
    add(ds::kSoftwarePositionLimit, 0, 1, Access::kConst, 2);
    add(ds::kSoftwarePositionLimit, 1, 4, Access::kRw, static_cast<std::uint32_t>(min_counts),
        false, true);
    add(ds::kSoftwarePositionLimit, 2, 4, Access::kRw, static_cast<std::uint32_t>(max_counts),
        false, true);
    add(ds::kProfileVelocity, 0, 4, Access::kRw, 20000);
    add(ds::kProfileAcceleration, 0, 4, Access::kRw, 50000);
    add(ds::kProfileDeceleration, 0, 4, Access::kRw, 50000);
    add(ds::kInterpolationTimePeriod, 0, 1, Access::kConst, 2);
    add(ds::kInterpolationTimePeriod, 1, 1, Access::kRw, 1);
    add(ds::kInterpolationTimePeriod, 2, 1, Access::kRw, static_cast<std::uint8_t>(-3), false,
        true);
    add(ds::kSupportedDriveModes, 0, 4, Access::kRo, kSupportedModes);
    od.sort();
  }

  OdEntry* entry(std::uint16_t index, std::uint8_t sub) noexcept { return od.entry(index, sub); }
  OdEntry* lookup(std::uint16_t index, std::uint8_t sub, std::uint32_t& code) noexcept {
    return od.lookup(index, sub, code);
  }
  std::uint32_t u32(std::uint16_t index, std::uint8_t sub = 0) noexcept {
    return od.u32(index, sub);
  }
  std::int64_t i64(std::uint16_t index, std::uint8_t sub = 0) noexcept {
    return od.i64(index, sub);
  }
  void set(std::uint16_t index, std::uint8_t sub, std::uint32_t v) noexcept {
    od.set(index, sub, v);
  }

  [[nodiscard]] std::int8_t mode() noexcept {
    return static_cast<std::int8_t>(u32(ds::kModesOfOperation));
  }
  [[nodiscard]] double rad(double counts) const noexcept {
    return drive_rad_from_counts(cfg, counts);
  }
  [[nodiscard]] double counts(double r) const noexcept { return drive_counts_from_rad(cfg, r); }

  std::uint16_t statusword() noexcept {
    std::uint16_t sw = ds::statusword_bits(state) | ds::kSwRemote;
    if (powered(state)) sw |= ds::kSwVoltageEnabled;
    if (state == State::kOperationEnabled) {
      const double window = static_cast<double>(u32(0x6067));
      const auto m = static_cast<ds::Mode>(mode());
      if (m == ds::Mode::kProfilePosition) {
        const bool done = pp_pos == pp_goal && pp_vel == 0.0 && !pp_has_next;
        const bool halted = (cw & ds::kCwHalt) != 0 && pp_vel == 0.0;
        if ((done && std::abs(pp_goal - actual) <= window) || halted) sw |= ds::kSwTargetReached;
        if (pp_ack) sw |= ds::kSwSetPointAcknowledge;
      } else if (m == ds::Mode::kCyclicSyncPosition) {
        sw |= ds::kSwSetPointAcknowledge;  // CSP bit 12: the drive follows the target (bit 10
                                           // reserved)
      }
    }
    if (limit) sw |= ds::kSwInternalLimit;
    if (following_error) sw |= ds::kSwFollowingError;
    return sw;
  }

  /// Dynamic objects brought up to date before a read or a TPDO.
  void refresh() noexcept {
    set(ds::kStatusword, 0, statusword());
    set(0x1001, 0, error_register);
    set(ds::kErrorCode, 0, error_code);
    set(ds::kModesOfOperationDisplay, 0, u32(ds::kModesOfOperation));
    set(ds::kPositionActualValue, 0, static_cast<std::uint32_t>(actual));
    set(ds::kVelocityActualValue, 0, static_cast<std::uint32_t>(velocity_counts));
  }

  void reset_od(bool communication_only) noexcept { od.reset(communication_only); }

  [[nodiscard]] bool pdo_valid(std::uint16_t comm_index) noexcept {
    return (u32(comm_index, 1) & co::kPdoCobIdInvalid) == 0;
  }
};

// ---- the CiA 402 drive (emulate_cia402.cpp) ----
/// Where the motor is becomes the set-point held (leaving Operation enabled, a fault).
void hold_here(CanopenServer::Node& n) noexcept;
void begin_enabled(CanopenServer::Node& n) noexcept;
/// Fault with EMCY `code`.
void enter_fault(CanopenServer& s, CanopenServer::Node& n, std::uint16_t code,
                 std::vector<Frame>& out);
/// A target inside the software position limits (0x607D), flagging the clamp.
double clamp_target(CanopenServer::Node& n, double target) noexcept;
/// A controlword received (SDO or RPDO): the state machine and the profile-position handshake.
void apply_controlword(CanopenServer& s, CanopenServer::Node& n, std::uint16_t cw,
                       std::vector<Frame>& out);

// ---- the CiA 301 node (emulate_canopen.cpp) ----
/// An EMCY frame (nothing while Stopped, silent or booting).
void emcy(CanopenServer& s, CanopenServer::Node& n, std::uint16_t code, std::vector<Frame>& out);

}  // namespace contourd::sim::detail
