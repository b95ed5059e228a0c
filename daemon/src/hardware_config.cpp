// [hardware.arm] and [hardware.force]: one parse function per driver, a small dispatch table.
#include "contourd/daemon/hardware_config.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <functional>
#include <optional>
#include <sstream>

#include "hardware_keys.hpp"
#include "toml_reader.hpp"

namespace contourd::daemon {
namespace {

using detail::fail_at;
using detail::location;
using detail::Reader;

using detail::Key;
using detail::names_of;
using detail::PerJoint;
using detail::read_keys;

// --- serial line keys, shared by the serial drivers ---------------------------------------

constexpr std::array<std::uint32_t, 19> kStandardBauds{
    1200,   2400,   4800,   9600,    19200,   38400,   57600,   115200,  230400, 460800,
    500000, 576000, 921600, 1000000, 1152000, 1500000, 2000000, 3000000, 4000000};

template <typename Draft>
void add_serial_keys(std::vector<Key<Draft>>& keys, drivers::serial::SerialConfig Draft::*serial) {
  keys.push_back(
      {"path", [serial](const Reader& r, const toml::node& v, const std::string& q, Draft& d) {
         (d.*serial).path = r.string(v, q);
         if ((d.*serial).path.empty()) fail_at(r.file, v.source(), q + " must not be empty");
       }});
  keys.push_back(
      {"baud", [serial](const Reader& r, const toml::node& v, const std::string& q, Draft& d) {
         const auto b = static_cast<std::uint32_t>(r.integer(v, q, 1, 4000000));
         if (std::find(kStandardBauds.begin(), kStandardBauds.end(), b) == kStandardBauds.end())
           fail_at(r.file, v.source(),
                   fmt::format("{} must be a standard termios rate (9600, 19200, 57600, 115200, "
                               "1000000, ...), got {}",
                               q, b));
         (d.*serial).baud = b;
       }});
  keys.push_back(
      {"parity", [serial](const Reader& r, const toml::node& v, const std::string& q, Draft& d) {
         const std::string p = r.string(v, q);
         using drivers::serial::Parity;
         if (p == "none")
           (d.*serial).parity = Parity::kNone;
         else if (p == "even")
           (d.*serial).parity = Parity::kEven;
         else if (p == "odd")
           (d.*serial).parity = Parity::kOdd;
         else
           fail_at(r.file, v.source(),
                   fmt::format("{} must be \"none\", \"even\" or \"odd\", got '{}'", q, p));
       }});
  keys.push_back(
      {"stop_bits", [serial](const Reader& r, const toml::node& v, const std::string& q, Draft& d) {
         (d.*serial).stop_bits = static_cast<unsigned>(r.integer(v, q, 1, 2));
       }});
  keys.push_back({"exclusive", [serial](const Reader& r, const toml::node& v, const std::string& q,
                                        Draft& d) { (d.*serial).exclusive = r.boolean(v, q); }});
}

// --- driver = "dynamixel" -----------------------------------------------------------------

struct DynamixelDraft {
  drivers::dynamixel::ArmConfig cfg;
  drivers::serial::SerialConfig serial;
  std::vector<std::uint8_t> ids;
  std::string ids_where;
  PerJoint zero, direction, gear, lower, upper;
};

const std::vector<Key<DynamixelDraft>>& dynamixel_keys() {
  using D = DynamixelDraft;
  static const std::vector<Key<D>> keys = [] {
    std::vector<Key<D>> k;
    add_serial_keys<D>(k, &D::serial);
    k.push_back(
        {"ids", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           const toml::array* a = v.as_array();
           if (a == nullptr || a->empty())
             fail_at(r.file, v.source(),
                     q + " must be an array of servo IDs, one per joint in the arm's order");
           d.ids.clear();
           for (const auto& item : *a) {
             const auto id = static_cast<std::uint8_t>(r.integer(item, q + "[]", 0, 252));
             if (std::find(d.ids.begin(), d.ids.end(), id) != d.ids.end())
               fail_at(r.file, item.source(), fmt::format("{}: ID {} appears twice", q, id));
             d.ids.push_back(id);
           }
           d.ids_where = location(r.file, v.source());
         }});
    add_joint_keys(k);
    k.push_back({"counts_per_revolution",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.counts_per_revolution =
                       static_cast<std::int32_t>(r.integer(v, q, 2, 1 << 24));
                 }});
    k.push_back({"extended_position", [](const Reader& r, const toml::node& v, const std::string& q,
                                         D& d) { d.cfg.extended_position = r.boolean(v, q); }});
    k.push_back(
        {"expected_model", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.expected_model = static_cast<std::uint16_t>(r.integer(v, q, 0, 65535));
         }});
    k.push_back(
        {"profile_velocity", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.profile_velocity = static_cast<std::uint32_t>(r.integer(v, q, 0, 32767));
         }});
    k.push_back({"profile_acceleration",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.profile_acceleration =
                       static_cast<std::uint32_t>(r.integer(v, q, 0, 32767));
                 }});
    k.push_back(
        {"return_delay_us", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.return_delay_us = static_cast<int>(r.integer(v, q, -1, 508));
         }});
    k.push_back({"transaction_timeout_s",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.transaction_timeout_s = r.in_range(v, q, 0.0001, 5.0);
                 }});
    k.push_back({"retries", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.retries = static_cast<int>(r.integer(v, q, 0, 20));
                 }});
    k.push_back({"stale_command_timeout_s",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.stale_command_timeout_s = r.in_range(v, q, 0.001, 10.0);
                 }});
    k.push_back(
        {"cycle_period_s", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.cycle_period_s = r.in_range(v, q, 0.0, 1.0);
         }});
    k.push_back(
        {"bus_watchdog_s", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.bus_watchdog_s = r.in_range(v, q, 0.0, 2.54);
         }});
    k.push_back({"read_current_and_velocity",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.read_current_and_velocity = r.boolean(v, q);
                 }});
    k.push_back({"reconnect_initial_s",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.reconnect_initial_s = r.in_range(v, q, 0.001, 60.0);
                 }});
    k.push_back(
        {"reconnect_max_s", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.reconnect_max_s = r.in_range(v, q, 0.001, 600.0);
         }});
    k.push_back({"reboot_wait_s", [](const Reader& r, const toml::node& v, const std::string& q,
                                     D& d) { d.cfg.reboot_wait_s = r.in_range(v, q, 0.0, 10.0); }});
    k.push_back(
        {"torque_off_on_cleanup", [](const Reader& r, const toml::node& v, const std::string& q,
                                     D& d) { d.cfg.torque_off_on_cleanup = r.boolean(v, q); }});
    return k;
  }();
  return keys;
}

