#pragma once
/// @file
/// contourd's configuration: the TOML file (every key documented in systemd/contourd.toml),
/// command-line flags that override it, and the resolution of default paths.

#include <cstdint>
#include <map>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "contourd/daemon/hardware_config.hpp"
#include "contourd/daemon/safety.hpp"
#include "contourd/tracker/params.hpp"

namespace contourd::daemon {

/// A configuration or command-line error; what() names the file, line and key (or the flag).
class ConfigError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// Where the API listens.
struct ListenAddress {
  enum class Kind { kUnix, kTcp };
  Kind kind = Kind::kUnix;
  std::string path;        ///< kUnix: socket path
  std::string host;        ///< kTcp: address or "localhost"
  std::uint16_t port = 0;  ///< kTcp
  /// "unix:/run/contourd/api.sock", "tcp:127.0.0.1:7450", "tcp:[::1]:7450".
  [[nodiscard]] std::string to_string() const;
};

/// Parses "unix:PATH" or "tcp:HOST:PORT" (IPv6 hosts in brackets). Any TCP host is parsed; a
/// non-loopback one is allowed only with [tls] (load_config_file, parse_command_line).
/// @throws ConfigError naming the address and what is wrong.
ListenAddress parse_listen_address(const std::string& text);

/// True for 127.0.0.0/8, ::1 and "localhost".
bool is_loopback_host(const std::string& host);

/// [daemon]
struct DaemonConfig {
  std::string log_level = "info";    ///< trace, debug, info, warn, error, critical, off
  double shutdown_timeout_s = 30.0;  ///< SIGTERM: longest wait for the safe stop
};

/// [api]
struct ApiConfig {
  std::vector<ListenAddress> listen;  ///< empty: the default Unix socket (resolve_paths)
  std::uint32_t max_frame_bytes = 1U << 20;
  std::uint32_t max_clients = 64;
  double max_subscribe_rate_hz = 200.0;
  std::uint32_t socket_mode = 0660;
};

/// [auth]: who may do what (api/auth.hpp).
struct AuthConfig {
  std::string operator_token_file;  ///< the operator's bearer token; empty: none
  std::string viewer_token_file;    ///< the viewer's bearer token; empty: none
  /// Unix-socket peers in these groups are operators (root and the daemon's user always are).
  std::vector<std::string> unix_operator_groups{"contourd"};
  bool unix_operator_groups_set = false;  ///< false: the default, which need not exist
  std::vector<std::string> unix_viewer_groups;
  bool allow_unauthenticated_status = false;  ///< GetStatus and Subscribe without a role
  /// Wrong tokens the whole daemon answers in a row before it compares no more (all
  /// connections together), and how many a minute come back (api/auth.hpp GuessBudget).
  std::uint32_t token_failure_burst = 10;
  double token_failures_per_minute = 6.0;
};

/// [tls]: TLS on every TCP listener (api/tls.hpp reads the files). Unix sockets never use TLS.
struct TlsConfig {
  std::string cert_file;  ///< PEM certificate chain of the server; empty: no TLS
  std::string key_file;   ///< PEM private key of cert_file; mode 0600 or stricter
  /// PEM CA certificates: when set, a TCP client must present a certificate they signed.
  std::string client_ca_file;
  [[nodiscard]] bool enabled() const noexcept { return !cert_file.empty(); }
};

/// [io]: what one client may cost the I/O thread, and the slots kept for a late e-stop.
struct IoConfig {
  std::uint32_t requests_per_batch = 32;  ///< answered from one read before others get a turn
  /// Outgoing bytes queued for a client above which its requests wait and status pushes drop;
  /// a client with four times this queued (events it does not read) is disconnected.
  std::uint32_t max_queued_bytes = 1U << 20;
  double idle_timeout_s = 300.0;           ///< no request and no subscription for this long: closed
  double write_timeout_s = 30.0;           ///< one write that does not finish in this long: closed
  double handshake_timeout_s = 10.0;       ///< a TLS handshake not done in this long: closed
  std::uint32_t max_clients_per_uid = 48;  ///< Unix-socket clients of one uid (TCP: all of TCP)
  /// Connections beyond a cap still get in to one of these slots, where only EStop and
  /// GetStatus are answered; the oldest is closed to make room, so a new one always gets in.
  std::uint32_t reserve_slots = 4;
  double reserve_timeout_s = 5.0;  ///< a reserve connection is closed after this long
  double accept_backoff_s = 0.1;   ///< first pause after EMFILE/ENFILE on accept (doubles to 2 s)
  double log_interval_s = 10.0;    ///< per client: at most one bad-frame / e-stop line per interval
                                   ///< after the first few
};

/// [store]
struct StoreConfig {
  std::string db_path;  ///< empty: the default (resolve_paths)
  std::uint32_t batch_points = 256;
  double batch_interval_s = 0.050;
  /// A trace is refused up front with less than this free on the database's file system.
  std::uint32_t min_free_mb = 64;
  /// After a contour ends, the oldest ended contours beyond this many are deleted (never one in
  /// progress or a location's reference). 0: keep all.
  std::uint32_t keep_contours = 0;
};

/// [lease]: the control lease.
struct LeaseConfig {
  /// The holder's connection lost during motion: the motion goes on this long (tracker time) for
  /// it to come back with its session token, then aborts (fault LEASE_LOST). 0: at once.
  double grace_s = 2.0;
};

/// [restart]: after an unclean stop.
struct RestartConfig {
  /// No motion after an unclean stop until an operator's ResetFault.
  bool require_reset = true;
  /// The marker written at start and removed at a clean exit; empty: the store's path +
  /// ".running" (resolve_paths).
  std::string marker_path;
};

/// [tracker]: the tracker thread's loop.
struct LoopConfig {
  double period_s = 0.001;
  bool realtime = true;  ///< try SCHED_FIFO and mlockall
  int rt_priority = 80;
};

/// [tracker]: what a trace uses unless its request says otherwise.
struct TraceDefaults {
  double start_x_mm = -120.0;  ///< default approach start point
  double start_y_mm = 0.0;
  std::optional<double> heading_deg;  ///< default: towards the table centre
  /// A StartTrace without a start point searches for the part (parallel approach lines along the
  /// heading, covering the reachable area) instead of one approach line from start_x/y_mm.
  bool search_without_start = true;
  tracker::TrackerParams params;  ///< defaults of every trace ([tracker] mode/direction
                                  ///< and [tracker.params])
  std::map<std::string, double> param_overrides;  ///< what [tracker.params] set
};

/// [sim]
struct SimConfig {
  std::string object;  ///< part file; empty: the shipped square-60
  /// The simulated cell's deviations (sim/README.md "Cell files"); empty or "nominal": none.
  /// Read into the simulator only, never into the daemon's own arm model.
  std::string cell;
  double speed = 1.0;  ///< 0 = as fast as possible ("max"), else real-time factor
  std::uint64_t seed = 1;
  bool noise = true;
};

/// The whole configuration, one struct per section; each component takes its own.
struct Config {
  std::string config_file;  ///< the file read, empty if none
  DaemonConfig daemon;
  ApiConfig api;
  AuthConfig auth;
  TlsConfig tls;
  IoConfig io;
  StoreConfig store;
  LeaseConfig lease;
  RestartConfig restart;
  LoopConfig loop;
  TraceDefaults trace;
  // [backend]
  std::string backend = "sim";  ///< "sim" or "hardware"
  std::string backend_where;    ///< "FILE:LINE:COL" of backend.type, if set
  // [hardware] (backend "hardware")
  HardwareConfig hardware;
  SimConfig sim;
  SafetyConfig safety;  ///< [safety]: the envelope no request can lift

