#pragma once
// Private to the daemon library: typed reads of TOML values that throw ConfigError naming
// "FILE:LINE:COL: key must be ..." (config.cpp and hardware_config.cpp share it).

#include <fmt/format.h>
#include <toml++/toml.h>

#include <cmath>
#include <cstdint>
#include <string>

#include "contourd/daemon/config.hpp"

namespace contourd::daemon::detail {

inline std::string location(const std::string& file, const toml::source_region& where) {
  return fmt::format("{}:{}:{}", file, where.begin.line, where.begin.column);
}

[[noreturn]] inline void fail_at(const std::string& file, const toml::source_region& where,
                                 const std::string& reason) {
  throw ConfigError(fmt::format("{}: {}", location(file, where), reason));
}

struct Reader {
  const std::string& file;

  double number(const toml::node& v, const std::string& key) const {
    if (auto d = v.value_exact<double>()) return *d;
    if (auto i = v.value_exact<std::int64_t>()) return static_cast<double>(*i);
    fail_at(file, v.source(), fmt::format("{} must be a number", key));
  }
  double positive(const toml::node& v, const std::string& key) const {
    const double d = number(v, key);
    if (!(d > 0.0) || !std::isfinite(d))
      fail_at(file, v.source(), fmt::format("{} must be a positive number, got {}", key, d));
    return d;
  }
  /// A number in [lo, hi].
  double in_range(const toml::node& v, const std::string& key, double lo, double hi) const {
    const double d = number(v, key);
    if (!(d >= lo && d <= hi))
      fail_at(file, v.source(), fmt::format("{} must be in {}..{}, got {}", key, lo, hi, d));
    return d;
  }
  std::int64_t integer(const toml::node& v, const std::string& key, std::int64_t lo,
                       std::int64_t hi) const {
    auto i = v.value_exact<std::int64_t>();
    if (!i) fail_at(file, v.source(), fmt::format("{} must be an integer", key));
    if (*i < lo || *i > hi)
      fail_at(file, v.source(), fmt::format("{} must be in {}..{}, got {}", key, lo, hi, *i));
    return *i;
  }
  bool boolean(const toml::node& v, const std::string& key) const {
    auto b = v.value_exact<bool>();
    if (!b) fail_at(file, v.source(), fmt::format("{} must be true or false", key));
    return *b;
  }
  std::string string(const toml::node& v, const std::string& key) const {
    auto s = v.value_exact<std::string>();
    if (!s) fail_at(file, v.source(), fmt::format("{} must be a string", key));
    return *s;
  }
  const toml::table& table(const toml::node& v, const std::string& key) const {
    const toml::table* t = v.as_table();
    if (t == nullptr) fail_at(file, v.source(), fmt::format("{} must be a table ([{}])", key, key));
    return *t;
  }
  [[noreturn]] void unknown(const toml::key& k, const std::string& qualified) const {
    fail_at(file, k.source(), fmt::format("unknown key '{}'", qualified));
  }
};

}  // namespace contourd::daemon::detail

namespace contourd::daemon {
struct HardwareConfig;
namespace detail {
/// Parses the [hardware] table (hardware_config.cpp). @throws ConfigError.
void parse_hardware_section(const Reader& r, const toml::table& table, HardwareConfig& out);
}  // namespace detail
}  // namespace contourd::daemon
