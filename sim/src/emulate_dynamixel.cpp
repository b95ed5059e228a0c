// The Dynamixel side of the emulated cell: X-series servos (XM430-W350 control table) speaking
// Protocol 2.0, one per joint of the ODE arm.
#include <algorithm>
#include <cmath>
#include <numbers>

#include "contourd/drivers/bytes.hpp"
#include "contourd/drivers/dynamixel/arm_driver.hpp"
#include "contourd/drivers/dynamixel/control_table.hpp"
#include "emulate_devices.hpp"

namespace contourd::sim::detail {

namespace dxl = drivers::dynamixel;
namespace xm = drivers::dynamixel::xm430;
namespace bytes = drivers::bytes;

namespace {

constexpr double kVelocityUnitRadS = 0.229 * 2.0 * std::numbers::pi / 60.0;

dxl::JointConfig joint_config(const EmulatedServo& s) {
  dxl::JointConfig j;
  j.id = s.id;
  j.zero_offset_counts = s.zero_offset_counts;
  j.direction = s.direction;
  j.gear_ratio = s.gear_ratio;
  return j;
}

void put(std::array<std::uint8_t, 256>& t, const xm::Entry& e, std::uint32_t v) {
  for (unsigned i = 0; i < e.size; ++i) t[e.address + i] = static_cast<std::uint8_t>(v >> (8 * i));
}
std::uint32_t get(const std::array<std::uint8_t, 256>& t, const xm::Entry& e) {
  std::uint32_t v = 0;
  for (unsigned i = 0; i < e.size; ++i)
    v |= static_cast<std::uint32_t>(t[e.address + i]) << (8 * i);
  return v;
}

bool read_only(std::uint16_t address) {
  for (const auto& e :
       {xm::kModelNumber, xm::kModelInformation, xm::kFirmwareVersion, xm::kRegisteredInstruction,
        xm::kHardwareErrorStatus, xm::kRealtimeTick, xm::kMoving, xm::kMovingStatus,
        xm::kPresentPwm, xm::kPresentCurrent, xm::kPresentVelocity, xm::kPresentPosition,
        xm::kVelocityTrajectory, xm::kPositionTrajectory, xm::kPresentInputVoltage,
        xm::kPresentTemperature}) {
    if (address >= e.address && address < e.address + e.size) return true;
  }
  return false;
}

}  // namespace

DynamixelServer::DynamixelServer(std::vector<EmulatedServo> servos, std::int32_t cpr,
                                 std::span<const tracker::JointSpec> joints)
    : cpr_(cpr) {
  for (std::size_t i = 0; i < servos.size(); ++i) {
    Servo s;
    s.cfg = servos[i];
    auto& t = s.table;
    put(t, xm::kModelNumber, s.cfg.model);
    put(t, xm::kFirmwareVersion, s.cfg.firmware);
    put(t, xm::kId, s.cfg.id);
    put(t, xm::kBaudRate, 3);
    put(t, xm::kReturnDelayTime, 250);
    put(t, xm::kOperatingMode, static_cast<std::uint32_t>(xm::OperatingMode::kPosition));
    put(t, xm::kProtocolType, 2);
    put(t, xm::kTemperatureLimit, 80);
    put(t, xm::kMaxVoltageLimit, 160);
    put(t, xm::kMinVoltageLimit, 95);
    put(t, xm::kVelocityLimit, 350);
    put(t, xm::kMaxPositionLimit, static_cast<std::uint32_t>(cpr - 1));
    put(t, xm::kMinPositionLimit, 0);
    put(t, xm::kShutdown, 0x34);
    put(t, xm::kStatusReturnLevel, 2);
    put(t, xm::kPresentInputVoltage, 120);
    put(t, xm::kPresentTemperature, 36);
    servos_.push_back(s);
    lower_rad_.push_back(i < joints.size() ? joints[i].lower_rad : -1e9);
    upper_rad_.push_back(i < joints.size() ? joints[i].upper_rad : 1e9);
  }
}

DynamixelServer::Servo* DynamixelServer::find(std::uint8_t id) noexcept {
  for (auto& s : servos_) {
    if (s.cfg.id == id) return &s;
  }
  return nullptr;
}

void DynamixelServer::set_silent(std::uint8_t id, bool on) noexcept {
  if (auto* s = find(id)) s->silent = on;
}

void DynamixelServer::raise_hardware_error(std::uint8_t id, std::uint8_t bits) noexcept {
  auto* s = find(id);
  if (!s) return;
  put(s->table, xm::kHardwareErrorStatus, get(s->table, xm::kHardwareErrorStatus) | bits);
  // A shutdown condition turns the torque off (the Shutdown mask covers overload, overheating
  // and electrical shock by default; we shut down on any raised bit).
  put(s->table, xm::kTorqueEnable, 0);
}

void DynamixelServer::set_status_error(std::uint8_t id, std::uint8_t number) noexcept {
  if (auto* s = find(id)) s->status_error = number;
}

void DynamixelServer::clear_faults() noexcept {
  silent_all_ = false;
  for (auto& s : servos_) {
    s.silent = false;
    s.status_error = 0;
  }
}

void DynamixelServer::update_present(const drivers::JointState& js) noexcept {
  for (std::size_t i = 0; i < servos_.size() && i < js.count; ++i) {
    auto& s = servos_[i];
    const auto jc = joint_config(s.cfg);
    s.present_rad = js.position_rad[i];
    const auto counts = dxl::rad_to_counts(jc, cpr_, js.position_rad[i]);
    put(s.table, xm::kPresentPosition, static_cast<std::uint32_t>(counts));
    const double v_units = js.velocity_rad_s[i] * jc.direction * jc.gear_ratio / kVelocityUnitRadS;
    put(s.table, xm::kPresentVelocity,
        static_cast<std::uint32_t>(static_cast<std::int32_t>(std::lround(v_units))));
    // Present current: a small holding current while the torque is on.
    put(s.table, xm::kPresentCurrent, get(s.table, xm::kTorqueEnable) ? 12u : 0u);
    put(s.table, xm::kMoving, std::abs(v_units) > 0.5 ? 1u : 0u);
  }
}

void DynamixelServer::heard(std::uint8_t id) noexcept {
  for (auto& s : servos_) {
    if (id == dxl::kBroadcastId || s.cfg.id == id) s.unheard_s = 0.0;
  }
}

void DynamixelServer::count_watchdogs() noexcept {
  bus_watchdog_armed = 0;
  bus_watchdog_units_min = 0;
  for (const auto& s : servos_) {
    const auto v = static_cast<std::int8_t>(s.table[xm::kBusWatchdog.address]);
    if (v <= 0) continue;
    ++bus_watchdog_armed;
    const auto u = static_cast<std::uint8_t>(v);
    if (bus_watchdog_units_min == 0 || u < bus_watchdog_units_min) bus_watchdog_units_min = u;
  }
}

void DynamixelServer::advance(double dt_s) noexcept {
  for (auto& s : servos_) {
    s.unheard_s += dt_s;
    const auto v = static_cast<std::int8_t>(s.table[xm::kBusWatchdog.address]);
    if (v <= 0 || s.unheard_s < v * 0.020) continue;
    s.table[xm::kBusWatchdog.address] = 0xFF;  // -1: tripped
    put(s.table, xm::kGoalPosition, get(s.table, xm::kPresentPosition));
    ++bus_watchdog_trips;
  }
  count_watchdogs();
}

void DynamixelServer::goals(drivers::JointCommand& cmd) const noexcept {
  cmd.count = servos_.size();
  for (std::size_t i = 0; i < servos_.size(); ++i) {
    const auto& s = servos_[i];
    if (get(s.table, xm::kTorqueEnable)) {
      const auto goal = static_cast<std::int32_t>(get(s.table, xm::kGoalPosition));
      cmd.position_rad[i] = std::clamp(dxl::counts_to_rad(joint_config(s.cfg), cpr_, goal),
                                       lower_rad_[i], upper_rad_[i]);
    } else {
      cmd.position_rad[i] = s.present_rad;  // limp: the motor stays where it is
    }
  }
}

std::uint8_t DynamixelServer::error_byte(const Servo& s, std::uint8_t number) const noexcept {
  std::uint8_t e = number ? number : s.status_error;
  if (get(s.table, xm::kHardwareErrorStatus) != 0) e |= dxl::kErrAlertBit;
  return e;
}

void DynamixelServer::status(Servo& s, std::uint8_t error, std::span<const std::uint8_t> params,
                             std::vector<std::uint8_t>& out) {
  if (s.silent || silent_all_) return;
  std::array<std::uint8_t, dxl::kMaxPacketBytes> pkt{};
  const auto n = dxl::build_status(s.cfg.id, error_byte(s, error), params, pkt);
  out.insert(out.end(), pkt.begin(), pkt.begin() + static_cast<std::ptrdiff_t>(n));
  ++status_packets;
  return_delay_s_ += get(s.table, xm::kReturnDelayTime) * 2e-6;
}

std::uint8_t DynamixelServer::write(Servo& s, std::uint16_t address,
                                    std::span<const std::uint8_t> data) noexcept {
  if (data.empty() || address + data.size() > s.table.size())
    return static_cast<std::uint8_t>(dxl::ErrorNumber::kAccess);
  for (std::size_t i = 0; i < data.size(); ++i) {
    if (read_only(static_cast<std::uint16_t>(address + i)))
      return static_cast<std::uint8_t>(dxl::ErrorNumber::kAccess);
  }
  const bool torque = get(s.table, xm::kTorqueEnable) != 0;
  if (address < xm::kTorqueEnable.address && torque)
    return static_cast<std::uint8_t>(dxl::ErrorNumber::kAccess);
  const bool tripped = s.table[xm::kBusWatchdog.address] == 0xFF;
  const auto touches = [&](const xm::Entry& e) {
    const std::size_t from = address, to = from + data.size();
    return from < std::size_t{e.address} + e.size && to > std::size_t{e.address};
  };
  // After a trip the goals stay refused until Bus Watchdog is written 0.
  if (tripped && (touches(xm::kGoalPwm) || touches(xm::kGoalCurrent) ||
                  touches(xm::kGoalVelocity) || touches(xm::kGoalPosition)))
    return static_cast<std::uint8_t>(dxl::ErrorNumber::kDataRange);
  if (touches(xm::kBusWatchdog)) {
    const auto v = data[static_cast<std::size_t>(xm::kBusWatchdog.address - address)];
    if (v > 127 || (tripped && v != 0))
      return static_cast<std::uint8_t>(dxl::ErrorNumber::kDataRange);
  }
  if (address == xm::kGoalPosition.address && data.size() >= 4) {
    const auto goal = bytes::get_i32_le(data);
    // Position mode (3) holds the goal to the position limits; extended position mode (4) to
    // +-1,048,575 counts (the limits do not apply).
    const bool extended = get(s.table, xm::kOperatingMode) ==
                          static_cast<std::uint32_t>(xm::OperatingMode::kExtendedPosition);
    const auto lo = extended ? -xm::kExtendedPositionLimitCounts
                             : static_cast<std::int32_t>(get(s.table, xm::kMinPositionLimit));
    const auto hi = extended ? xm::kExtendedPositionLimitCounts
                             : static_cast<std::int32_t>(get(s.table, xm::kMaxPositionLimit));
    if (goal < lo || goal > hi) return static_cast<std::uint8_t>(dxl::ErrorNumber::kDataLimit);
  }
  if (address == xm::kTorqueEnable.address && data[0] > 1)
    return static_cast<std::uint8_t>(dxl::ErrorNumber::kDataRange);
  if (address == xm::kOperatingMode.address) {
    const auto m = data[0];
    if (m != 0 && m != 1 && m != 3 && m != 4 && m != 5 && m != 16)
      return static_cast<std::uint8_t>(dxl::ErrorNumber::kDataRange);
  }
  const bool hw_error = get(s.table, xm::kHardwareErrorStatus) != 0;
  for (std::size_t i = 0; i < data.size(); ++i) {
    const auto a = static_cast<std::uint16_t>(address + i);
    if (a == xm::kTorqueEnable.address && hw_error) continue;  // shut down until REBOOT
    if (a == xm::kTorqueEnable.address && s.table[a] != 0 && data[i] == 0) ++torque_offs;
    s.table[a] = data[i];
  }
  return 0;
}

void DynamixelServer::reboot(Servo& s) noexcept {
  put(s.table, xm::kTorqueEnable, 0);
  s.table[xm::kBusWatchdog.address] = 0;
  put(s.table, xm::kHardwareErrorStatus, 0);
  put(s.table, xm::kGoalPosition, get(s.table, xm::kPresentPosition));
  ++reboots;
}

void DynamixelServer::receive(std::span<const std::uint8_t> in, std::vector<std::uint8_t>& out) {
  while (!in.empty()) {
    in = in.subspan(parser_.feed(in));
    dxl::Packet p;
    while (parser_.next(p)) handle(p, out);
  }
}

void DynamixelServer::handle(const dxl::Packet& p, std::vector<std::uint8_t>& out) {
  ++instructions;
  using I = dxl::Instruction;
  const auto inst = static_cast<I>(p.instruction);
  const auto prm = p.params;
  const bool broadcast = p.id == dxl::kBroadcastId;
  if (inst != I::kSyncWrite && inst != I::kSyncRead && inst != I::kBulkRead) heard(p.id);
  auto level = [](const Servo& s) { return get(s.table, xm::kStatusReturnLevel); };

  switch (inst) {
    case I::kPing:
      for (auto& s : servos_) {
        if (!broadcast && s.cfg.id != p.id) continue;
        std::array<std::uint8_t, 3> r{static_cast<std::uint8_t>(s.cfg.model & 0xFF),
                                      static_cast<std::uint8_t>(s.cfg.model >> 8), s.cfg.firmware};
        status(s, 0, r, out);
      }
      return;
    case I::kRead: {
      auto* s = find(p.id);
      if (!s || prm.size() != 4) {
        if (s) status(*s, static_cast<std::uint8_t>(dxl::ErrorNumber::kDataLength), {}, out);
        return;
      }
      const auto a = bytes::get_u16_le(prm);
      const auto n = bytes::get_u16_le(prm.subspan(2));
      if (level(*s) < 1) return;
      if (a + n > s->table.size() || n == 0) {
        status(*s, static_cast<std::uint8_t>(dxl::ErrorNumber::kAccess), {}, out);
        return;
      }
      status(*s, 0, std::span(s->table).subspan(a, n), out);
      return;
    }
    case I::kWrite: {
      if (prm.size() < 3) return;
      const auto a = bytes::get_u16_le(prm);
      for (auto& s : servos_) {
        if (!broadcast && s.cfg.id != p.id) continue;
        const auto e = write(s, a, prm.subspan(2));
        if (!broadcast && level(s) >= 2) status(s, e, {}, out);
      }
      return;
    }
    case I::kReboot:
      for (auto& s : servos_) {
        if (!broadcast && s.cfg.id != p.id) continue;
        if (!broadcast && level(s) >= 2) status(s, 0, {}, out);
        reboot(s);
      }
      return;
    case I::kSyncWrite: {
      if (prm.size() < 4) return;
      ++sync_writes;
      const auto a = bytes::get_u16_le(prm);
      const auto n = bytes::get_u16_le(prm.subspan(2));
      for (std::size_t off = 4; n > 0 && off + 1 + n <= prm.size(); off += 1 + n) {
        heard(prm[off]);
        if (auto* s = find(prm[off])) (void)write(*s, a, prm.subspan(off + 1, n));
      }
      return;
    }
    case I::kSyncRead: {
      if (prm.size() < 5) return;
      const auto a = bytes::get_u16_le(prm);
      const auto n = bytes::get_u16_le(prm.subspan(2));
      if (n == 0 || a + n > 256) return;
      for (std::size_t off = 4; off < prm.size(); ++off) {
        heard(prm[off]);
        if (auto* s = find(prm[off]); s && level(*s) >= 1)
          status(*s, 0, std::span(s->table).subspan(a, n), out);
      }
      return;
    }
    case I::kBulkRead: {
      for (std::size_t off = 0; off + 5 <= prm.size(); off += 5) {
        heard(prm[off]);
        auto* s = find(prm[off]);
        const auto a = bytes::get_u16_le(prm.subspan(off + 1));
        const auto n = bytes::get_u16_le(prm.subspan(off + 3));
        if (s && n > 0 && a + n <= 256 && level(*s) >= 1)
          status(*s, 0, std::span(s->table).subspan(a, n), out);
      }
      return;
    }
    default:
      if (!broadcast) {
        if (auto* s = find(p.id))
          status(*s, static_cast<std::uint8_t>(dxl::ErrorNumber::kInstruction), {}, out);
      }
      return;
  }
}

}  // namespace contourd::sim::detail
