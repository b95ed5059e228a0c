#include "contourd/daemon/config.hpp"

#include <fmt/format.h>
#include <toml++/toml.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <sstream>

#include "contourd/daemon/hardware_config.hpp"
#include "contourd/daemon/params_map.hpp"
#include "toml_reader.hpp"

namespace contourd::daemon {
namespace {

namespace fs = std::filesystem;

using detail::fail_at;
using detail::Reader;

const char* const kLogLevels[] = {"trace", "debug", "info", "warn", "error", "critical", "off"};

bool valid_log_level(const std::string& l) {
  for (const char* k : kLogLevels)
    if (l == k) return true;
  return false;
}

double parse_sim_speed(const std::string& text, const std::string& where) {
  if (text == "max") return 0.0;
  char* end = nullptr;
  errno = 0;
  const double f = std::strtod(text.c_str(), &end);
  if (end == text.c_str() || *end != '\0' || errno != 0 || !(f > 0.0) || !std::isfinite(f) ||
      f > 1000.0)
    throw ConfigError(fmt::format(
        "{}: sim speed must be 'max' or a real-time factor in (0, 1000], got '{}'", where, text));
  return f;
}

tracker::Mode parse_mode(const std::string& s, bool& ok) {
  ok = true;
  if (s == "continuous") return tracker::Mode::kContinuous;
  if (s == "stepwise") return tracker::Mode::kStepwise;
  ok = false;
  return tracker::Mode::kContinuous;
}

tracker::Direction parse_direction(const std::string& s, bool& ok) {
  ok = true;
  if (s == "cw") return tracker::Direction::kCw;
  if (s == "ccw") return tracker::Direction::kCcw;
  ok = false;
  return tracker::Direction::kCw;
}

std::string quoted_list(const std::vector<std::string>& names) {
  std::string s;
  for (const auto& n : names) s += fmt::format("{}\"{}\"", s.empty() ? "" : " or ", n);
  return s;
}

bool dir_writable(const fs::path& dir) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  return fs::is_directory(dir, ec) && ::access(dir.c_str(), W_OK | X_OK) == 0;
}

std::string env_or(const char* name, const std::string& fallback) {
  const char* v = std::getenv(name);
  return (v != nullptr && *v != '\0') ? std::string(v) : fallback;
}

std::string first_dir(
    const std::string& list) {  // $RUNTIME_DIRECTORY may hold several, ':'-separated
  const auto colon = list.find(':');
  return colon == std::string::npos ? list : list.substr(0, colon);
}

// [auth] and its flags (api/auth.hpp reads the token files and resolves the groups).

std::vector<std::string> split_groups(const std::string& list, const std::string& where) {
  std::vector<std::string> out;
  std::size_t at = 0;
  while (at <= list.size()) {
    const auto comma = list.find(',', at);
    const std::string name =
        list.substr(at, comma == std::string::npos ? std::string::npos : comma - at);
    if (name.empty() && !list.empty())
      throw ConfigError(fmt::format("{}: empty group name in '{}' (GROUP,GROUP...)", where, list));
    if (!name.empty()) out.push_back(name);
    if (comma == std::string::npos) break;
    at = comma + 1;
  }
  return out;
}

void parse_auth_section(const Reader& r, const toml::table& t, AuthConfig& a) {
  auto groups = [&](const toml::node& v, const std::string& key) {
    const toml::array* arr = v.as_array();
    if (arr == nullptr)
      fail_at(r.file, v.source(), fmt::format("{} must be an array of group names", key));
    std::vector<std::string> out;
    for (const auto& item : *arr) {
      std::string g = r.string(item, key + "[]");
      if (g.empty()) fail_at(r.file, item.source(), fmt::format("{}: empty group name", key));
      out.push_back(std::move(g));
    }
    return out;
  };
  for (auto&& [k, v] : t) {
    const std::string name(k.str());
    if (name == "operator_token_file") {
      a.operator_token_file = r.string(v, "auth.operator_token_file");
    } else if (name == "viewer_token_file") {
      a.viewer_token_file = r.string(v, "auth.viewer_token_file");
    } else if (name == "unix_operator_groups") {
      a.unix_operator_groups = groups(v, "auth.unix_operator_groups");
      a.unix_operator_groups_set = true;
    } else if (name == "unix_viewer_groups") {
      a.unix_viewer_groups = groups(v, "auth.unix_viewer_groups");
    } else if (name == "allow_unauthenticated_status") {
      a.allow_unauthenticated_status = r.boolean(v, "auth.allow_unauthenticated_status");
    } else if (name == "token_failure_burst") {
      a.token_failure_burst =
          static_cast<std::uint32_t>(r.integer(v, "auth.token_failure_burst", 1, 10000));
    } else if (name == "token_failures_per_minute") {
      a.token_failures_per_minute = r.in_range(v, "auth.token_failures_per_minute", 0.01, 6000.0);
    } else {
      r.unknown(k, "auth." + name);
    }
  }
}

/// Applies an [auth] flag; false if `flag` is none of them. `value` is the flag's argument.
template <class Need>
bool auth_flag(const std::string& flag, bool has_inline, const std::string& inline_value,
               Need&& need, AuthConfig& a) {
  if (flag == "--operator-token-file") {
    a.operator_token_file = need("a FILE");
  } else if (flag == "--viewer-token-file") {
    a.viewer_token_file = need("a FILE");
  } else if (flag == "--unix-operator-groups") {
    a.unix_operator_groups = split_groups(need("GROUP,GROUP..."), flag);
    a.unix_operator_groups_set = true;
  } else if (flag == "--unix-viewer-groups") {
    a.unix_viewer_groups = split_groups(need("GROUP,GROUP..."), flag);
  } else if (flag == "--token-failure-burst") {
    const std::string text = need("N (1..10000)");
    char* end = nullptr;
    const long n = std::strtol(text.c_str(), &end, 10);
    if (text.empty() || *end != '\0' || n < 1 || n > 10000)
      throw ConfigError(fmt::format("{} {}: expected a whole number in 1..10000", flag, text));
    a.token_failure_burst = static_cast<std::uint32_t>(n);
  } else if (flag == "--token-failures-per-minute") {
    const std::string text = need("N (0.01..6000)");
    char* end = nullptr;
    const double x = std::strtod(text.c_str(), &end);
    if (text.empty() || *end != '\0' || !(x >= 0.01 && x <= 6000.0))
      throw ConfigError(fmt::format("{} {}: expected a number in 0.01..6000", flag, text));
    a.token_failures_per_minute = x;
  } else if (flag == "--allow-unauthenticated-status") {
    if (!has_inline || inline_value == "true")
      a.allow_unauthenticated_status = true;
    else if (inline_value == "false")
      a.allow_unauthenticated_status = false;
    else
      throw ConfigError(
          fmt::format("{}={}: expected true or false (or no value)", flag, inline_value));
  } else {
    return false;
  }
  return true;
}

toml::table auth_toml(const AuthConfig& a) {
  toml::array op;
  for (const auto& g : a.unix_operator_groups) op.push_back(g);
  toml::array view;
  for (const auto& g : a.unix_viewer_groups) view.push_back(g);
  toml::table t{{"operator_token_file", a.operator_token_file},
                {"viewer_token_file", a.viewer_token_file},
                {"unix_viewer_groups", view},
                {"allow_unauthenticated_status", a.allow_unauthenticated_status},
                {"token_failure_burst", static_cast<std::int64_t>(a.token_failure_burst)},
                {"token_failures_per_minute", a.token_failures_per_minute}};
  // The default group need not exist; written out it would have to.
  if (a.unix_operator_groups_set) t.insert("unix_operator_groups", op);
  return t;
}

// [tls] and its flags (api/tls.hpp reads and checks the files at start).

void parse_tls_section(const Reader& r, const toml::table& t, TlsConfig& tls) {
  for (auto&& [k, v] : t) {
    const std::string name(k.str());
    if (name == "cert_file")
      tls.cert_file = r.string(v, "tls.cert_file");
    else if (name == "key_file")
      tls.key_file = r.string(v, "tls.key_file");
    else if (name == "client_ca_file")
      tls.client_ca_file = r.string(v, "tls.client_ca_file");
    else
      r.unknown(k, "tls." + name);
  }
}

/// Applies a [tls] flag; false if `flag` is none of them.
template <class Need>
bool tls_flag(const std::string& flag, Need&& need, TlsConfig& tls) {
  if (flag == "--tls-cert-file")
    tls.cert_file = need("a FILE");
  else if (flag == "--tls-key-file")
    tls.key_file = need("a FILE");
  else if (flag == "--tls-client-ca-file")
    tls.client_ca_file = need("a FILE");
  else
    return false;
  return true;
}

toml::table tls_toml(const TlsConfig& tls) {
  // Unset keys are left out: the section reads back as it was.
  toml::table t;
  if (!tls.cert_file.empty()) t.insert("cert_file", tls.cert_file);
  if (!tls.key_file.empty()) t.insert("key_file", tls.key_file);
  if (!tls.client_ca_file.empty()) t.insert("client_ca_file", tls.client_ca_file);
  return t;
}

/// The keys that must fit together once the file and the flags are read: [tls] complete or
/// absent, and a non-loopback TCP address only with it. `where`: the file, or "command line".
void check_transport(const Config& c, const std::string& where) {
  const TlsConfig& t = c.tls;
  if (t.cert_file.empty() != t.key_file.empty())
    throw ConfigError(fmt::format(
        "{}: [tls] needs both cert_file and key_file (--tls-cert-file FILE --tls-key-file FILE); "
        "only {} is set",
        where, t.cert_file.empty() ? "key_file" : "cert_file"));
  if (!t.client_ca_file.empty() && t.cert_file.empty())
    throw ConfigError(fmt::format(
        "{}: [tls] client_ca_file {} needs the server's own cert_file and key_file as well", where,
        t.client_ca_file));
  for (const auto& a : c.api.listen) {
    if (a.kind != ListenAddress::Kind::kTcp || is_loopback_host(a.host) || t.enabled()) continue;
    throw ConfigError(fmt::format(
        "{}: listen address '{}': '{}' is not a loopback address; remote access needs the "
        "authenticated transport (TLS): set [tls] cert_file and key_file (--tls-cert-file FILE "
        "--tls-key-file FILE), or listen on 127.0.0.1, ::1 or localhost with auth tokens, or on "
        "a Unix socket",
        where, a.to_string(), a.host));
  }
}

Config read_config_file(const std::string& path);

}  // namespace

