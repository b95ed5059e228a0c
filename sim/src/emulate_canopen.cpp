// The CANopen side of the emulated cell: one CiA 402 servo drive per joint of the ODE arm, each a
// CiA 301 node (NMT, boot-up, heartbeat producer and consumer, SDO server, PDOs, SYNC, EMCY).
// Choices the standards leave open follow docs/canopen-bring-up.md; sim/README.md summarises them.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <numbers>

#include "contourd/drivers/bytes.hpp"
#include "contourd/drivers/canopen/sdo.hpp"
#include "contourd/drivers/canopen/slave_od.hpp"
#include "emulate_can.hpp"

namespace contourd::sim::detail {

namespace co = drivers::canopen;
namespace ds = drivers::cia402;
namespace bytes = drivers::bytes;
using co::NmtState;
using ds::State;

std::int32_t drive_counts_from_rad(const EmulatedDrive& d, double rad) noexcept {
  const double c = std::round(rad * d.gear_ratio * d.counts_per_revolution / (2.0 * std::numbers::pi));
  return static_cast<std::int32_t>(d.zero_offset_counts + d.direction * static_cast<std::int64_t>(c));
}

double drive_rad_from_counts(const EmulatedDrive& d, double counts) noexcept {
  return (counts - d.zero_offset_counts) * d.direction * 2.0 * std::numbers::pi /
         (d.gear_ratio * d.counts_per_revolution);
}

namespace {

using Access = co::OdAccess;
using co::OdEntry;

/// An SDO abort code as it goes on the wire (0: no abort).
using A = co::SdoAbort;
constexpr std::uint32_t abort_code(A a) noexcept { return static_cast<std::uint32_t>(a); }

constexpr std::uint16_t kEmcyHeartbeat = 0x8130;
constexpr std::uint16_t kEmcyPdoLength = 0x8210;
constexpr std::uint16_t kEmcyFollowing = 0x8611;

constexpr int kPdos = 4;
constexpr const char* kDeviceName = "contourd emulated CiA 402 drive";
constexpr const char* kHardwareVersion = "ODE 1";
constexpr const char* kSoftwareVersion = "contour-sim 1.0";

bool powered(State s) noexcept {
  return s == State::kReadyToSwitchOn || s == State::kSwitchedOn || s == State::kOperationEnabled ||
         s == State::kQuickStopActive || s == State::kFaultReactionActive;
}

}  // namespace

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
  enum class Sdo : std::uint8_t { kIdle, kUpload, kDownload } sdo = Sdo::kIdle;
  std::uint16_t sdo_index = 0;
  std::uint8_t sdo_sub = 0;
  bool sdo_toggle = false;
  std::array<std::uint8_t, 64> sdo_buf{};
  std::size_t sdo_len = 0;  // upload: total; download: received
  std::size_t sdo_pos = 0;
  std::size_t sdo_expected = 0;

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
      add(static_cast<std::uint16_t>(0x1400 + k), 1, 4, Access::kRw, co::kPdoCobIdInvalid | (0x200U + 0x100U * k + n));
      add(static_cast<std::uint16_t>(0x1400 + k), 2, 1, Access::kRw, co::kPdoEventDriven);
    }
    for (std::uint16_t k = 0; k < kPdos; ++k) {
      add(static_cast<std::uint16_t>(0x1600 + k), 0, 1, Access::kRw, 0);
      for (std::uint8_t s = 1; s <= 8; ++s) add(static_cast<std::uint16_t>(0x1600 + k), s, 4, Access::kRw, 0);
    }
    for (std::uint16_t k = 0; k < kPdos; ++k) {
      const auto i = static_cast<std::uint16_t>(0x1800 + k);
      add(i, 0, 1, Access::kConst, 5);
      add(i, 1, 4, Access::kRw, co::kPdoCobIdInvalid | co::kPdoCobIdNoRtr | (0x180U + 0x100U * k + n));
      add(i, 2, 1, Access::kRw, co::kPdoEventDriven);
      add(i, 3, 2, Access::kRw, 0);
      add(i, 5, 2, Access::kRw, 0);
    }
    for (std::uint16_t k = 0; k < kPdos; ++k) {
      add(static_cast<std::uint16_t>(0x1A00 + k), 0, 1, Access::kRw, 0);
      for (std::uint8_t s = 1; s <= 8; ++s) add(static_cast<std::uint16_t>(0x1A00 + k), s, 4, Access::kRw, 0);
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
    add(ds::kSoftwarePositionLimit, 1, 4, Access::kRw, static_cast<std::uint32_t>(min_counts), false, true);
    add(ds::kSoftwarePositionLimit, 2, 4, Access::kRw, static_cast<std::uint32_t>(max_counts), false, true);
    add(ds::kProfileVelocity, 0, 4, Access::kRw, 20000);
    add(ds::kProfileAcceleration, 0, 4, Access::kRw, 50000);
    add(ds::kProfileDeceleration, 0, 4, Access::kRw, 50000);
    add(ds::kInterpolationTimePeriod, 0, 1, Access::kConst, 2);
    add(ds::kInterpolationTimePeriod, 1, 1, Access::kRw, 1);
    add(ds::kInterpolationTimePeriod, 2, 1, Access::kRw, static_cast<std::uint8_t>(-3), false, true);
    add(ds::kSupportedDriveModes, 0, 4, Access::kRo, kSupportedModes);
    od.sort();
  }

  OdEntry* entry(std::uint16_t index, std::uint8_t sub) noexcept { return od.entry(index, sub); }
  OdEntry* lookup(std::uint16_t index, std::uint8_t sub, std::uint32_t& code) noexcept {
    return od.lookup(index, sub, code);
  }
  std::uint32_t u32(std::uint16_t index, std::uint8_t sub = 0) noexcept { return od.u32(index, sub); }
  std::int64_t i64(std::uint16_t index, std::uint8_t sub = 0) noexcept { return od.i64(index, sub); }
  void set(std::uint16_t index, std::uint8_t sub, std::uint32_t v) noexcept { od.set(index, sub, v); }

  [[nodiscard]] std::int8_t mode() noexcept { return static_cast<std::int8_t>(u32(ds::kModesOfOperation)); }
  [[nodiscard]] double rad(double counts) const noexcept { return drive_rad_from_counts(cfg, counts); }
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
        sw |= ds::kSwSetPointAcknowledge;  // CSP bit 12: the drive follows the target (bit 10 reserved)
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