void parse_dynamixel_arm(const Reader& r, const toml::table& t, const std::string& section,
                         HardwareArmConfig& out) {
  DynamixelDraft d;
  d.serial.baud =
      1000000;  // the driver's default is the servos' factory 57600; tracing needs 1 Mbps
  read_keys(r, t, section, dynamixel_keys(), d, out.key_where);
  if (d.serial.path.empty())
    fail_at(r.file, t.source(), section + ": path is required (the servos' serial line)");
  if (d.ids.empty())
    fail_at(r.file, t.source(),
            section + ": ids is required (one Dynamixel ID per joint, in the arm's joint order)");
  const std::size_t n = d.ids.size();
  d.zero.check_count(n, section + ".zero_offset_counts", section + ".ids");
  d.direction.check_count(n, section + ".direction", section + ".ids");
  d.gear.check_count(n, section + ".gear_ratio", section + ".ids");
  d.lower.check_count(n, section + ".lower_rad", section + ".ids");
  d.upper.check_count(n, section + ".upper_rad", section + ".ids");
  if (d.cfg.reconnect_max_s < d.cfg.reconnect_initial_s)
    throw ConfigError(fmt::format("{}: {}.reconnect_max_s must be >= reconnect_initial_s",
                                  out.at("reconnect_max_s"), section));
  d.cfg.serial = d.serial;
  for (std::size_t i = 0; i < n; ++i) {
    drivers::dynamixel::JointConfig j;
    j.id = d.ids[i];
    j.zero_offset_counts = static_cast<std::int32_t>(d.zero.at(i, j.zero_offset_counts));
    j.direction = static_cast<int>(d.direction.at(i, j.direction));
    j.gear_ratio = d.gear.at(i, j.gear_ratio);
    d.cfg.joints.push_back(j);
    if (d.lower.set) out.lower_rad.push_back(d.lower.at(i, 0.0));
    if (d.upper.set) out.upper_rad.push_back(d.upper.at(i, 0.0));
  }
  out.settings = std::move(d.cfg);
}

// --- driver = "ft300" ---------------------------------------------------------------------