bool is_loopback_host(const std::string& host) {
  if (host == "localhost" || host == "::1" || host == "0:0:0:0:0:0:0:1") return true;
  unsigned a = 0, b = 0, c = 0, d = 0;
  char tail = 0;
  if (std::sscanf(host.c_str(), "%u.%u.%u.%u%c", &a, &b, &c, &d, &tail) == 4)
    return a == 127 && b < 256 && c < 256 && d < 256;
  return false;
}

std::string ListenAddress::to_string() const {
  if (kind == Kind::kUnix) return "unix:" + path;
  if (host.find(':') != std::string::npos) return fmt::format("tcp:[{}]:{}", host, port);
  return fmt::format("tcp:{}:{}", host, port);
}

ListenAddress parse_listen_address(const std::string& text) {
  ListenAddress a;
  if (text.rfind("unix:", 0) == 0) {
    a.kind = ListenAddress::Kind::kUnix;
    a.path = text.substr(5);
    if (a.path.empty())
      throw ConfigError(fmt::format("listen address '{}': empty socket path", text));
    if (a.path.size() >= 108)
      throw ConfigError(
          fmt::format("listen address '{}': socket path longer than 107 bytes", text));
    return a;
  }
  if (text.rfind("tcp:", 0) == 0) {
    a.kind = ListenAddress::Kind::kTcp;
    std::string rest = text.substr(4);
    std::string port;
    if (!rest.empty() && rest[0] == '[') {
      const auto close = rest.find(']');
      if (close == std::string::npos || close + 1 >= rest.size() || rest[close + 1] != ':')
        throw ConfigError(fmt::format("listen address '{}': expected tcp:[IPV6]:PORT", text));
      a.host = rest.substr(1, close - 1);
      port = rest.substr(close + 2);
    } else {
      const auto colon = rest.rfind(':');
      if (colon == std::string::npos || colon == 0)
        throw ConfigError(fmt::format("listen address '{}': expected tcp:HOST:PORT", text));
      a.host = rest.substr(0, colon);
      port = rest.substr(colon + 1);
    }
    char* end = nullptr;
    const long p = std::strtol(port.c_str(), &end, 10);
    if (port.empty() || *end != '\0' || p < 1 || p > 65535)
      throw ConfigError(fmt::format("listen address '{}': port must be 1..65535", text));
    a.port = static_cast<std::uint16_t>(p);
    if (a.host.empty())
      throw ConfigError(fmt::format("listen address '{}': empty host (tcp:HOST:PORT)", text));
    return a;
  }
  throw ConfigError(fmt::format("listen address '{}': expected unix:PATH or tcp:HOST:PORT", text));
}