CanopenServer::CanopenServer(std::vector<EmulatedDrive> drives, std::span<const tracker::JointSpec> joints) {
  nodes_.resize(drives.size());
  for (std::size_t i = 0; i < drives.size(); ++i) {
    Node& n = nodes_[i];
    n.cfg = drives[i];
    if (!co::valid_node_id(n.cfg.node_id)) {
      throw std::invalid_argument("CAN emulator: node ID " + std::to_string(n.cfg.node_id) + " is not 1..127");
    }
    if (n.cfg.counts_per_revolution <= 0 || !(n.cfg.gear_ratio > 0.0) || (n.cfg.direction != 1 && n.cfg.direction != -1)) {
      throw std::invalid_argument("CAN emulator: node " + std::to_string(n.cfg.node_id) +
                                  ": counts_per_revolution and gear_ratio must be > 0, direction +1 or -1");
    }
    for (std::size_t j = 0; j < i; ++j) {
      if (nodes_[j].cfg.node_id == n.cfg.node_id) {
        throw std::invalid_argument("CAN emulator: node ID " + std::to_string(n.cfg.node_id) + " used twice");
      }
    }
    if (i < joints.size()) {
      n.lower_rad = joints[i].lower_rad;
      n.upper_rad = joints[i].upper_rad;
    }
    const std::int32_t a = drive_counts_from_rad(n.cfg, n.lower_rad);
    const std::int32_t b = drive_counts_from_rad(n.cfg, n.upper_rad);
    n.build(std::min(a, b), std::max(a, b));
  }
}

CanopenServer::~CanopenServer() = default;

CanopenServer::Node* CanopenServer::find(std::uint8_t node) noexcept {
  for (auto& n : nodes_) {
    if (n.cfg.node_id == node) return &n;
  }
  return nullptr;
}
const CanopenServer::Node* CanopenServer::find(std::uint8_t node) const noexcept {
  for (const auto& n : nodes_) {
    if (n.cfg.node_id == node) return &n;
  }
  return nullptr;
}
bool CanopenServer::has_node(std::uint8_t node) const noexcept { return find(node) != nullptr; }
std::size_t CanopenServer::size() const noexcept { return nodes_.size(); }

// ---- the drive ---------------------------------------------------------------------------------

static void emcy(CanopenServer& s, CanopenServer::Node& n, std::uint16_t code, std::vector<Frame>& out);

static void hold_here(CanopenServer::Node& n) noexcept {
  n.hold_rad = n.present_rad;
  n.demand_counts = n.actual;
  n.following_error = false;
  n.following_ms = 0.0;
}

static void begin_enabled(CanopenServer::Node& n) noexcept {
  n.state = State::kOperationEnabled;
  n.pp_pos = n.pp_goal = n.actual;
  n.pp_vel = 0.0;
  n.pp_has_next = false;
  n.pp_ack = false;
  n.demand_counts = n.actual;
  n.following_error = false;
  n.following_ms = 0.0;
}

static void enter_fault(CanopenServer& s, CanopenServer::Node& n, std::uint16_t code, std::vector<Frame>& out) {
  if (n.state != State::kFault) hold_here(n);
  n.state = State::kFault;
  n.error_code = code;
  n.error_register = co::emcy_error_register(code);
  emcy(s, n, code, out);
}