struct Ft300Draft {
  drivers::ft300::ForceConfig cfg;
  drivers::serial::SerialConfig serial = drivers::ft300::default_serial_config();
};

const std::vector<Key<Ft300Draft>>& ft300_keys() {
  using D = Ft300Draft;
  static const std::vector<Key<D>> keys = [] {
    std::vector<Key<D>> k;
    add_serial_keys<D>(k, &D::serial);
    k.push_back({"slave_id", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.slave_id = static_cast<std::uint8_t>(r.integer(v, q, 1, 247));
                 }});
    k.push_back({"mode", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   const std::string m = r.string(v, q);
                   if (m == "stream")
                     d.cfg.mode = drivers::ft300::AcquisitionMode::kStream;
                   else if (m == "poll")
                     d.cfg.mode = drivers::ft300::AcquisitionMode::kPolled;
                   else
                     fail_at(r.file, v.source(),
                             fmt::format("{} must be \"stream\" or \"poll\", got '{}'", q, m));
                 }});
    k.push_back(
        {"poll_period_s", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.poll_period_s = r.in_range(v, q, 0.001, 1.0);
         }});
    k.push_back(
        {"stream_rate_hz", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.stream_rate_hz = r.in_range(v, q, 1.0, 10000.0);
         }});
    k.push_back(
        {"stale_periods", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.stale_periods = static_cast<int>(r.integer(v, q, 1, 1000));
         }});
    k.push_back({"force_range_n", [](const Reader& r, const toml::node& v, const std::string& q,
                                     D& d) { d.cfg.force_range_n = r.positive(v, q); }});
    k.push_back({"moment_range_nm", [](const Reader& r, const toml::node& v, const std::string& q,
                                       D& d) { d.cfg.moment_range_nm = r.positive(v, q); }});
    k.push_back({"xy_matrix", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   detail::read_xy_matrix(r, v, q, d.cfg.xy_matrix);
                 }});
    k.push_back({"z_sign", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.z_sign = static_cast<double>(r.integer(v, q, -1, 1));
                   if (d.cfg.z_sign == 0.0) fail_at(r.file, v.source(), q + " must be 1 or -1");
                 }});
    k.push_back({"transaction_timeout_s",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.transaction_timeout_s = r.in_range(v, q, 0.001, 5.0);
                 }});
    k.push_back({"retries", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.retries = static_cast<int>(r.integer(v, q, 0, 20));
                 }});
    k.push_back({"quiet_s", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.quiet_s = r.in_range(v, q, 0.001, 5.0);
                 }});
    k.push_back({"settle_s", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.settle_s = r.in_range(v, q, 0.0, 5.0);
                 }});
    k.push_back(
        {"jam_timeout_s", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.jam_timeout_s = r.in_range(v, q, 0.01, 60.0);
         }});
    k.push_back({"check_identity", [](const Reader& r, const toml::node& v, const std::string& q,
                                      D& d) { d.cfg.check_identity = r.boolean(v, q); }});
    k.push_back({"reconnect_initial_s",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.reconnect_initial_s = r.in_range(v, q, 0.001, 60.0);
                 }});
    k.push_back(
        {"reconnect_max_s", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.reconnect_max_s = r.in_range(v, q, 0.001, 600.0);
         }});
    return k;
  }();
  return keys;
}

void parse_ft300_force(const Reader& r, const toml::table& t, const std::string& section,
                       HardwareForceConfig& out) {
  Ft300Draft d;
  read_keys(r, t, section, ft300_keys(), d, out.key_where);
  if (d.serial.path.empty())
    fail_at(r.file, t.source(), section + ": path is required (the sensor's serial line)");
  d.cfg.serial = d.serial;
  try {
    drivers::ft300::validate(d.cfg);
  } catch (const std::invalid_argument& e) {
    fail_at(r.file, t.source(), fmt::format("[{}]: {}", section, e.what()));
  }
  out.settings = std::move(d.cfg);
}

// --- dispatch -----------------------------------------------------------------------------

struct ArmDriverEntry {
  const char* name;
  void (*parse)(const Reader&, const toml::table&, const std::string&, HardwareArmConfig&);
  std::vector<std::string> (*keys)();
};
struct ForceDriverEntry {
  const char* name;
  void (*parse)(const Reader&, const toml::table&, const std::string&, HardwareForceConfig&);
  std::vector<std::string> (*keys)();
};