Config load_config_file(const std::string& path) {
  Config c = read_config_file(path);
  check_transport(c, path);
  return c;
}

namespace {

Config read_config_file(const std::string& path) {
  Config c;
  c.config_file = path;
  toml::table root;
  try {
    root = toml::parse_file(path);
  } catch (const toml::parse_error& e) {
    const auto& s = e.source();
    if (s.begin.line == 0) throw ConfigError(fmt::format("{}: {}", path, e.description()));
    throw ConfigError(
        fmt::format("{}:{}:{}: {}", path, s.begin.line, s.begin.column, e.description()));
  }
  const Reader r{path};
  for (auto&& [key, node] : root) {
    const std::string section(key.str());
    if (section == "daemon") {
      for (auto&& [k, v] : r.table(node, section)) {
        const std::string name(k.str());
        if (name == "log_level") {
          c.daemon.log_level = r.string(v, "daemon.log_level");
          if (!valid_log_level(c.daemon.log_level))
            fail_at(path, v.source(),
                    fmt::format("daemon.log_level must be one of trace, debug, info, "
                                "warn, error, critical, off; got '{}'",
                                c.daemon.log_level));
        } else if (name == "shutdown_timeout_s") {
          c.daemon.shutdown_timeout_s = r.positive(v, "daemon.shutdown_timeout_s");
        } else {
          r.unknown(k, "daemon." + name);
        }
      }
    } else if (section == "api") {
      for (auto&& [k, v] : r.table(node, section)) {
        const std::string name(k.str());
        if (name == "listen") {
          const toml::array* arr = v.as_array();
          if (arr == nullptr) fail_at(path, v.source(), "api.listen must be an array of strings");
          c.api.listen.clear();
          for (const auto& item : *arr) {
            const std::string s = r.string(item, "api.listen[]");
            try {
              c.api.listen.push_back(parse_listen_address(s));
            } catch (const ConfigError& e) {
              fail_at(path, item.source(), e.what());
            }
          }
        } else if (name == "max_frame_bytes") {
          c.api.max_frame_bytes =
              static_cast<std::uint32_t>(r.integer(v, "api.max_frame_bytes", 1024, 64 << 20));
        } else if (name == "max_clients") {
          c.api.max_clients = static_cast<std::uint32_t>(r.integer(v, "api.max_clients", 1, 4096));
        } else if (name == "max_subscribe_rate_hz") {
          c.api.max_subscribe_rate_hz = r.positive(v, "api.max_subscribe_rate_hz");
          if (c.api.max_subscribe_rate_hz > 1000.0)
            fail_at(path, v.source(), "api.max_subscribe_rate_hz must be at most 1000");
        } else if (name == "socket_mode") {
          c.api.socket_mode = static_cast<std::uint32_t>(r.integer(v, "api.socket_mode", 0, 0777));
        } else {
          r.unknown(k, "api." + name);
        }
      }
    } else if (section == "auth") {
      parse_auth_section(r, r.table(node, section), c.auth);
    } else if (section == "tls") {
      parse_tls_section(r, r.table(node, section), c.tls);
    } else if (section == "io") {
      for (auto&& [k, value] : r.table(node, section)) {
        // A plain reference: clang 14 cannot capture a structured binding in the lambda.
        const auto& v = value;
        const std::string name(k.str());
        const auto seconds = [&](const char* key, double lo, double hi) {
          const double x = r.positive(v, fmt::format("io.{}", key));
          if (x < lo || x > hi)
            fail_at(path, v.source(),
                    fmt::format("io.{} must be in {}..{} s, got {}", key, lo, hi, x));
          return x;
        };
        if (name == "requests_per_batch") {
          c.io.requests_per_batch =
              static_cast<std::uint32_t>(r.integer(v, "io.requests_per_batch", 1, 4096));
        } else if (name == "max_queued_bytes") {
          c.io.max_queued_bytes =
              static_cast<std::uint32_t>(r.integer(v, "io.max_queued_bytes", 65536, 256 << 20));
        } else if (name == "idle_timeout_s") {
          c.io.idle_timeout_s = seconds("idle_timeout_s", 0.05, 86400.0);
        } else if (name == "write_timeout_s") {
          c.io.write_timeout_s = seconds("write_timeout_s", 0.05, 3600.0);
        } else if (name == "handshake_timeout_s") {
          c.io.handshake_timeout_s = seconds("handshake_timeout_s", 0.05, 600.0);
        } else if (name == "max_clients_per_uid") {
          c.io.max_clients_per_uid =
              static_cast<std::uint32_t>(r.integer(v, "io.max_clients_per_uid", 1, 4096));
        } else if (name == "reserve_slots") {
          c.io.reserve_slots = static_cast<std::uint32_t>(r.integer(v, "io.reserve_slots", 1, 64));
        } else if (name == "reserve_timeout_s") {
          c.io.reserve_timeout_s = seconds("reserve_timeout_s", 0.05, 60.0);
        } else if (name == "accept_backoff_s") {
          c.io.accept_backoff_s = seconds("accept_backoff_s", 0.001, 2.0);
        } else if (name == "log_interval_s") {
          c.io.log_interval_s = seconds("log_interval_s", 0.001, 3600.0);
        } else {
          r.unknown(k, "io." + name);
        }
      }
    } else if (section == "store") {
      for (auto&& [k, v] : r.table(node, section)) {
        const std::string name(k.str());
        if (name == "db") {
          c.store.db_path = r.string(v, "store.db");
          if (c.store.db_path.empty()) fail_at(path, v.source(), "store.db must not be empty");
        } else if (name == "batch_points") {
          c.store.batch_points =
              static_cast<std::uint32_t>(r.integer(v, "store.batch_points", 1, 100000));
        } else if (name == "batch_interval_s") {
          c.store.batch_interval_s = r.positive(v, "store.batch_interval_s");
          if (c.store.batch_interval_s > 10.0)
            fail_at(path, v.source(), "store.batch_interval_s must be at most 10");
        } else if (name == "min_free_mb") {
          c.store.min_free_mb =
              static_cast<std::uint32_t>(r.integer(v, "store.min_free_mb", 0, 1000000));
        } else if (name == "keep_contours") {
          c.store.keep_contours =
              static_cast<std::uint32_t>(r.integer(v, "store.keep_contours", 0, 100000000));
        } else {
          r.unknown(k, "store." + name);
        }
      }
    } else if (section == "lease") {
      for (auto&& [k, v] : r.table(node, section)) {
        const std::string name(k.str());
        if (name == "grace_s") {
          c.lease.grace_s = r.number(v, "lease.grace_s");
          if (!(c.lease.grace_s >= 0.0 && c.lease.grace_s <= 60.0))
            fail_at(path, v.source(),
                    fmt::format("lease.grace_s must be in 0..60 s, got {}", c.lease.grace_s));
        } else {
          r.unknown(k, "lease." + name);
        }
      }
    } else if (section == "restart") {
      for (auto&& [k, v] : r.table(node, section)) {
        const std::string name(k.str());
        if (name == "require_reset") {
          c.restart.require_reset = r.boolean(v, "restart.require_reset");
        } else if (name == "marker") {
          c.restart.marker_path = r.string(v, "restart.marker");
          if (c.restart.marker_path.empty())
            fail_at(path, v.source(), "restart.marker must not be empty (leave it out instead)");
        } else {
          r.unknown(k, "restart." + name);
        }
      }
    } else if (section == "tracker") {
      for (auto&& [k, v] : r.table(node, section)) {
        const std::string name(k.str());
        if (name == "period_s") {
          c.loop.period_s = r.positive(v, "tracker.period_s");
          if (c.loop.period_s < 0.0001 || c.loop.period_s > 0.1)
            fail_at(
                path, v.source(),
                fmt::format("tracker.period_s must be in 0.0001..0.1, got {}", c.loop.period_s));
        } else if (name == "realtime") {
          c.loop.realtime = r.boolean(v, "tracker.realtime");
        } else if (name == "rt_priority") {
          c.loop.rt_priority = static_cast<int>(r.integer(v, "tracker.rt_priority", 1, 99));
        } else if (name == "start_x_mm") {
          c.trace.start_x_mm = r.number(v, "tracker.start_x_mm");
        } else if (name == "start_y_mm") {
          c.trace.start_y_mm = r.number(v, "tracker.start_y_mm");
        } else if (name == "heading_deg") {
          c.trace.heading_deg = r.number(v, "tracker.heading_deg");
        } else if (name == "search_without_start") {
          c.trace.search_without_start = r.boolean(v, "tracker.search_without_start");
        } else if (name == "mode") {
          bool ok = false;
          c.trace.params.mode = parse_mode(r.string(v, "tracker.mode"), ok);
          if (!ok) fail_at(path, v.source(), "tracker.mode must be \"continuous\" or \"stepwise\"");
        } else if (name == "direction") {
          bool ok = false;
          c.trace.params.direction = parse_direction(r.string(v, "tracker.direction"), ok);
          if (!ok) fail_at(path, v.source(), "tracker.direction must be \"cw\" or \"ccw\"");
        } else if (name == "params") {
          for (auto&& [pk, pv] : r.table(v, "tracker.params")) {
            const std::string pname(pk.str());
            const char kind = param_kind(pname);
            if (kind == '\0') r.unknown(pk, "tracker.params." + pname);
            double value = 0.0;
            if (kind == 'b')
              value = r.boolean(pv, "tracker.params." + pname) ? 1.0 : 0.0;
            else if (kind == 'i')
              value = static_cast<double>(
                  r.integer(pv, "tracker.params." + pname, -2000000000, 2000000000));
            else
              value = r.number(pv, "tracker.params." + pname);
            const std::string err = set_param(c.trace.params, pname, value);
            if (!err.empty()) fail_at(path, pv.source(), err);
            c.trace.param_overrides[pname] = value;
          }
        } else {
          r.unknown(k, "tracker." + name);
        }
      }
    } else if (section == "backend") {
      for (auto&& [k, v] : r.table(node, section)) {
        const std::string name(k.str());
        if (name == "type") {
          c.backend = r.string(v, "backend.type");
          c.backend_where = detail::location(path, v.source());
          if (c.backend != "sim" && c.backend != "hardware")
            fail_at(
                path, v.source(),
                fmt::format("backend.type must be \"sim\" or \"hardware\", got '{}'", c.backend));
        } else {
          r.unknown(k, "backend." + name);
        }
      }
    } else if (section == "sim") {
      for (auto&& [k, v] : r.table(node, section)) {
        const std::string name(k.str());
        if (name == "object") {
          c.sim.object = r.string(v, "sim.object");
        } else if (name == "cell") {
          c.sim.cell = r.string(v, "sim.cell");
        } else if (name == "speed") {
          try {
            if (v.is_string())
              c.sim.speed = parse_sim_speed(r.string(v, "sim.speed"), "sim.speed");
            else
              c.sim.speed =
                  parse_sim_speed(fmt::format("{}", r.number(v, "sim.speed")), "sim.speed");
          } catch (const ConfigError& e) {
            fail_at(path, v.source(), e.what());
          }
        } else if (name == "seed") {
          c.sim.seed = static_cast<std::uint64_t>(r.integer(v, "sim.seed", 0, INT64_MAX));
        } else if (name == "noise") {
          c.sim.noise = r.boolean(v, "sim.noise");
        } else {
          r.unknown(k, "sim." + name);
        }
      }
    } else if (section == "hardware") {
      detail::parse_hardware_section(r, r.table(node, section), c.hardware);
    } else if (section == "safety") {
      for (auto&& [k, v] : r.table(node, section)) {
        const std::string name(k.str());
        if (safety_to_map(c.safety).count(name) == 0) r.unknown(k, "safety." + name);
        const std::string err = set_safety_key(c.safety, name, r.number(v, "safety." + name));
        if (!err.empty()) fail_at(path, v.source(), err);
      }
      if (const std::string err = safety_config_issue(c.safety); !err.empty())
        fail_at(path, node.source(), err);
    } else {
      r.unknown(key, section);
    }
  }
  // The trace defaults ([tracker.params]) lie inside the envelope like any request's.
  if (const auto issue = check_envelope(c.trace.params, c.safety))
    throw ConfigError(fmt::format("{}: [tracker.params] {}", path, issue->message));
  // Every tick would integrate less motion than its period: the arm would move slower than
  // planned, everywhere.
  if (c.trace.params.motion_dt_max_s < c.loop.period_s)
    throw ConfigError(fmt::format(
        "{}: [tracker.params] motion_dt_max_s = {} s is below [tracker] period_s = {} s: every "
        "tick would move less than its time; give motion_dt_max_s >= period_s",
        path, c.trace.params.motion_dt_max_s, c.loop.period_s));
  if (c.backend == "hardware") {
    if (c.hardware.arm.driver.empty())
      throw ConfigError(fmt::format(
          "{}: backend.type = \"hardware\" needs a [hardware.arm] section (driver = {})",
          c.backend_where, quoted_list(arm_driver_names())));
    if (c.hardware.force.driver.empty())
      throw ConfigError(fmt::format(
          "{}: backend.type = \"hardware\" needs a [hardware.force] section (driver = {})",
          c.backend_where, quoted_list(force_driver_names())));
  }
  return c;
}

}  // namespace