static void emcy(CanopenServer& s, CanopenServer::Node& n, std::uint16_t code, std::vector<Frame>& out) {
  if (n.nmt == NmtState::kStopped || n.silent || n.booting) return;
  co::Emcy e;
  e.node = n.cfg.node_id;
  e.error_code = code;
  e.error_register = code == 0 ? 0 : n.error_register;
  out.push_back(co::emcy_frame(e));
  ++s.emcys;
}

static double clamp_target(CanopenServer::Node& n, double target) noexcept {
  const double lo = static_cast<double>(n.i64(ds::kSoftwarePositionLimit, 1));
  const double hi = static_cast<double>(n.i64(ds::kSoftwarePositionLimit, 2));
  if (lo <= hi && (target < lo || target > hi)) {
    n.limit = true;
    return std::clamp(target, lo, hi);
  }
  n.limit = false;
  return target;
}

static void apply_controlword(CanopenServer& s, CanopenServer::Node& n, std::uint16_t cw, std::vector<Frame>& out) {
  const std::uint16_t prev = n.cw;
  n.cw = cw;
  n.set(ds::kControlword, 0, cw);
  const State before = n.state;
  const State after = ds::device_transition(before, cw, prev, !n.master_lost);
  if (before == State::kFault) {
    if (after != State::kFault) {
      n.error_code = 0;
      n.error_register = 0;
      n.state = after;
      emcy(s, n, 0x0000, out);
    }
    return;
  }
  if (before == State::kOperationEnabled && after != State::kOperationEnabled) hold_here(n);
  if (after == State::kOperationEnabled && before != State::kOperationEnabled) begin_enabled(n);
  else n.state = after;
  // Profile position: the new set-point handshake (bit 4), change immediately (bit 5),
  // relative (bit 6).
  if (n.state == State::kOperationEnabled && static_cast<ds::Mode>(n.mode()) == ds::Mode::kProfilePosition) {
    if ((cw & ds::kCwNewSetPoint) && !(prev & ds::kCwNewSetPoint)) {
      double t = static_cast<double>(n.i64(ds::kTargetPosition));
      if (cw & ds::kCwRelative) t += n.pp_has_next ? n.pp_next : n.pp_goal;
      t = clamp_target(n, t);
      const bool idle = n.pp_pos == n.pp_goal && n.pp_vel == 0.0;
      if ((cw & ds::kCwChangeImmediately) || idle) {
        n.pp_goal = t;
        n.pp_has_next = false;
        n.pp_ack = true;
      } else if (!n.pp_has_next) {
        n.pp_next = t;
        n.pp_has_next = true;
        n.pp_ack = true;
      }
    }
  }
  if (!(cw & ds::kCwNewSetPoint)) n.pp_ack = false;
}

static void reset_node(CanopenServer& s, CanopenServer::Node& n, bool communication_only, double now_s,
                       std::vector<Frame>& out) {
  n.reset_od(communication_only);
  n.nmt = NmtState::kPreOperational;
  n.sdo = CanopenServer::Node::Sdo::kIdle;
  for (auto& r : n.rpdo) r = {};
  for (auto& t : n.tpdo) t = {};
  n.master_seen = n.master_lost = false;
  n.state = State::kSwitchOnDisabled;
  n.cw = 0;
  n.error_code = 0;
  n.error_register = 0;
  n.limit = false;
  hold_here(n);
  if (n.boot_late_s >= 0.0) {
    n.booting = true;
    n.boot_at_s = now_s + n.boot_late_s;
    n.boot_late_s = -1.0;
    return;
  }
  n.booting = false;
  n.next_heartbeat_s = now_s + n.u32(0x1017) * 1e-3;
  if (!n.silent) {
    out.push_back(co::heartbeat_frame(n.cfg.node_id, NmtState::kBootUp));
    ++s.boot_ups;
  }
}

// ---- SDO ---------------------------------------------------------------------------------------

static std::uint32_t check_map_entry(CanopenServer::Node& n, std::uint32_t value, bool receive) noexcept {
  const auto m = co::decode_pdo_mapping_entry(value);
  const OdEntry* e = n.entry(m.index, m.sub);
  if (e == nullptr || !e->mappable || e->size * 8 != m.bits) return abort_code(A::kNotMappable);
  if (receive && e->access != Access::kRw) return abort_code(A::kNotMappable);
  return 0;
}

