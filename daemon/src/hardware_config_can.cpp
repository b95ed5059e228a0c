// [hardware.arm] driver = "canopen" and [hardware.force] driver = "ati-can": the CAN drivers'
// keys (listed in hardware_config.cpp's driver table; every key documented in
// systemd/contourd.toml).
#include <fmt/format.h>

#include <cmath>
#include <stdexcept>

#include "hardware_keys.hpp"

namespace contourd::daemon::detail {
namespace {

/// `bus = "can0"` (a SocketCAN interface) or `"unix:PATH"` (a bus hub such as the emulator).
std::string read_bus(const Reader& r, const toml::node& v, const std::string& q) {
  const std::string bus = r.string(v, q);
  if (bus.rfind("unix:", 0) == 0) {
    if (bus.size() == 5)
      fail_at(r.file, v.source(), q + ": \"unix:\" needs a socket path (\"unix:/run/can.sock\")");
    return bus;
  }
  // A network interface name: 1..15 characters (IFNAMSIZ - 1), no '/', no white space.
  const bool bad_char = bus.find_first_of("/ \t\n:") != std::string::npos;
  if (bus.empty() || bus.size() > 15 || bad_char)
    fail_at(
        r.file, v.source(),
        fmt::format("{} must be a SocketCAN interface name (\"can0\") or \"unix:PATH\", got '{}'",
                    q, bus));
  return bus;
}

/// A time in s that the driver turns into whole milliseconds.
double read_ms_time(const Reader& r, const toml::node& v, const std::string& q, double lo_s,
                    double hi_s) {
  const double s = r.in_range(v, q, lo_s, hi_s);
  const double ms = s * 1000.0;
  if (std::abs(ms - std::round(ms)) > 1e-6)
    fail_at(r.file, v.source(),
            fmt::format("{} must be a whole number of milliseconds, got {} s", q, s));
  return s;
}

// --- driver = "canopen" -------------------------------------------------------------------

struct CanopenDraft {
  drivers::canopen::CanopenArmConfig cfg;
  bool bus_set = false;
  std::vector<std::uint8_t> node_ids;
  PerJoint zero, direction, gear, cpr, lower, upper;
};

const std::vector<Key<CanopenDraft>>& canopen_keys() {
  using D = CanopenDraft;
  static const std::vector<Key<D>> keys = [] {
    std::vector<Key<D>> k;
    k.push_back({"bus", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.bus = read_bus(r, v, q);
                   d.bus_set = true;
                 }});
    k.push_back({"node_ids", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   const toml::array* a = v.as_array();
                   if (a == nullptr || a->empty())
                     fail_at(r.file, v.source(),
                             q + " must be an array of CANopen node IDs (1..127), one per joint in "
                                 "the arm's order");
                   d.node_ids.clear();
                   for (const auto& item : *a) {
                     const auto id = static_cast<std::uint8_t>(r.integer(item, q + "[]", 1, 127));
                     if (std::find(d.node_ids.begin(), d.node_ids.end(), id) != d.node_ids.end())
                       fail_at(r.file, item.source(),
                               fmt::format("{}: node ID {} appears twice", q, id));
                     d.node_ids.push_back(id);
                   }
                 }});
    add_joint_keys(k);
    k.push_back({"counts_per_revolution",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cpr.read(r, v, q, true);
                   for (double x : d.cpr.values)
                     if (x < 2.0 || x > static_cast<double>(1 << 30))
                       fail_at(r.file, v.source(),
                               fmt::format("{} entries must be in 2..{}", q, 1 << 30));
                 }});
    k.push_back({"mode", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   const std::string m = r.string(v, q);
                   using drivers::canopen::CanopenMode;
                   if (m == "csp")
                     d.cfg.mode = CanopenMode::kCyclicSyncPosition;
                   else if (m == "pp")
                     d.cfg.mode = CanopenMode::kProfilePosition;
                   else
                     fail_at(r.file, v.source(),
                             fmt::format("{} must be \"csp\" or \"pp\", got '{}'", q, m));
                 }});
    k.push_back(
        {"master_node_id", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.master_node_id = static_cast<std::uint8_t>(r.integer(v, q, 1, 127));
         }});
    k.push_back(
        {"sync_period_s", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.sync_period_s = read_ms_time(r, v, q, 0.001, 0.255);
         }});
    k.push_back({"node_heartbeat_period_s",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.node_heartbeat_period_s = read_ms_time(r, v, q, 0.001, 65.535);
                 }});
    k.push_back({"heartbeat_timeout_s",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.heartbeat_timeout_s = r.in_range(v, q, 0.002, 600.0);
                 }});
    k.push_back({"master_heartbeat_period_s",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.master_heartbeat_period_s = r.in_range(v, q, 0.001, 65.535);
                 }});
    k.push_back({"node_heartbeat_consumer_s",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.node_heartbeat_consumer_s = read_ms_time(r, v, q, 0.0, 65.535);
                 }});
    k.push_back(
        {"boot_timeout_s", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.boot_timeout_s = r.in_range(v, q, 0.001, 60.0);
         }});
    k.push_back(
        {"boot_attempts", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.boot_attempts = static_cast<int>(r.integer(v, q, 1, 100));
         }});
    k.push_back(
        {"sdo_timeout_s", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.sdo_timeout_s = r.in_range(v, q, 0.001, 10.0);
         }});
    k.push_back(
        {"sdo_retries", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.sdo_retries = static_cast<int>(r.integer(v, q, 0, 20));
         }});
    k.push_back({"state_step_timeout_s",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.state_step_timeout_s = r.in_range(v, q, 0.001, 60.0);
                 }});
    k.push_back({"following_error_window_counts",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.following_error_window_counts =
                       static_cast<std::uint32_t>(r.integer(v, q, 0, 0xFFFFFFFFLL));
                 }});
    k.push_back({"following_error_time_ms",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.following_error_time_ms =
                       static_cast<std::uint16_t>(r.integer(v, q, 0, 65535));
                 }});
    k.push_back({"following_error_window_rad",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.following_error_window_rad = r.in_range(v, q, 0.0, 10.0);
                 }});
    k.push_back({"profile_velocity_counts_s",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.profile_velocity_counts_s =
                       static_cast<std::uint32_t>(r.integer(v, q, 0, 0xFFFFFFFFLL));
                 }});
    k.push_back({"profile_acceleration_counts_s2",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.profile_acceleration_counts_s2 =
                       static_cast<std::uint32_t>(r.integer(v, q, 0, 0xFFFFFFFFLL));
                 }});
    k.push_back({"position_window_counts",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.position_window_counts =
                       static_cast<std::uint32_t>(r.integer(v, q, 0, 0xFFFFFFFFLL));
                 }});
    k.push_back({"stale_command_timeout_s",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.stale_command_timeout_s = r.in_range(v, q, 0.001, 10.0);
                 }});
    k.push_back({"stale_state_timeout_s",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.stale_state_timeout_s = r.in_range(v, q, 0.001, 10.0);
                 }});
    k.push_back({"io_thread_rt_priority",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.io_thread_rt_priority = static_cast<int>(r.integer(v, q, 0, 99));
                 }});
    return k;
  }();
  return keys;
}