std::string usage() {
  return "usage: contourd [--config FILE] [--sim] [--object PART.json] [--cell FILE.json]\n"
         "                [--sim-speed max|FACTOR]\n"
         "                [--listen unix:PATH | --listen tcp:HOST:PORT]... [--db PATH]\n"
         "                [--lease-grace-s S]\n"
         "                [--log-level LEVEL] [--check-config] [--db-check] [--db-recover]\n"
         "                [--help] [--version]\n"
         "  --config FILE      TOML configuration (keys: systemd/contourd.toml); flags override "
         "it\n"
         "  --sim              run the simulated cell (the default backend)\n"
         "  --object PART.json part outline for the simulator (default: the shipped square-60)\n"
         "  --cell FILE.json   the simulated cell's deviations from the arm description\n"
         "                     (sim/cells/; default nominal: none)\n"
         "  --sim-speed S      'max' (lock-step, as fast as possible) or a real-time factor (1 = "
         "real time)\n"
         "  --listen ADDR      API address, repeatable; replaces [api] listen; TCP beyond "
         "loopback\n"
         "                     only with TLS\n"
         "  --db PATH          contour store (SQLite)\n"
         "  --lease-grace-s S  motion goes on this long after its lease holder's connection is\n"
         "                     lost, for it to come back with its token ([lease] grace_s)\n"
         "  --log-level LEVEL  trace, debug, info, warn, error, critical, off\n"
         "  --operator-token-file F, --viewer-token-file F\n"
         "                     bearer tokens of TCP clients (mode 0600 or stricter)\n"
         "  --unix-operator-groups G,G  --unix-viewer-groups G,G\n"
         "                     Unix-socket roles by group (default operators: root, this\n"
         "                     user, group contourd)\n"
         "  --allow-unauthenticated-status[=true|false]\n"
         "                     GetStatus and Subscribe without a role\n"
         "  --token-failure-burst N, --token-failures-per-minute R\n"
         "                     wrong tokens answered daemon-wide before none are compared,\n"
         "                     and how many a minute come back (default 10, 6)\n"
         "  --tls-cert-file F, --tls-key-file F\n"
         "                     TLS on every TCP listener: the server's PEM certificate chain\n"
         "                     and its private key (mode 0600 or stricter)\n"
         "  --tls-client-ca-file F\n"
         "                     TCP clients must present a certificate signed by these CAs\n"
         "  --check-config     print the effective configuration and exit\n"
         "  --db-check         PRAGMA quick_check of the store: prints the result, exit 0 if\n"
         "                     sound, 1 if damaged\n"
         "  --db-recover       copy what can be read of the store into a new database (the\n"
         "                     old file is kept as PATH.damaged-<time>) and exit\n";
}