/// Validates and stores a write, with its side effects; returns the abort code (0: done).
static std::uint32_t write_entry(CanopenServer& s, CanopenServer::Node& n, OdEntry& e, std::uint32_t v,
                                 double now_s, std::vector<Frame>& out) {
  const std::uint16_t idx = e.index;
  const bool rpdo_comm = idx >= 0x1400 && idx < 0x1400 + kPdos;
  const bool tpdo_comm = idx >= 0x1800 && idx < 0x1800 + kPdos;
  const bool rpdo_map = idx >= 0x1600 && idx < 0x1600 + kPdos;
  const bool tpdo_map = idx >= 0x1A00 && idx < 0x1A00 + kPdos;
  if (idx == 0x1019 && (v == 1 || v > 240)) return abort_code(A::kInvalidValue);
  if (rpdo_comm || tpdo_comm) {
    const bool valid_now = (n.u32(idx, 1) & co::kPdoCobIdInvalid) == 0;
    if (e.sub == 1) {
      if (v & co::kPdoCobIdInvalid) {
        // disabling is always allowed
      } else if ((v & 0x20000000U) || (v & 0x1FFFF800U)) {
        return abort_code(A::kInvalidValue);  // 29-bit identifiers are not supported
      } else if (valid_now && (v & 0x7FF) != (e.value & 0x7FF)) {
        return abort_code(A::kInvalidValue);  // the COB-ID of a valid PDO cannot change
      }
    } else if (e.sub == 2) {
      const bool ok = v <= 240 || (tpdo_comm ? v >= 252 : v >= 254);
      if (!ok) return abort_code(A::kInvalidValue);
    } else if (e.sub == 3 && valid_now) {
      return abort_code(A::kInvalidValue);  // inhibit time only while the PDO is disabled
    }
  }
  if (rpdo_map || tpdo_map) {
    const auto comm = static_cast<std::uint16_t>((rpdo_map ? 0x1400 : 0x1800) + (idx & 0xFF));
    if (n.pdo_valid(comm)) return abort_code(A::kParameterIncompatible);
    if (e.sub == 0) {
      if (v > 8) return abort_code(A::kValueTooHigh);
      unsigned bits = 0;
      for (std::uint8_t i = 1; i <= v; ++i) {
        const std::uint32_t m = n.u32(idx, i);
        if (const auto code = check_map_entry(n, m, rpdo_map)) return code;
        bits += m & 0xFF;
      }
      if (bits > 64) return abort_code(A::kPdoTooLong);
    } else {
      if (n.u32(idx, 0) != 0) return abort_code(A::kParameterIncompatible);
      if (const auto code = check_map_entry(n, v, rpdo_map)) return code;
    }
  }
  if (idx == ds::kModesOfOperation) {
    const auto m = static_cast<std::int8_t>(v);
    if (m != 0 && m != 1 && m != 8) return abort_code(A::kInvalidValue);
  }
  if (idx == ds::kControlword) {
    apply_controlword(s, n, static_cast<std::uint16_t>(v), out);
    return 0;
  }
  const std::uint32_t old = e.value;
  e.value = v;
  if (idx == 0x1017) n.next_heartbeat_s = now_s + v * 1e-3;
  if (idx == 0x1016) n.master_seen = n.master_lost = false;
  if ((rpdo_comm || tpdo_comm) && e.sub == 1 && (old & co::kPdoCobIdInvalid) && !(v & co::kPdoCobIdInvalid)) {
    if (tpdo_comm) n.tpdo[idx & 0xFF] = {};
    else n.rpdo[idx & 0xFF] = {};
  }
  if (idx == ds::kModesOfOperation && static_cast<std::int8_t>(old) != static_cast<std::int8_t>(v) &&
      n.state == State::kOperationEnabled) {
    n.pp_pos = n.pp_goal = n.demand_counts;
    n.pp_vel = 0.0;
    n.pp_has_next = false;
  }
  return 0;
}