/// The key a driver validate() message is about ("canopen arm: sync_period_s ..." ->
/// sync_period_s).
std::string key_named_in(const std::string& message, const std::vector<std::string>& keys) {
  if (message.find("the master's node ID") != std::string::npos) return "master_node_id";
  std::string best;
  std::size_t best_pos = std::string::npos;
  for (const auto& k : keys) {
    const auto p = message.find(k);
    if (p != std::string::npos && (p < best_pos || (p == best_pos && k.size() > best.size()))) {
      best = k;
      best_pos = p;
    }
  }
  return best;
}

// --- driver = "ati-can" -------------------------------------------------------------------

struct AtiDraft {
  drivers::ati::AtiCanConfig cfg;
  bool bus_set = false;
};

const std::vector<Key<AtiDraft>>& ati_keys() {
  using D = AtiDraft;
  static const std::vector<Key<D>> keys = [] {
    std::vector<Key<D>> k;
    k.push_back({"bus", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.bus = read_bus(r, v, q);
                   d.bus_set = true;
                 }});
    k.push_back({"base_id", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.base_id = static_cast<std::uint32_t>(r.integer(v, q, 0, 0x7F9));
                 }});
    k.push_back({"counts_per_force", [](const Reader& r, const toml::node& v, const std::string& q,
                                        D& d) { d.cfg.counts_per_force = r.positive(v, q); }});
    k.push_back({"counts_per_torque", [](const Reader& r, const toml::node& v, const std::string& q,
                                         D& d) { d.cfg.counts_per_torque = r.positive(v, q); }});
    k.push_back(
        {"poll_period_s", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.poll_period_s = r.in_range(v, q, 0.0001, 1.0);
         }});
    k.push_back(
        {"stale_timeout_s", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
           d.cfg.stale_timeout_s = r.in_range(v, q, 0.0002, 60.0);
         }});
    k.push_back({"bias_on_activate", [](const Reader& r, const toml::node& v, const std::string& q,
                                        D& d) { d.cfg.bias_on_activate = r.boolean(v, q); }});
    k.push_back({"xy_matrix", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   read_xy_matrix(r, v, q, d.cfg.xy_matrix);
                 }});
    k.push_back({"z_sign", [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.z_sign = static_cast<double>(r.integer(v, q, -1, 1));
                   if (d.cfg.z_sign == 0.0) fail_at(r.file, v.source(), q + " must be 1 or -1");
                 }});
    k.push_back({"box_sample_rate_hz",
                 [](const Reader& r, const toml::node& v, const std::string& q, D& d) {
                   d.cfg.box_sample_rate_hz = r.in_range(v, q, 1.0, 100000.0);
                 }});
    return k;
  }();
  return keys;
}

}  // namespace