Config parse_command_line(int argc, const char* const* argv, CommandLine& cmd) {
  std::string config_file;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--config") {
      if (i + 1 >= argc) throw ConfigError("--config needs a FILE");
      config_file = argv[++i];
    } else if (a.rfind("--config=", 0) == 0) {
      config_file = a.substr(9);
    }
  }
  Config c = config_file.empty() ? Config{} : read_config_file(config_file);
  bool listen_from_flags = false;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    std::string value;
    bool has_inline = false;
    if (a.rfind("--", 0) == 0) {
      const auto eq = a.find('=');
      if (eq != std::string::npos) {
        value = a.substr(eq + 1);
        a = a.substr(0, eq);
        has_inline = true;
      }
    }
    auto need = [&](const char* what) -> std::string {
      if (has_inline) return value;
      if (i + 1 >= argc) throw ConfigError(fmt::format("{} needs {}", a, what));
      return argv[++i];
    };
    if (a == "--config") {
      need("a FILE");
    } else if (a == "--sim") {
      c.backend = "sim";
    } else if (a == "--object") {
      c.sim.object = need("a PART.json");
    } else if (a == "--cell") {
      c.sim.cell = need("a FILE.json or nominal");
    } else if (a == "--sim-speed") {
      c.sim.speed = parse_sim_speed(need("max or a FACTOR"), "--sim-speed");
    } else if (a == "--listen") {
      if (!listen_from_flags) c.api.listen.clear();
      listen_from_flags = true;
      try {
        c.api.listen.push_back(parse_listen_address(need("unix:PATH or tcp:HOST:PORT")));
      } catch (const ConfigError& e) {
        throw ConfigError(fmt::format("--listen: {}", e.what()));
      }
    } else if (a == "--db") {
      c.store.db_path = need("a PATH");
      if (c.store.db_path.empty()) throw ConfigError("--db: empty path");
    } else if (a == "--lease-grace-s") {
      const std::string t = need("SECONDS");
      char* end = nullptr;
      const double g = std::strtod(t.c_str(), &end);
      if (t.empty() || end == nullptr || *end != '\0' || !(g >= 0.0 && g <= 60.0))
        throw ConfigError(fmt::format("--lease-grace-s must be a number in 0..60, got '{}'", t));
      c.lease.grace_s = g;
    } else if (a == "--log-level") {
      c.daemon.log_level = need("a LEVEL");
      if (!valid_log_level(c.daemon.log_level))
        throw ConfigError(
            fmt::format("--log-level must be one of trace, debug, info, warn, error, "
                        "critical, off; got '{}'",
                        c.daemon.log_level));
    } else if (auth_flag(a, has_inline, value, need, c.auth)) {
    } else if (tls_flag(a, need, c.tls)) {
    } else if (a == "--check-config") {
      cmd.check_config = true;
    } else if (a == "--db-check") {
      cmd.db_check = true;
    } else if (a == "--db-recover") {
      cmd.db_recover = true;
    } else if (a == "--help" || a == "-h") {
      cmd.help = true;
    } else if (a == "--version") {
      cmd.version = true;
    } else {
      throw ConfigError(fmt::format("unknown argument '{}' (see --help)", argv[i]));
    }
  }
  check_transport(c, config_file.empty() ? std::string("command line")
                                         : fmt::format("{} and the command line", config_file));
  return c;
}