static void sdo_server(CanopenServer& s, CanopenServer::Node& n, const Frame& f, double now_s, std::vector<Frame>& out) {
  if (f.len != 8) return;  // CiA 301: SDO frames are 8 bytes
  ++s.sdo_requests;
  const std::uint8_t id = n.cfg.node_id;
  using K = co::SdoMessage::Kind;
  using Sdo = CanopenServer::Node::Sdo;
  const co::SdoMessage m = co::decode_sdo(f);
  auto abort = [&](std::uint16_t index, std::uint8_t sub, std::uint32_t code) {
    out.push_back(co::sdo_abort(id, index, sub, code, true));
    n.sdo = Sdo::kIdle;
    ++s.sdo_aborts;
  };
  std::uint32_t code = 0;
  switch (m.kind) {
    case K::kUploadRequest: {
      n.sdo = Sdo::kIdle;
      OdEntry* e = n.lookup(m.index, m.sub, code);
      if (e == nullptr) return abort(m.index, m.sub, code);
      n.refresh();
      if (e->size > 0) {
        std::array<std::uint8_t, 4> b{};
        bytes::put_u32_le(b, e->value);
        out.push_back(co::sdo_upload_expedited_reply(id, m.index, m.sub, std::span(b.data(), e->size)));
        return;
      }
      const std::size_t len = std::min(std::strlen(e->text), n.sdo_buf.size());
      std::memcpy(n.sdo_buf.data(), e->text, len);
      if (len <= 4) {
        out.push_back(co::sdo_upload_expedited_reply(id, m.index, m.sub, std::span(n.sdo_buf.data(), len)));
        return;
      }
      out.push_back(co::sdo_upload_segmented_reply(id, m.index, m.sub, static_cast<std::uint32_t>(len)));
      n.sdo = Sdo::kUpload;
      n.sdo_index = m.index;
      n.sdo_sub = m.sub;
      n.sdo_len = len;
      n.sdo_pos = 0;
      n.sdo_toggle = false;
      return;
    }
    case K::kUploadSegmentRequest: {
      if (n.sdo != Sdo::kUpload) return abort(n.sdo_index, n.sdo_sub, abort_code(A::kInvalidCommand));
      if (m.toggle != n.sdo_toggle) return abort(n.sdo_index, n.sdo_sub, abort_code(A::kToggleNotAlternated));
      const std::size_t k = std::min<std::size_t>(7, n.sdo_len - n.sdo_pos);
      const bool last = n.sdo_pos + k == n.sdo_len;
      out.push_back(co::sdo_upload_segment_reply(id, n.sdo_toggle, std::span(n.sdo_buf.data() + n.sdo_pos, k), last));
      n.sdo_pos += k;
      n.sdo_toggle = !n.sdo_toggle;
      if (last) n.sdo = Sdo::kIdle;
      return;
    }
    case K::kDownloadExpedited: {
      n.sdo = Sdo::kIdle;
      OdEntry* e = n.lookup(m.index, m.sub, code);
      if (e == nullptr) return abort(m.index, m.sub, code);
      if (e->access != Access::kRw) return abort(m.index, m.sub, abort_code(A::kWriteReadOnly));
      if (m.size_indicated && m.data_size != e->size) return abort(m.index, m.sub, abort_code(A::kLengthMismatch));
      std::array<std::uint8_t, 4> b{};
      std::copy_n(m.bytes.begin(), e->size, b.begin());
      if ((code = write_entry(s, n, *e, bytes::get_u32_le(b), now_s, out)) != 0) return abort(m.index, m.sub, code);
      out.push_back(co::sdo_download_reply(id, m.index, m.sub));
      return;
    }
    case K::kDownloadInitiate: {
      n.sdo = Sdo::kIdle;
      OdEntry* e = n.lookup(m.index, m.sub, code);
      if (e == nullptr) return abort(m.index, m.sub, code);
      if (e->access != Access::kRw) return abort(m.index, m.sub, abort_code(A::kWriteReadOnly));
      if (m.size_indicated && m.size != e->size) return abort(m.index, m.sub, abort_code(A::kLengthMismatch));
      n.sdo = Sdo::kDownload;
      n.sdo_index = m.index;
      n.sdo_sub = m.sub;
      n.sdo_len = 0;
      n.sdo_expected = e->size;
      n.sdo_toggle = false;
      out.push_back(co::sdo_download_reply(id, m.index, m.sub));
      return;
    }
    case K::kDownloadSegment: {
      if (n.sdo != Sdo::kDownload) return abort(n.sdo_index, n.sdo_sub, abort_code(A::kInvalidCommand));
      if (m.toggle != n.sdo_toggle) return abort(n.sdo_index, n.sdo_sub, abort_code(A::kToggleNotAlternated));
      const auto d = m.data();
      if (n.sdo_len + d.size() > n.sdo_expected) return abort(n.sdo_index, n.sdo_sub, abort_code(A::kLengthMismatch));
      std::copy(d.begin(), d.end(), n.sdo_buf.begin() + static_cast<std::ptrdiff_t>(n.sdo_len));
      n.sdo_len += d.size();
      if (m.last) {
        if (n.sdo_len != n.sdo_expected) return abort(n.sdo_index, n.sdo_sub, abort_code(A::kLengthMismatch));
        OdEntry* e = n.entry(n.sdo_index, n.sdo_sub);
        std::array<std::uint8_t, 4> b{};
        std::copy_n(n.sdo_buf.begin(), n.sdo_len, b.begin());
        if ((code = write_entry(s, n, *e, bytes::get_u32_le(b), now_s, out)) != 0) {
          return abort(n.sdo_index, n.sdo_sub, code);
        }
        n.sdo = Sdo::kIdle;
      }
      out.push_back(co::sdo_download_segment_reply(id, m.toggle));
      n.sdo_toggle = !n.sdo_toggle;
      return;
    }
    case K::kAbort:
      n.sdo = Sdo::kIdle;
      return;
    default: {
      // Block transfer, or a command specifier a server does not take.
      const auto index = static_cast<std::uint16_t>(f.data[1] | (f.data[2] << 8));
      return abort(index, f.data[3], abort_code(A::kInvalidCommand));
    }
  }
}

// ---- PDOs --------------------------------------------------------------------------------------