  /// The effective configuration as TOML (GetConfig, --check-config).
  [[nodiscard]] std::string to_toml() const;
};

/// Reads a TOML file. @throws ConfigError "FILE:LINE:COL: reason" on a syntax error, an unknown
/// key, a wrong type or a bad value, and "FILE: reason" for keys that do not fit together (a
/// non-loopback TCP address without [tls], a [tls] key_file without cert_file).
Config load_config_file(const std::string& path);

/// What the command line asked for besides configuration.
struct CommandLine {
  bool help = false;
  bool version = false;
  bool check_config = false;  ///< print the effective config and exit
  bool db_check = false;      ///< PRAGMA quick_check of the store, print, exit 0 / 1
  bool db_recover = false;    ///< copy what can be read into a new store, keep the old file
};

/// Parses the command line: reads --config FILE (if given) first, then applies the other flags
/// over it. @throws ConfigError naming the flag.
Config parse_command_line(int argc, const char* const* argv, CommandLine& cmd);

/// The usage text.
std::string usage();

/// Fills in default listen address and db path: $RUNTIME_DIRECTORY / $STATE_DIRECTORY, else
/// /run/contourd and /var/lib/contourd, else the user's runtime and state directories when
/// those are not writable. Each fallback appends a line to `notes`.
void resolve_paths(Config& config, std::vector<std::string>& notes);

}  // namespace contourd::daemon