void resolve_paths(Config& c, std::vector<std::string>& notes) {
  const std::string uid = std::to_string(::getuid());
  const std::string home = env_or("HOME", "/tmp");
  if (c.api.listen.empty()) {
    fs::path dir = first_dir(env_or("RUNTIME_DIRECTORY", "/run/contourd"));
    if (!dir_writable(dir)) {
      const char* xdg = std::getenv("XDG_RUNTIME_DIR");
      const fs::path user = (xdg != nullptr && *xdg != '\0') ? fs::path(xdg) / "contourd"
                                                             : fs::path("/tmp/contourd-" + uid);
      notes.push_back(fmt::format("{} is not writable: the API socket goes to {}", dir.string(),
                                  user.string()));
      dir = user;
      dir_writable(dir);
    }
    ListenAddress a;
    a.path = (dir / "api.sock").string();
    c.api.listen.push_back(a);
  }
  if (c.store.db_path.empty()) {
    fs::path dir = first_dir(env_or("STATE_DIRECTORY", "/var/lib/contourd"));
    if (!dir_writable(dir)) {
      const fs::path user = fs::path(env_or("XDG_STATE_HOME", home + "/.local/state")) / "contourd";
      notes.push_back(fmt::format("{} is not writable: the contour store goes to {}", dir.string(),
                                  user.string()));
      dir = user;
      dir_writable(dir);
    }
    c.store.db_path = (dir / "contours.db").string();
  }
  if (c.restart.marker_path.empty()) c.restart.marker_path = c.store.db_path + ".running";
}