static void apply_rpdo(CanopenServer& s, CanopenServer::Node& n, int k, const std::array<std::uint8_t, 8>& data,
                       double now_s, std::vector<Frame>& out) {
  const auto map = static_cast<std::uint16_t>(0x1600 + k);
  const std::uint32_t count = n.u32(map, 0);
  std::size_t off = 0;
  bool have_cw = false;
  std::uint16_t cw = 0;
  for (std::uint8_t i = 1; i <= count; ++i) {
    const auto m = co::decode_pdo_mapping_entry(n.u32(map, i));
    const std::size_t len = m.bits / 8;
    std::array<std::uint8_t, 4> b{};
    std::copy_n(data.begin() + static_cast<std::ptrdiff_t>(off), len, b.begin());
    off += len;
    const std::uint32_t v = bytes::get_u32_le(b);
    if (m.index == ds::kControlword && m.sub == 0) {
      have_cw = true;  // applied last, so a new set-point sees the target of the same PDO
      cw = static_cast<std::uint16_t>(v);
      continue;
    }
    if (OdEntry* e = n.entry(m.index, m.sub)) (void)write_entry(s, n, *e, v, now_s, out);
  }
  if (have_cw) apply_controlword(s, n, cw, out);
}

static std::size_t rpdo_bytes(CanopenServer::Node& n, int k) noexcept {
  const auto map = static_cast<std::uint16_t>(0x1600 + k);
  std::size_t bits = 0;
  for (std::uint8_t i = 1; i <= n.u32(map, 0); ++i) bits += n.u32(map, i) & 0xFF;
  return bits / 8;
}

static Frame build_tpdo(CanopenServer::Node& n, int k) noexcept {
  const auto map = static_cast<std::uint16_t>(0x1A00 + k);
  Frame f;
  f.id = n.u32(static_cast<std::uint16_t>(0x1800 + k), 1) & 0x7FF;
  std::size_t off = 0;
  for (std::uint8_t i = 1; i <= n.u32(map, 0); ++i) {
    const auto m = co::decode_pdo_mapping_entry(n.u32(map, i));
    const OdEntry* e = n.entry(m.index, m.sub);
    const std::size_t len = m.bits / 8;
    const std::uint32_t v = e ? e->value : 0;
    for (std::size_t j = 0; j < len && off < 8; ++j) f.data[off++] = static_cast<std::uint8_t>(v >> (8 * j));
  }
  f.len = static_cast<std::uint8_t>(off);
  return f;
}

static void send_tpdo(CanopenServer& s, CanopenServer::Node& n, int k, const Frame& f, double now_s,
                      std::vector<Frame>& out) {
  auto& t = n.tpdo[k];
  t.last = f.data;
  t.last_len = f.len;
  t.sent = true;
  t.last_sent_s = now_s;
  out.push_back(f);
  ++s.tpdos;
}

// ---- the server --------------------------------------------------------------------------------

void CanopenServer::power_up(double now_s, std::vector<Frame>& out) {
  for (auto& n : nodes_) reset_node(*this, n, false, now_s, out);
}

void CanopenServer::receive(const Frame& f, double now_s, std::vector<Frame>& out) {
  if (f.is_error() || f.is_extended()) return;
  const std::uint32_t id = f.id & drivers::can::kSffMask;
  if (f.is_remote()) return;  // RTR is not allowed on our PDOs (bit 30)
  if (id == 0x000) {
    const auto req = co::decode_nmt(f);
    if (!req) return;
    for (auto& n : nodes_) {
      if ((req->node != 0 && req->node != n.cfg.node_id) || n.silent || n.booting) continue;
      switch (req->command) {
        case co::NmtCommand::kStart: n.nmt = NmtState::kOperational; break;
        case co::NmtCommand::kStop:
          n.nmt = NmtState::kStopped;
          n.sdo = Node::Sdo::kIdle;
          break;
        case co::NmtCommand::kEnterPreOperational: n.nmt = NmtState::kPreOperational; break;
        case co::NmtCommand::kResetNode: reset_node(*this, n, false, now_s, out); break;
        case co::NmtCommand::kResetCommunication: reset_node(*this, n, true, now_s, out); break;
      }
    }
    return;
  }
  if (id == 0x080) {
    if (f.len > 1) return;
    ++syncs;
    for (auto& n : nodes_) {
      if (n.silent || n.booting || n.nmt != NmtState::kOperational) continue;
      for (int k = 0; k < kPdos; ++k) {
        if (n.rpdo[k].pending) {
          n.rpdo[k].pending = false;
          apply_rpdo(*this, n, k, n.rpdo[k].data, now_s, out);
        }
      }
      n.refresh();
      for (int k = 0; k < kPdos; ++k) {
        const auto comm = static_cast<std::uint16_t>(0x1800 + k);
        if (!n.pdo_valid(comm)) continue;
        const std::uint32_t type = n.u32(comm, 2);
        if (type > 240) continue;
        const Frame t = build_tpdo(n, k);
        if (type == 0) {
          if (!n.tpdo[k].sent || t.len != n.tpdo[k].last_len || t.data != n.tpdo[k].last) send_tpdo(*this, n, k, t, now_s, out);
        } else if (++n.tpdo[k].syncs >= type) {
          n.tpdo[k].syncs = 0;
          send_tpdo(*this, n, k, t, now_s, out);
        }
      }
    }
    return;
  }
  for (auto& n : nodes_) {
    if (n.silent || n.booting) continue;
    const std::uint32_t consumer = n.u32(0x1016, 1);
    const std::uint32_t master = (consumer >> 16) & 0x7F;
    if (master != 0 && id == 0x700 + master && f.len >= 1) {
      n.master_seen = true;
      n.master_lost = false;
      n.master_heartbeat_s = now_s;
    }
    if (n.nmt == NmtState::kStopped) continue;
    if (id == 0x600U + n.cfg.node_id) {
      sdo_server(*this, n, f, now_s, out);
      continue;
    }
    if (n.nmt != NmtState::kOperational) continue;
    for (int k = 0; k < kPdos; ++k) {
      const std::uint32_t cob = n.u32(static_cast<std::uint16_t>(0x1400 + k), 1);
      if ((cob & co::kPdoCobIdInvalid) || (cob & 0x7FF) != id) continue;
      ++rpdos;
      if (f.len < rpdo_bytes(n, k)) {
        const std::uint8_t reg = n.error_register;
        n.error_register = reg | co::kErrRegGeneric | co::kErrRegCommunication;
        emcy(*this, n, kEmcyPdoLength, out);
        n.error_register = reg;
        continue;
      }
      const std::uint32_t type = n.u32(static_cast<std::uint16_t>(0x1400 + k), 2);
      if (type <= 240) {
        n.rpdo[k].data = f.data;
        n.rpdo[k].pending = true;
      } else {
        apply_rpdo(*this, n, k, f.data, now_s, out);
      }
    }
  }
}