const ArmDriverEntry kArmDrivers[] = {
    {"dynamixel", parse_dynamixel_arm, [] { return names_of(dynamixel_keys()); }},
    {"canopen", detail::parse_canopen_arm, detail::canopen_arm_keys},
};
const ForceDriverEntry kForceDrivers[] = {
    {"ft300", parse_ft300_force, [] { return names_of(ft300_keys()); }},
    {"ati-can", detail::parse_ati_can_force, detail::ati_can_force_keys},
};

template <typename Entries>
std::string list_names(const Entries& entries) {
  std::string s;
  for (const auto& e : entries) s += fmt::format("{}\"{}\"", s.empty() ? "" : ", ", e.name);
  return s;
}

/// The entry `driver = "..."` of `t` names, or a ConfigError.
template <typename Entry, std::size_t N>
const Entry& pick_driver(const Reader& r, const toml::table& t, const std::string& section,
                         const Entry (&entries)[N], std::string& driver) {
  const toml::node* v = t.get("driver");
  if (v == nullptr)
    fail_at(r.file, t.source(),
            fmt::format("[{}] needs driver = {}", section, list_names(entries)));
  driver = r.string(*v, section + ".driver");
  for (const auto& e : entries)
    if (driver == e.name) return e;
  fail_at(
      r.file, v->source(),
      fmt::format("{}.driver must be one of {}; got '{}'", section, list_names(entries), driver));
}

std::string serial_path_of(const drivers::serial::SerialConfig& s) { return s.path; }

}  // namespace

std::string HardwareArmConfig::at(const std::string& key) const {
  auto it = key_where.find(key);
  return it != key_where.end() ? it->second : where;
}
std::string HardwareForceConfig::at(const std::string& key) const {
  auto it = key_where.find(key);
  return it != key_where.end() ? it->second : where;
}

std::string HardwareArmConfig::describe() const {
  if (const auto* c = std::get_if<drivers::dynamixel::ArmConfig>(&settings))
    return fmt::format("dynamixel arm on {}", serial_path_of(c->serial));
  if (const auto* c = std::get_if<drivers::canopen::CanopenArmConfig>(&settings))
    return fmt::format("canopen arm on {}", c->bus);
  return driver.empty() ? std::string("arm") : driver + " arm";
}
std::string HardwareForceConfig::describe() const {
  if (const auto* c = std::get_if<drivers::ft300::ForceConfig>(&settings))
    return fmt::format("ft300 force table on {}", serial_path_of(c->serial));
  if (const auto* c = std::get_if<drivers::ati::AtiCanConfig>(&settings))
    return fmt::format("ati-can force table 0x{:03X} on {}", c->base_id, c->bus);
  return driver.empty() ? std::string("force table") : driver + " force table";
}

std::vector<std::string> arm_driver_names() {
  std::vector<std::string> v;
  for (const auto& e : kArmDrivers) v.emplace_back(e.name);
  return v;
}
std::vector<std::string> force_driver_names() {
  std::vector<std::string> v;
  for (const auto& e : kForceDrivers) v.emplace_back(e.name);
  return v;
}
std::vector<std::string> arm_driver_keys(const std::string& driver) {
  for (const auto& e : kArmDrivers)
    if (driver == e.name) return e.keys();
  return {};
}
std::vector<std::string> force_driver_keys(const std::string& driver) {
  for (const auto& e : kForceDrivers)
    if (driver == e.name) return e.keys();
  return {};
}

namespace detail {

void parse_hardware_section(const Reader& r, const toml::table& table, HardwareConfig& out) {
  for (auto&& [k, v] : table) {
    const std::string name(k.str());
    const std::string section = "hardware." + name;
    if (name == "arm") {
      const toml::table& t = r.table(v, section);
      out.arm = HardwareArmConfig{};
      out.arm.where = location(r.file, t.source());
      const auto& e = pick_driver(r, t, section, kArmDrivers, out.arm.driver);
      e.parse(r, t, section, out.arm);
    } else if (name == "force") {
      const toml::table& t = r.table(v, section);
      out.force = HardwareForceConfig{};
      out.force.where = location(r.file, t.source());
      const auto& e = pick_driver(r, t, section, kForceDrivers, out.force.driver);
      e.parse(r, t, section, out.force);
    } else {
      r.unknown(k, section);
    }
  }
  std::ostringstream os;
  os << table;
  out.toml = os.str();
}

}  // namespace detail
}  // namespace contourd::daemon