std::string Config::to_toml() const {
  toml::table root;
  root.insert("daemon", toml::table{{"log_level", daemon.log_level},
                                    {"shutdown_timeout_s", daemon.shutdown_timeout_s}});
  toml::array l;
  for (const auto& a : api.listen) l.push_back(a.to_string());
  root.insert("api",
              toml::table{{"listen", l},
                          {"max_frame_bytes", static_cast<std::int64_t>(api.max_frame_bytes)},
                          {"max_clients", static_cast<std::int64_t>(api.max_clients)},
                          {"max_subscribe_rate_hz", api.max_subscribe_rate_hz},
                          {"socket_mode", static_cast<std::int64_t>(api.socket_mode)}});
  if (auto* mode = root["api"]["socket_mode"].as_integer())
    mode->flags(toml::value_flags::format_as_octal);
  root.insert(
      "io", toml::table{{"requests_per_batch", static_cast<std::int64_t>(io.requests_per_batch)},
                        {"max_queued_bytes", static_cast<std::int64_t>(io.max_queued_bytes)},
                        {"idle_timeout_s", io.idle_timeout_s},
                        {"write_timeout_s", io.write_timeout_s},
                        {"handshake_timeout_s", io.handshake_timeout_s},
                        {"max_clients_per_uid", static_cast<std::int64_t>(io.max_clients_per_uid)},
                        {"reserve_slots", static_cast<std::int64_t>(io.reserve_slots)},
                        {"reserve_timeout_s", io.reserve_timeout_s},
                        {"accept_backoff_s", io.accept_backoff_s},
                        {"log_interval_s", io.log_interval_s}});
  root.insert("auth", auth_toml(auth));
  root.insert("tls", tls_toml(tls));
  toml::table st{{"batch_points", static_cast<std::int64_t>(store.batch_points)},
                 {"batch_interval_s", store.batch_interval_s},
                 {"min_free_mb", static_cast<std::int64_t>(store.min_free_mb)},
                 {"keep_contours", static_cast<std::int64_t>(store.keep_contours)}};
  // Unset (before resolve_paths) is left out: db = '' would not read back.
  if (!store.db_path.empty()) st.insert("db", store.db_path);
  root.insert("store", std::move(st));
  root.insert("lease", toml::table{{"grace_s", lease.grace_s}});
  toml::table restart_table{{"require_reset", restart.require_reset}};
  if (!restart.marker_path.empty()) restart_table.insert("marker", restart.marker_path);
  root.insert("restart", restart_table);
  toml::table params;
  for (const auto& [k, v] : trace.param_overrides) {
    const char kind = param_kind(k);
    if (kind == 'b')
      params.insert(k, v != 0.0);
    else if (kind == 'i')
      params.insert(k, static_cast<std::int64_t>(v));
    else
      params.insert(k, v);
  }
  toml::table tr{{"period_s", loop.period_s},
                 {"realtime", loop.realtime},
                 {"rt_priority", loop.rt_priority},
                 {"start_x_mm", trace.start_x_mm},
                 {"start_y_mm", trace.start_y_mm},
                 {"search_without_start", trace.search_without_start},
                 {"mode", to_string(trace.params.mode)},
                 {"direction", to_string(trace.params.direction)}};
  if (trace.heading_deg) tr.insert("heading_deg", *trace.heading_deg);
  tr.insert("params", params);
  root.insert("tracker", tr);
  root.insert("backend", toml::table{{"type", backend}});
  if (!hardware.toml.empty()) {
    try {
      root.insert("hardware", toml::parse(hardware.toml));
    } catch (const toml::parse_error&) {
      // cannot happen: the text is toml++'s own output of a parsed table
    }
  }
  toml::table sim_table{{"object", sim.object},
                        {"cell", sim.cell.empty() ? std::string("nominal") : sim.cell},
                        {"seed", static_cast<std::int64_t>(sim.seed)},
                        {"noise", sim.noise}};
  if (sim.speed == 0.0)
    sim_table.insert("speed", "max");
  else
    sim_table.insert("speed", sim.speed);
  root.insert("sim", sim_table);
  toml::table safety_table;
  for (const auto& [k, v] : safety_to_map(safety)) safety_table.insert(k, v);
  root.insert("safety", safety_table);
  std::ostringstream os;
  os << root;
  return os.str();
}

}  // namespace contourd::daemon