void parse_canopen_arm(const Reader& r, const toml::table& t, const std::string& section,
                       HardwareArmConfig& out) {
  CanopenDraft d;
  read_keys(r, t, section, canopen_keys(), d, out.key_where);
  if (!d.bus_set)
    fail_at(r.file, t.source(), section + ": bus is required (\"can0\" or \"unix:PATH\")");
  if (d.node_ids.empty())
    fail_at(r.file, t.source(),
            section +
                ": node_ids is required (one CANopen node ID per joint, in the arm's joint order)");
  const std::size_t n = d.node_ids.size();
  const std::string count_from = section + ".node_ids";
  d.zero.check_count(n, section + ".zero_offset_counts", count_from);
  d.direction.check_count(n, section + ".direction", count_from);
  d.gear.check_count(n, section + ".gear_ratio", count_from);
  d.cpr.check_count(n, section + ".counts_per_revolution", count_from);
  d.lower.check_count(n, section + ".lower_rad", count_from);
  d.upper.check_count(n, section + ".upper_rad", count_from);
  // One number: the arm-wide resolution; an array: each joint's own.
  if (d.cpr.set && d.cpr.scalar)
    d.cfg.counts_per_revolution = static_cast<std::int32_t>(d.cpr.values[0]);
  for (std::size_t i = 0; i < n; ++i) {
    drivers::canopen::CanopenJointConfig j;
    j.node_id = d.node_ids[i];
    j.zero_offset_counts = static_cast<std::int32_t>(d.zero.at(i, j.zero_offset_counts));
    j.direction = static_cast<int>(d.direction.at(i, j.direction));
    j.gear_ratio = d.gear.at(i, j.gear_ratio);
    if (d.cpr.set && !d.cpr.scalar)
      j.counts_per_revolution = static_cast<std::int32_t>(d.cpr.values[i]);
    if (d.lower.set) j.lower_rad = d.lower.at(i, 0.0);
    if (d.upper.set) j.upper_rad = d.upper.at(i, 0.0);
    d.cfg.joints.push_back(j);
    if (d.lower.set) out.lower_rad.push_back(d.lower.at(i, 0.0));
    if (d.upper.set) out.upper_rad.push_back(d.upper.at(i, 0.0));
  }
  // What the driver refuses is refused here already (the joint limits are checked again with
  // the arm model's when the backend is built), naming the key where it can.
  try {
    drivers::canopen::validate(d.cfg);
  } catch (const std::invalid_argument& e) {
    const std::string key = key_named_in(e.what(), names_of(canopen_keys()));
    throw ConfigError(
        fmt::format("{}: [{}]: {}", key.empty() ? out.where : out.at(key), section, e.what()));
  }
  out.settings = std::move(d.cfg);
}

std::vector<std::string> canopen_arm_keys() { return names_of(canopen_keys()); }

void parse_ati_can_force(const Reader& r, const toml::table& t, const std::string& section,
                         HardwareForceConfig& out) {
  AtiDraft d;
  read_keys(r, t, section, ati_keys(), d, out.key_where);
  if (!d.bus_set)
    fail_at(r.file, t.source(), section + ": bus is required (\"can0\" or \"unix:PATH\")");
  try {
    drivers::ati::validate(d.cfg);
  } catch (const std::invalid_argument& e) {
    const std::string key = key_named_in(e.what(), names_of(ati_keys()));
    throw ConfigError(
        fmt::format("{}: [{}]: {}", key.empty() ? out.where : out.at(key), section, e.what()));
  }
  out.settings = std::move(d.cfg);
}

std::vector<std::string> ati_can_force_keys() { return names_of(ati_keys()); }

}  // namespace contourd::daemon::detail