void CanopenServer::tick(double now_s, std::vector<Frame>& out) {
  for (auto& n : nodes_) {
    if (n.booting) {
      if (now_s < n.boot_at_s) continue;
      n.booting = false;
      n.next_heartbeat_s = now_s + n.u32(0x1017) * 1e-3;
      if (!n.silent) {
        out.push_back(co::heartbeat_frame(n.cfg.node_id, NmtState::kBootUp));
        ++boot_ups;
      }
      continue;
    }
    // Heartbeat producer.
    const std::uint32_t period_ms = n.u32(0x1017);
    if (period_ms > 0 && now_s >= n.next_heartbeat_s) {
      n.next_heartbeat_s += period_ms * 1e-3;
      if (n.next_heartbeat_s < now_s) n.next_heartbeat_s = now_s + period_ms * 1e-3;
      if (!n.silent && !n.heartbeat_stopped) {
        out.push_back(co::heartbeat_frame(n.cfg.node_id, n.nmt));
        ++heartbeats;
      }
    }
    // Heartbeat consumer: the master's.
    const std::uint32_t consumer = n.u32(0x1016, 1);
    const double timeout_s = (consumer & 0xFFFF) * 1e-3;
    if (((consumer >> 16) & 0x7F) != 0 && timeout_s > 0.0 && n.master_seen && !n.master_lost &&
        n.nmt != NmtState::kStopped && now_s - n.master_heartbeat_s > timeout_s) {
      n.master_lost = true;
      enter_fault(*this, n, kEmcyHeartbeat, out);
    }
    // Event-driven TPDOs (transmission type 254/255): on change, inhibit time and event timer.
    if (n.nmt != NmtState::kOperational || n.silent) continue;
    bool refreshed = false;
    for (int k = 0; k < kPdos; ++k) {
      const auto comm = static_cast<std::uint16_t>(0x1800 + k);
      if (!n.pdo_valid(comm) || n.u32(comm, 2) < 254) continue;
      if (!refreshed) {
        n.refresh();
        refreshed = true;
      }
      const Frame t = build_tpdo(n, k);
      auto& st = n.tpdo[k];
      const double inhibit_s = n.u32(comm, 3) * 1e-4;
      const double event_s = n.u32(comm, 5) * 1e-3;
      if (now_s - st.last_sent_s < inhibit_s) continue;
      const bool changed = !st.sent || t.len != st.last_len || t.data != st.last;
      if (changed || (event_s > 0.0 && now_s - st.last_sent_s >= event_s)) send_tpdo(*this, n, k, t, now_s, out);
    }
  }
}

void CanopenServer::update_present(const drivers::JointState& js) noexcept {
  for (std::size_t i = 0; i < nodes_.size() && i < js.count; ++i) {
    Node& n = nodes_[i];
    n.present_rad = js.position_rad[i];
    n.velocity_rad_s = js.velocity_rad_s[i];
    n.actual = drive_counts_from_rad(n.cfg, n.present_rad);
    n.velocity_counts = static_cast<std::int32_t>(std::lround(
        n.cfg.direction * n.velocity_rad_s * n.cfg.gear_ratio * n.cfg.counts_per_revolution / (2.0 * std::numbers::pi)));
    if (!n.have_present) {
      n.have_present = true;
      hold_here(n);
    }
  }
}

