#pragma once
// Private to the daemon library: the pieces every [hardware.*] driver parser uses (a table of
// accepted keys, per-joint values, the sensor-to-table matrix), shared by hardware_config.cpp
// (the serial drivers and the dispatch table) and hardware_config_can.cpp (the CAN drivers).

#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "contourd/daemon/hardware_config.hpp"
#include "toml_reader.hpp"

namespace contourd::daemon::detail {

/// One accepted key: its name and what to do with its value.
template <typename Draft>
struct Key {
  const char* name;
  std::function<void(const Reader&, const toml::node&, const std::string& qualified, Draft&)> read;
};

/// Runs `keys` over `table` (skipping `driver`), rejecting unknown keys; records where each was
/// set.
template <typename Draft>
void read_keys(const Reader& r, const toml::table& table, const std::string& section,
               const std::vector<Key<Draft>>& keys, Draft& d,
               std::map<std::string, std::string>& key_where) {
  for (auto&& [k, v] : table) {
    const std::string name(k.str());
    if (name == "driver") continue;
    const std::string qualified = section + "." + name;
    auto it = std::find_if(keys.begin(), keys.end(),
                           [&](const Key<Draft>& key) { return name == key.name; });
    if (it == keys.end()) r.unknown(k, qualified);
    it->read(r, v, qualified, d);
    key_where[name] = location(r.file, v.source());
  }
}

/// The per-joint conversion and limit keys every arm driver takes: zero_offset_counts,
/// direction, gear_ratio, lower_rad, upper_rad (Draft's PerJoint members zero, direction, gear,
/// lower, upper).
template <typename Draft>
void add_joint_keys(std::vector<Key<Draft>>& k) {
  k.push_back({"zero_offset_counts", [](const Reader& r, const toml::node& v, const std::string& q,
                                        Draft& d) { d.zero.read(r, v, q, true); }});
  k.push_back(
      {"direction", [](const Reader& r, const toml::node& v, const std::string& q, Draft& d) {
         d.direction.read(r, v, q, true);
         for (double x : d.direction.values)
           if (x != 1.0 && x != -1.0) fail_at(r.file, v.source(), q + " entries must be 1 or -1");
       }});
  k.push_back(
      {"gear_ratio", [](const Reader& r, const toml::node& v, const std::string& q, Draft& d) {
         d.gear.read(r, v, q, false);
         for (double x : d.gear.values)
           if (!(x > 0.0) || !std::isfinite(x))
             fail_at(r.file, v.source(), q + " entries must be > 0");
       }});
  k.push_back({"lower_rad", [](const Reader& r, const toml::node& v, const std::string& q,
                               Draft& d) { d.lower.read(r, v, q, false); }});
  k.push_back({"upper_rad", [](const Reader& r, const toml::node& v, const std::string& q,
                               Draft& d) { d.upper.read(r, v, q, false); }});
}

template <typename Draft>
std::vector<std::string> names_of(const std::vector<Key<Draft>>& keys) {
  std::vector<std::string> out;
  for (const auto& k : keys) out.emplace_back(k.name);
  return out;
}

/// A per-joint value: one number for every joint, or an array with one per joint.
struct PerJoint {
  bool set = false;
  bool scalar = false;
  std::vector<double> values;
  std::string where;

  void read(const Reader& r, const toml::node& v, const std::string& q, bool integers) {
    set = true;
    where = location(r.file, v.source());
    values.clear();
    auto one = [&](const toml::node& n, const std::string& what) {
      if (integers) return static_cast<double>(r.integer(n, what, INT32_MIN, INT32_MAX));
      return r.number(n, what);
    };
    if (const toml::array* a = v.as_array()) {
      scalar = false;
      if (a->empty()) fail_at(r.file, v.source(), q + " must not be an empty array");
      for (const auto& item : *a) values.push_back(one(item, q + "[]"));
    } else {
      scalar = true;
      values.push_back(one(v, q));
    }
  }
  /// Checks the array's length against the joint count n (from `count_from`).
  void check_count(std::size_t n, const std::string& q, const std::string& count_from) const {
    if (set && !scalar && values.size() != n)
      throw ConfigError(
          fmt::format("{}: {} has {} entries, {} has {}: give one per joint (or a single number "
                      "for all joints)",
                      where, q, values.size(), count_from, n));
  }
  /// The value for joint i.
  [[nodiscard]] double at(std::size_t i, double fallback) const {
    if (!set) return fallback;
    return scalar ? values[0] : values[i];
  }
};

/// `xy_matrix = [a, b, c, d]`: row-major 2x2, table = R * sensor, a rotation or reflection.
inline void read_xy_matrix(const Reader& r, const toml::node& v, const std::string& q,
                           std::array<double, 4>& m) {
  const toml::array* a = v.as_array();
  if (a == nullptr || a->size() != 4)
    fail_at(r.file, v.source(),
            q + " must be an array of 4 numbers (row-major 2x2: table = R * sensor)");
  for (std::size_t i = 0; i < 4; ++i) m[i] = r.number(*a->get(i), q + "[]");
  const double det = m[0] * m[3] - m[1] * m[2];
  if (!(std::abs(std::abs(det) - 1.0) < 1e-6))
    fail_at(r.file, v.source(),
            fmt::format("{} must be a rotation or reflection (|det| = 1), det = {}", q, det));
}

/// The CAN drivers' parsers and key lists (hardware_config_can.cpp).
void parse_canopen_arm(const Reader& r, const toml::table& t, const std::string& section,
                       HardwareArmConfig& out);
std::vector<std::string> canopen_arm_keys();
void parse_ati_can_force(const Reader& r, const toml::table& t, const std::string& section,
                         HardwareForceConfig& out);
std::vector<std::string> ati_can_force_keys();

}  // namespace contourd::daemon::detail