namespace {

/// One step of a trapezoidal profile toward `goal` (counts, counts/s, counts/s^2).
void profile_step(double& pos, double& vel, double goal, double vmax, double acc, double dec, double dt) noexcept {
  const double e = goal - pos;
  if (std::abs(e) < 0.5 && std::abs(vel) <= dec * dt) {
    pos = goal;
    vel = 0.0;
    return;
  }
  const double dir = e > 0 ? 1.0 : -1.0;
  const double v_des = dir * std::min(vmax, std::sqrt(2.0 * dec * std::abs(e)));
  const double dv = v_des - vel;
  const bool speeding_up = std::abs(v_des) > std::abs(vel) && v_des * vel >= 0.0;
  const double limit = (speeding_up ? acc : dec) * dt;
  vel += std::clamp(dv, -limit, limit);
  pos += vel * dt;
  if ((goal - pos) * dir < 0.0) {
    pos = goal;
    vel = 0.0;
  }
}

}  // namespace

void CanopenServer::step(double dt_s, std::vector<Frame>& out) {
  for (auto& n : nodes_) {
    if (n.state != State::kOperationEnabled) continue;
    const auto m = static_cast<ds::Mode>(n.mode());
    if (m == ds::Mode::kCyclicSyncPosition) {
      n.demand_counts = clamp_target(n, static_cast<double>(n.i64(ds::kTargetPosition)));
    } else if (m == ds::Mode::kProfilePosition) {
      const double vmax = static_cast<double>(n.u32(ds::kProfileVelocity));
      const double acc = std::max(1.0, static_cast<double>(n.u32(ds::kProfileAcceleration)));
      const double dec = std::max(1.0, static_cast<double>(n.u32(ds::kProfileDeceleration)));
      if (n.cw & ds::kCwHalt) {
        const double dv = std::min(std::abs(n.pp_vel), dec * dt_s);
        n.pp_vel -= n.pp_vel > 0 ? dv : -dv;
        n.pp_pos += n.pp_vel * dt_s;
        n.pp_goal = n.pp_vel == 0.0 ? n.pp_pos : n.pp_goal;
      } else {
        profile_step(n.pp_pos, n.pp_vel, n.pp_goal, vmax, acc, dec, dt_s);
        if (n.pp_pos == n.pp_goal && n.pp_vel == 0.0 && n.pp_has_next) {
          n.pp_goal = n.pp_next;
          n.pp_has_next = false;
        }
      }
      n.demand_counts = n.pp_pos;
    } else {
      n.demand_counts = n.counts(n.hold_rad);
    }
    const std::uint32_t window = n.u32(ds::kFollowingErrorWindow);
    if (window < 0x7FFFFFFF && std::abs(n.demand_counts - n.actual) > static_cast<double>(window)) {
      n.following_error = true;
      n.following_ms += dt_s * 1e3;
      if (n.following_ms > static_cast<double>(n.u32(0x6066))) enter_fault(*this, n, kEmcyFollowing, out);
    } else {
      n.following_error = false;
      n.following_ms = 0.0;
    }
  }
}

void CanopenServer::goals(drivers::JointCommand& cmd) const noexcept {
  cmd.count = nodes_.size();
  for (std::size_t i = 0; i < nodes_.size(); ++i) {
    const Node& n = nodes_[i];
    const double r = n.state == State::kOperationEnabled ? n.rad(n.demand_counts) : n.hold_rad;
    cmd.position_rad[i] = std::clamp(r, n.lower_rad, n.upper_rad);
  }
}

bool CanopenServer::set_heartbeat_stopped(std::uint8_t node, bool on) noexcept {
  Node* n = find(node);
  if (n) n->heartbeat_stopped = on;
  return n != nullptr;
}

bool CanopenServer::raise_fault(std::uint8_t node, std::uint16_t code, double /*now_s*/, std::vector<Frame>& out) {
  Node* n = find(node);
  if (n) enter_fault(*this, *n, code, out);
  return n != nullptr;
}

bool CanopenServer::set_silent(std::uint8_t node, bool on) noexcept {
  Node* n = find(node);
  if (n) n->silent = on;
  return n != nullptr;
}

void CanopenServer::set_all_silent(bool on) noexcept {
  for (auto& n : nodes_) n.silent = on;
}

bool CanopenServer::set_boot_late(std::uint8_t node, double delay_s) noexcept {
  Node* n = find(node);
  if (n) n->boot_late_s = delay_s;
  return n != nullptr;
}

void CanopenServer::clear_switches() noexcept {
  for (auto& n : nodes_) {
    n.silent = false;
    n.heartbeat_stopped = false;
    n.boot_late_s = -1.0;
  }
}

ds::State CanopenServer::drive_state(std::uint8_t node) const noexcept {
  const Node* n = find(node);
  return n ? n->state : State::kUnknown;
}

co::NmtState CanopenServer::nmt_state(std::uint8_t node) const noexcept {
  const Node* n = find(node);
  return n ? n->nmt : NmtState::kBootUp;
}

std::uint16_t CanopenServer::statusword(std::uint8_t node) const noexcept {
  Node* n = const_cast<CanopenServer*>(this)->find(node);
  return n ? n->statusword() : 0;
}

}  // namespace contourd::sim::detail
