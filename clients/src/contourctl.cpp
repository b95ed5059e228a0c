// contourctl: the command-line client of contourd. See clients/README.md for the commands,
// the --json formats and the exit codes.

#include <fmt/format.h>
#include <unistd.h>

#include <cctype>
#include <cerrno>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <iterator>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "contourd/clients/client.hpp"
#include "contourd/clients/compare_report.hpp"
#include "contourd/clients/export.hpp"
#include "contourd/textparse/number.hpp"

namespace {

namespace v1 = contour::v1;
namespace cc = contourd::clients;
using nlohmann::ordered_json;
using namespace std::chrono_literals;

// Exit codes (clients/README.md).
constexpr int kExitOk = 0;
constexpr int kExitError = 1;           // the daemon refused (Error reply) or a local failure
constexpr int kExitUsage = 2;           // bad command line
constexpr int kExitConnect = 3;         // the daemon cannot be reached
constexpr int kExitFault = 4;           // trace/replay --wait ended in a fault
constexpr int kExitNotClosed = 5;       // trace/replay --wait ended without closing/completing
constexpr int kExitConnectionLost = 6;  // the connection broke or the daemon spoke nonsense
constexpr int kExitNotLocated = 7;      // locate --wait ended without locating the part
constexpr int kExitNotCalibrated = 8;   // calibrate --wait ended refused

constexpr const char* kVersion = "0.1.0";

class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

constexpr const char* kUsage =
    R"(usage: contourctl [--connect unix:PATH|tcp:HOST:PORT] [--token-file F]
                  [--tls] [--ca-file F] [--cert-file F --key-file F] COMMAND [ARGS]

commands:
  status [--json]                       the daemon's state, force, position, loop statistics
  watch [--count N]                     live status (redrawn on a terminal) until Ctrl-C
  trace [--name N] [--mode stepwise|continuous] [--start X,Y] [--heading DEG]
        [--direction cw|ccw] [--param KEY=VALUE]... [--search] [--wait] [--json]
                                        start tracing; prints the new contour id
  abort [--take-control]                stop the running trace or replay safely (retreat)
  estop                                 emergency stop (hold position, fault ESTOP)
  reset [--take-control]                leave the fault state; acknowledges an unclean stop
                                        (status needs_reset) so that motion is allowed again
  home [--take-control]                 move to the home pose
                                        --take-control: take the lease from its holder (a
                                        trace --wait elsewhere, a client gone), logged
  list [--json]                         stored contours, newest first
  show ID [--json]                      one contour's metadata
  export ID [--format csv|json|svg|dxf] [-o FILE]
                                        write a contour (to stdout without -o)
  delete ID                             delete a stored contour
  replay ID [--location LOC_ID] [--mode joints|path|contact] [--force N]
         [--speed-scale S] [--offset-mm D] [--allow-other-backend] [--wait] [--json]
                                        replay a stored closed contour (default mode path;
                                        contact records the part as a new contour); one
                                        traced on another backend (sim / hardware) needs
                                        --allow-other-backend
  compare REF_ID OTHER_ID [--location LOC_ID] [--tolerance MM] [--json] [--svg FILE]
                                        the other contour's deviation from the reference
                                        along its normal; features beyond the tolerance
  locate REF_ID [--touches N] [--near X,Y,DEG] [--param KEY=VALUE]... [--wait] [--json]
                                        find the pose of a placed part like contour REF_ID by
                                        a few touches; --wait exits 0 only when located
  calibrate --artefact FILE [--only compliance|kinematics] [--param KEY=VALUE]... [--wait]
            [--json]                    calibrate the cell on the artefact FILE describes; the
                                        result becomes the model in use; --wait exits 0 only
                                        when it is accepted
  calibration list|show ID|use ID|clear [--json]
                                        stored calibrations; make one the model in use, or
                                        go back to the nominal model
  sim place PART.json [--json]          simulator only: put this part on the table in place of
                                        the one there
  sim move DX,DY,DTHETA                 simulator only: turn the part DTHETA degrees about its
                                        origin, then shift it DX, DY mm
  sim remove                            simulator only: take the part off the table

The address defaults to $CONTOURD_ADDR, else the daemon's default socket. --token-file
(default $CONTOURD_TOKEN_FILE) holds the bearer token sent first (Authenticate): needed on TCP,
optional on a Unix socket where the user's groups give the role.
--tls speaks TLS to a tcp: address (a daemon with [tls]); --ca-file F (default
$CONTOURD_CA_FILE, else the system's CAs) holds the CA certificates the daemon's certificate
must chain to, and its host must be the one connected to; --cert-file F --key-file F present a
client certificate (a daemon with tls.client_ca_file). --ca-file and --cert-file imply --tls.
A Unix socket never uses TLS.
Units: mm, N, degrees, seconds. Exit codes: 0 ok, 1 error reply, 2 usage, 3 cannot connect,
4 fault, 5 not closed / not completed, 6 connection lost, 7 not located, 8 calibration refused.
)";

// ---------------------------------------------------------------------------------------------
// Command-line parsing

struct Parsed {
  std::map<std::string, std::vector<std::string>> options;
  std::vector<std::string> positionals;
  [[nodiscard]] bool has(const std::string& o) const { return options.count(o) != 0; }
  [[nodiscard]] std::optional<std::string> value(const std::string& o) const {
    const auto it = options.find(o);
    if (it == options.end()) return std::nullopt;
    return it->second.back();
  }
};

Parsed parse_args(const std::string& command, const std::vector<std::string>& args,
                  const std::set<std::string>& flags, const std::set<std::string>& valued,
                  std::size_t max_positionals) {
  Parsed p;
  for (std::size_t i = 0; i < args.size(); ++i) {
    std::string a = args[i];
    if (a.size() > 1 && a[0] == '-' &&
        !(a.size() > 1 && (std::isdigit(static_cast<unsigned char>(a[1])) || a[1] == '.'))) {
      std::optional<std::string> inline_value;
      if (const auto eq = a.find('='); eq != std::string::npos && a.rfind("--", 0) == 0) {
        inline_value = a.substr(eq + 1);
        a = a.substr(0, eq);
      }
      if (flags.count(a) != 0) {
        if (inline_value) throw UsageError(command + ": " + a + " takes no value");
        p.options[a].push_back("");
      } else if (valued.count(a) != 0) {
        if (inline_value) {
          p.options[a].push_back(*inline_value);
        } else {
          if (i + 1 >= args.size()) throw UsageError(command + ": " + a + " needs a value");
          p.options[a].push_back(args[++i]);
        }
      } else {
        throw UsageError(command + ": unknown option '" + args[i] + "'");
      }
    } else {
      p.positionals.push_back(a);
    }
  }
  if (p.positionals.size() > max_positionals) {
    throw UsageError(command + ": unexpected argument '" + p.positionals[max_positionals] + "'");
  }
  return p;
}

double parse_number(const std::string& text, const std::string& what) {
  if (const auto v = contourd::textparse::finite_number(text)) return *v;
  throw UsageError(what + ": '" + text + "' is not a number");
}

std::uint64_t parse_id(const Parsed& p, const std::string& command) {
  if (p.positionals.empty()) throw UsageError(command + ": missing contour ID");
  const std::string& t = p.positionals[0];
  if (t.empty() || t.find_first_not_of("0123456789") != std::string::npos || t.size() > 19) {
    throw UsageError(command + ": contour ID must be a positive integer, got '" + t + "'");
  }
  return std::stoull(t);
}

// ---------------------------------------------------------------------------------------------
// Output helpers

bool stderr_is_tty() { return ::isatty(STDERR_FILENO) == 1; }
bool stdout_is_tty() { return ::isatty(STDOUT_FILENO) == 1; }

ordered_json fault_json(v1::Fault fault, const std::string& message) {
  if (fault == v1::FAULT_NONE) return nullptr;
  return ordered_json{{"code", cc::fault_name(fault)}, {"message", message}};
}

// The stable contour object of `show --json`, `trace --wait --json` and `list --json`.
ordered_json info_json(const v1::ContourInfo& i, bool full) {
  ordered_json j;
  j["id"] = i.id();
  j["name"] = i.name();
  j["mode"] = cc::mode_name(i.mode());
  j["closed"] = i.closed();
  j["complete"] = i.complete();
  j["points"] = i.point_count();
  j["perimeter_mm"] = i.perimeter_mm();
  j["duration_s"] = i.duration_s();
  j["fault"] = fault_json(i.fault(), i.fault_message());
  j["created"] = cc::format_utc(
      std::chrono::system_clock::time_point(std::chrono::milliseconds(i.created_unix_ms())));
  j["in_progress"] = i.in_progress();
  j["calibration"] = i.calibration();
  if (i.parent_id() != 0) {  // a contact replay's recording
    j["parent_id"] = i.parent_id();
    j["location_id"] = i.location_id() != 0 ? ordered_json(i.location_id()) : ordered_json(nullptr);
  }
  if (full) {
    j["direction"] = cc::direction_name(i.direction());
    j["backend"] = i.backend();
    j["object"] = i.object();
    j["start_x_mm"] = i.start_x_mm();
    j["start_y_mm"] = i.start_y_mm();
    j["heading_deg"] = i.heading_deg();
    ordered_json params = ordered_json::object();
    std::map<std::string, double> sorted(i.params().begin(), i.params().end());
    for (const auto& [k, v] : sorted) params[k] = v;
    j["params"] = std::move(params);
  }
  return j;
}

ordered_json status_json(const v1::Status& s) {
  ordered_json j;
  j["activity"] = cc::activity_name(s.activity());
  j["phase"] = cc::phase_name(s.phase());
  j["mode"] = cc::mode_name(s.mode());
  j["backend"] = s.backend();
  j["force_n"] = {{"x", s.force_x_n()},
                  {"y", s.force_y_n()},
                  {"magnitude", std::hypot(s.force_x_n(), s.force_y_n())}};
  j["tip_mm"] = {{"x", s.tip_x_mm()}, {"y", s.tip_y_mm()}, {"z", s.tip_z_mm()}};
  j["joint_q_rad"] = std::vector<double>(s.joint_q_rad().begin(), s.joint_q_rad().end());
  j["contour_id"] = s.contour_id();
  j["points"] = s.point_count();
  j["points_stored"] = s.points_stored();
  j["path_length_mm"] = s.path_length_mm();
  j["distance_to_start_mm"] = s.distance_to_start_mm();
  j["trace_time_s"] = s.trace_time_s();
  j["closed"] = s.closed();
  j["replay_progress"] = s.replay_progress();
  j["fault"] = fault_json(s.fault(), s.fault_message());
  j["message"] = s.message();
  const auto& l = s.loop();
  j["loop"] = {{"cycles", l.cycles()},
               {"overruns", l.overruns()},
               {"period_s", l.period_s()},
               {"cycle_p50_us", l.cycle_p50_us()},
               {"cycle_p99_us", l.cycle_p99_us()},
               {"cycle_max_us", l.cycle_max_us()},
               {"jitter_max_us", l.jitter_max_us()},
               {"sim_speed", l.sim_speed()}};
  j["tracker_time_s"] = s.tracker_time_s();
  j["uptime_s"] = s.uptime_s();
  j["connected_clients"] = s.connected_clients();
  j["calibration_id"] = s.calibration_id();
  j["lease_held"] = s.lease_held();
  j["lease_holder"] = s.lease_holder();
  j["lease_holder_session_id"] = s.lease_holder_session_id();
  j["needs_reset"] = s.needs_reset();
  j["role"] = s.role();
  j["friction_mu"] = s.friction_mu();
  j["seq"] = s.seq();
  return j;
}

std::string status_text(const v1::Status& s) {
  std::string o;
  o += fmt::format("activity   {} (phase {}), mode {}, backend {}\n",
                   cc::activity_name(s.activity()), cc::phase_name(s.phase()),
                   cc::mode_name(s.mode()), s.backend());
  o += fmt::format("force      {:.3f} N  (fx {:.3f}, fy {:.3f})\n",
                   std::hypot(s.force_x_n(), s.force_y_n()), s.force_x_n(), s.force_y_n());
  o += fmt::format("tip        x {:.3f}  y {:.3f}  z {:.3f} mm\n", s.tip_x_mm(), s.tip_y_mm(),
                   s.tip_z_mm());
  std::string q;
  for (const double v : s.joint_q_rad()) q += fmt::format(" {:.4f}", v);
  o += fmt::format("joints    {} rad\n", q.empty() ? " -" : q);
  if (s.contour_id() != 0) {
    o += fmt::format(
        "contour    {}: {} points ({} stored), path {:.1f} mm, {:.1f} mm to start, {:.2f} s{}\n",
        s.contour_id(), s.point_count(), s.points_stored(), s.path_length_mm(),
        s.distance_to_start_mm(), s.trace_time_s(), s.closed() ? ", closed" : "");
  } else {
    o += "contour    none\n";
  }
  if (s.activity() == v1::ACTIVITY_REPLAYING) {
    o += fmt::format("replay     {:.0f}%\n", 100.0 * s.replay_progress());
  }
  o += fmt::format("fault      {}\n", s.fault() == v1::FAULT_NONE
                                          ? std::string("none")
                                          : cc::fault_name(s.fault()) + ": " + s.fault_message());
  if (!s.message().empty()) o += fmt::format("message    {}\n", s.message());
  const auto& l = s.loop();
  o += fmt::format(
      "loop       {} cycles, {} overruns, period {:.3f} ms, cycle p50 {:.1f} us p99 {:.1f} us max "
      "{:.1f} us\n",
      l.cycles(), l.overruns(), 1e3 * l.period_s(), l.cycle_p50_us(), l.cycle_p99_us(),
      l.cycle_max_us());
  if (s.needs_reset())
    o += "reset      needed: motion refused until contourctl reset (see message)\n";
  std::string lease = "free";
  if (s.lease_held()) {
    lease = s.you_hold_control() ? "held by you" : "held";
    if (!s.lease_holder().empty())
      lease += fmt::format(" ({}, client {})", s.lease_holder(), s.lease_holder_session_id());
  }
  o += fmt::format("clients    {} connected, lease {}\n", s.connected_clients(), lease);
  o += fmt::format("uptime     {:.1f} s (tracker clock {:.3f} s)\n", s.uptime_s(),
                   s.tracker_time_s());
  return o;
}

std::string status_line(const v1::Status& s) {
  return fmt::format(
      "{} phase={} contour={} points={} path_mm={:.1f} to_start_mm={:.1f} force_n={:.3f} "
      "tip_mm=({:.2f},{:.2f}) fault={}",
      cc::activity_name(s.activity()), cc::phase_name(s.phase()), s.contour_id(), s.point_count(),
      s.path_length_mm(), s.distance_to_start_mm(), std::hypot(s.force_x_n(), s.force_y_n()),
      s.tip_x_mm(), s.tip_y_mm(), cc::fault_name(s.fault()));
}

void print_json(const ordered_json& j) { std::cout << j.dump(2) << std::endl; }

// ---------------------------------------------------------------------------------------------
// Requests

struct Ctx {
  std::string address;
  std::optional<std::string> token_file;
  cc::TlsOptions tls;  ///< --tls, --ca-file, --cert-file, --key-file (TCP only)
};

v1::Response call(cc::Client& c, v1::Request r) { return c.call(std::move(r)); }

/// Sends the token first when there is one (--token-file, else $CONTOURD_TOKEN_FILE). An
/// e-stop goes out even if the token is refused: it needs none.
void login(cc::Client& c, const Ctx& ctx, bool estop = false) {
  if (!ctx.token_file) return;
  try {
    (void)c.authenticate(cc::read_token_file(*ctx.token_file));
  } catch (const std::exception& e) {
    if (!estop) throw;
    std::cerr << "contourctl: warning: " << e.what() << " (sending the e-stop anyway)" << std::endl;
  }
}

v1::Status get_status(cc::Client& c) {
  v1::Request r;
  r.mutable_get_status();
  return call(c, std::move(r)).status();
}

void acquire_control(cc::Client& c) {
  v1::Request r;
  r.mutable_acquire_control();
  (void)call(c, std::move(r));
}

void release_control(cc::Client& c) {
  v1::Request r;
  r.mutable_release_control();
  (void)call(c, std::move(r));
}

void subscribe(cc::Client& c, double rate_hz) {
  v1::Request r;
  r.mutable_subscribe()->set_rate_hz(rate_hz);
  r.mutable_subscribe()->set_events(true);
  (void)call(c, std::move(r));
}

std::optional<v1::ContourInfo> try_contour_info(cc::Client& c, std::uint64_t id) {
  v1::Request r;
  r.mutable_get_contour()->set_id(id);
  r.mutable_get_contour()->set_limit(1);
  const v1::Response resp = c.call_raw(std::move(r));
  if (resp.has_error()) {
    if (resp.error().code() == v1::Error::NOT_FOUND) return std::nullopt;
    throw cc::ApiError(resp.error());
  }
  return resp.contour().info();
}

v1::ContourInfo contour_info(cc::Client& c, std::uint64_t id) {
  v1::Request r;
  r.mutable_get_contour()->set_id(id);
  r.mutable_get_contour()->set_limit(1);
  return call(c, std::move(r)).contour().info();
}

// The force band [min, max] from a parameter map (TrackerParams names), if it has one.
struct Band {
  double min_n = 0.0, max_n = 0.0;
  bool known = false;
};

Band band_of(const google::protobuf::Map<std::string, double>& params) {
  Band b;
  const auto get = [&](const char* k) -> std::optional<double> {
    const auto it = params.find(k);
    if (it == params.end()) return std::nullopt;
    return it->second;
  };
  const auto max = get("f_band_max_n");
  auto min = get("f_band_min_n");
  if (min && *min < 0.0) {
    const auto touch = get("f_touch_n"), contact = get("f_contact_min_n");
    if (touch && contact) {
      min = 0.5 * (*touch + *contact);
    } else {
      min.reset();
    }
  }
  if (min && max) {
    b.min_n = *min;
    b.max_n = *max;
    b.known = true;
  }
  return b;
}

Band find_band(cc::Client& c, std::optional<v1::ContourInfo> info) {
  if (info) {
    const Band b = band_of(info->params());
    if (b.known) return b;
  }
  v1::Request r;
  r.mutable_get_config();
  const v1::Response resp = c.call_raw(std::move(r));
  if (resp.has_config()) return band_of(resp.config().default_params());
  return {};
}

// ---------------------------------------------------------------------------------------------
// Progress display for --wait (on stderr, so stdout stays the result)

class Progress {
 public:
  explicit Progress(bool tty) : tty_(tty) {}
  ~Progress() { finish(); }

  void status(const std::string& line) {
    const auto now = std::chrono::steady_clock::now();
    if (tty_) {
      std::cerr << "\r\x1b[K" << line << std::flush;
      open_ = true;
    } else if (now - last_ >= 1s) {
      std::cerr << line << std::endl;
      last_ = now;
    }
  }
  void event(const std::string& line) {
    finish();
    std::cerr << line << std::endl;
  }
  void finish() {
    if (open_) {
      std::cerr << "\r\x1b[K" << std::flush;
      open_ = false;
    }
  }

 private:
  bool tty_;
  bool open_ = false;
  std::chrono::steady_clock::time_point last_{};
};

std::string force_against_band(const v1::Status& s, const Band& band) {
  const double f = std::hypot(s.force_x_n(), s.force_y_n());
  if (!band.known) return fmt::format("|F| {:.2f} N", f);
  const char* where = f < band.min_n ? "below" : (f > band.max_n ? "ABOVE" : "in");
  return fmt::format("|F| {:.2f} N {} band [{:.2f}, {:.2f}]", f, where, band.min_n, band.max_n);
}

bool is_end_phase(v1::Phase p) {
  return p == v1::PHASE_DONE || p == v1::PHASE_FAULT || p == v1::PHASE_IDLE;
}

std::string event_text(const v1::Event& e) {
  std::string s =
      fmt::format("[t {:.3f} s] phase {}", e.tracker_time_s(), cc::phase_name(e.phase()));
  if (e.fault() != v1::FAULT_NONE) s += " fault " + cc::fault_name(e.fault());
  if (!e.message().empty()) s += ": " + e.message();
  return s;
}

// Waits for the trace of contour `id` to end; returns its final info.
v1::ContourInfo wait_for_trace(cc::Client& c, std::uint64_t id, const Band& band) {
  Progress progress(stderr_is_tty());
  bool saw_active = false;  // a status or event of this trace while it ran
  bool ended = false;       // status or events say it ended
  auto last_check = std::chrono::steady_clock::now();
  for (;;) {
    const auto msg = c.next_push(250ms);
    if (msg && msg->has_event()) {
      const v1::Event& e = msg->event();
      if (e.contour_id() == id || e.contour_id() == 0) {
        progress.event(event_text(e));
        if (e.phase() != v1::PHASE_IDLE && !is_end_phase(e.phase())) saw_active = true;
        if (is_end_phase(e.phase()) && saw_active) ended = true;
      }
    } else if (msg && msg->has_status_update()) {
      const v1::Status& s = msg->status_update();
      if (s.contour_id() == id) {
        if (s.activity() == v1::ACTIVITY_TRACING) {
          saw_active = true;
          progress.status(
              fmt::format("{:<10} {:>6} points  path {:7.1f} mm  to start {:6.1f} mm  {}",
                          cc::phase_name(s.phase()), s.point_count(), s.path_length_mm(),
                          s.distance_to_start_mm(), force_against_band(s, band)));
        } else if (saw_active) {
          ended = true;
        }
      }
    }
    const auto now = std::chrono::steady_clock::now();
    if (ended || now - last_check >= 1s) {
      last_check = now;
      // The store is the authority: the trace is over once the contour is no longer in progress.
      const v1::ContourInfo info = contour_info(c, id);
      if (!info.in_progress()) {
        progress.finish();
        return info;
      }
    }
  }
}

struct ReplayOutcome {
  bool completed = false;
  v1::Fault fault = v1::FAULT_NONE;
  std::string fault_message;
  double duration_s = 0.0;
  double progress = 0.0;
};

ReplayOutcome wait_for_replay(cc::Client& c, const Band& band) {
  Progress progress(stderr_is_tty());
  bool saw_active = false;
  bool ended = false;
  std::optional<double> t_start;
  double t_end = 0.0;
  v1::Fault fault = v1::FAULT_NONE;
  std::string fault_message;
  const auto started = std::chrono::steady_clock::now();
  auto last_check = started;
  for (;;) {
    const auto msg = c.next_push(250ms);
    if (msg && msg->has_event()) {
      const v1::Event& e = msg->event();
      progress.event(event_text(e));
      if (e.phase() == v1::PHASE_REPLAY) {
        saw_active = true;
        if (!t_start) t_start = e.tracker_time_s();
      } else if (saw_active) {
        // The replay's duration ends where its phase does (the retreat after it is not counted).
        if (t_end == 0.0) t_end = e.tracker_time_s();
        if (e.fault() != v1::FAULT_NONE) {
          fault = e.fault();
          fault_message = e.message();
        }
        if (is_end_phase(e.phase())) ended = true;
      }
    } else if (msg && msg->has_status_update()) {
      const v1::Status& s = msg->status_update();
      if (s.activity() == v1::ACTIVITY_REPLAYING) {
        saw_active = true;
        if (!t_start) t_start = s.tracker_time_s();
        progress.status(fmt::format("replay {:5.1f}%  {}  tip ({:.1f}, {:.1f}) mm",
                                    100.0 * s.replay_progress(), force_against_band(s, band),
                                    s.tip_x_mm(), s.tip_y_mm()));
      } else if (saw_active && s.activity() != v1::ACTIVITY_UNSPECIFIED) {
        ended = true;
        if (t_end == 0.0) t_end = s.tracker_time_s();
      }
    }
    const auto now = std::chrono::steady_clock::now();
    if (ended || now - last_check >= 1s) {
      last_check = now;
      const v1::Status s = get_status(c);
      const bool idle_now = s.activity() != v1::ACTIVITY_REPLAYING;
      // Never saw it run (it finished between our requests): accept the end state after a while.
      if (idle_now && (saw_active || now - started >= 3s)) {
        progress.finish();
        ReplayOutcome out;
        out.fault = fault != v1::FAULT_NONE ? fault : s.fault();
        out.fault_message = fault != v1::FAULT_NONE ? fault_message : s.fault_message();
        out.progress = s.replay_progress();
        if (t_end == 0.0) t_end = s.tracker_time_s();
        out.duration_s = t_start ? std::max(0.0, t_end - *t_start) : 0.0;
        out.completed = out.fault == v1::FAULT_NONE && out.progress >= 0.999;
        return out;
      }
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Commands

int cmd_status(const Ctx& ctx, const std::vector<std::string>& args) {
  const Parsed p = parse_args("status", args, {"--json"}, {}, 0);
  cc::Client c(cc::parse_address(ctx.address), ctx.tls);
  login(c, ctx);
  const v1::Status s = get_status(c);
  if (p.has("--json")) {
    print_json(status_json(s));
  } else {
    std::cout << status_text(s);
  }
  return kExitOk;
}

int cmd_watch(const Ctx& ctx, const std::vector<std::string>& args) {
  const Parsed p = parse_args("watch", args, {}, {"--count"}, 0);
  long count = -1;
  if (const auto v = p.value("--count")) {
    count = static_cast<long>(parse_number(*v, "--count"));
    if (count <= 0) throw UsageError("watch: --count must be positive");
  }
  const bool tty = stdout_is_tty();
  cc::Client c(cc::parse_address(ctx.address), ctx.tls);
  login(c, ctx);
  subscribe(c, tty ? 10.0 : 1.0);
  std::string last_event;
  long shown = 0;
  for (;;) {
    const auto msg = c.next_push(5s);
    if (!msg) continue;
    if (msg->has_event()) {
      last_event = event_text(msg->event());
      if (!tty) std::cout << "event " << last_event << std::endl;
      continue;
    }
    if (!msg->has_status_update()) continue;
    const v1::Status& s = msg->status_update();
    if (tty) {
      std::cout << "\x1b[H\x1b[2J"
                << "contourd at " << c.address() << "\n\n"
                << status_text(s);
      if (!last_event.empty()) std::cout << "last event " << last_event << "\n";
      std::cout << "\n(Ctrl-C to quit)" << std::flush;
    } else {
      std::cout << status_line(s) << std::endl;
    }
    if (count > 0 && ++shown >= count) {
      if (tty) std::cout << "\n";
      return kExitOk;
    }
  }
}

int cmd_trace(const Ctx& ctx, const std::vector<std::string>& args) {
  const Parsed p =
      parse_args("trace", args, {"--wait", "--json", "--search"},
                 {"--name", "--mode", "--start", "--heading", "--direction", "--param"}, 0);
  v1::Request req;
  v1::StartTrace* st = req.mutable_start_trace();
  if (const auto v = p.value("--name")) st->set_name(*v);
  if (const auto v = p.value("--mode")) {
    if (*v == "stepwise") {
      st->set_mode(v1::TRACE_MODE_STEPWISE);
    } else if (*v == "continuous") {
      st->set_mode(v1::TRACE_MODE_CONTINUOUS);
    } else {
      throw UsageError("trace: --mode must be stepwise or continuous, got '" + *v + "'");
    }
  }
  if (const auto v = p.value("--start")) {
    const auto comma = v->find(',');
    if (comma == std::string::npos)
      throw UsageError("trace: --start needs X,Y in mm, got '" + *v + "'");
    st->set_start_x_mm(parse_number(v->substr(0, comma), "trace --start X"));
    st->set_start_y_mm(parse_number(v->substr(comma + 1), "trace --start Y"));
  }
  if (const auto v = p.value("--heading")) st->set_heading_deg(parse_number(*v, "trace --heading"));
  if (const auto v = p.value("--direction")) {
    if (*v == "cw") {
      st->set_direction(v1::DIRECTION_CW);
    } else if (*v == "ccw") {
      st->set_direction(v1::DIRECTION_CCW);
    } else {
      throw UsageError("trace: --direction must be cw or ccw, got '" + *v + "'");
    }
  }
  if (p.has("--search")) st->set_search(true);
  if (p.has("--param")) {
    for (const auto& kv : p.options.at("--param")) {
      const auto eq = kv.find('=');
      if (eq == std::string::npos || eq == 0) {
        throw UsageError("trace: --param needs KEY=VALUE, got '" + kv + "'");
      }
      const std::string key = kv.substr(0, eq), value = kv.substr(eq + 1);
      double v = 0.0;
      if (value == "true") {
        v = 1.0;
      } else if (value == "false") {
        v = 0.0;
      } else {
        v = parse_number(value, "trace --param " + key);
      }
      (*st->mutable_params())[key] = v;
    }
  }
  const bool wait = p.has("--wait"), json = p.has("--json");

  cc::Client c(cc::parse_address(ctx.address), ctx.tls);
  login(c, ctx);
  if (wait) subscribe(c, stderr_is_tty() ? 10.0 : 1.0);
  acquire_control(c);
  const v1::Response resp = call(c, std::move(req));
  const std::uint64_t id = resp.trace_started().contour_id();
  // Without --wait the lease goes back at once; with it, this client holds the lease until the
  // motion ends (a lost connection aborts it after [lease] grace_s; contourctl abort
  // --take-control stops it from elsewhere).
  if (!wait) release_control(c);
  if (!wait) {
    if (json) {
      print_json(ordered_json{{"id", id}, {"name", resp.trace_started().name()}});
    } else {
      std::cout << id << std::endl;
    }
    return kExitOk;
  }
  if (!json)
    std::cerr << "tracing contour " << id << " '" << resp.trace_started().name() << "'"
              << std::endl;
  const Band band = find_band(c, try_contour_info(c, id));
  const v1::ContourInfo info = wait_for_trace(c, id, band);
  if (json) {
    print_json(info_json(info, false));
  } else if (info.closed()) {
    std::cout << fmt::format("contour {} '{}': closed, {} points, perimeter {:.1f} mm, {:.2f} s\n",
                             info.id(), info.name(), info.point_count(), info.perimeter_mm(),
                             info.duration_s());
  } else {
    std::cout << fmt::format(
        "contour {} '{}': NOT closed, {} points, {:.1f} mm, {:.2f} s{}\n", info.id(), info.name(),
        info.point_count(), info.perimeter_mm(), info.duration_s(),
        info.fault() == v1::FAULT_NONE
            ? std::string()
            : " — fault " + cc::fault_name(info.fault()) + ": " + info.fault_message());
  }
  if (info.closed()) return kExitOk;
  if (!json && info.fault() != v1::FAULT_NONE) {
    std::cerr << "contourctl: trace fault " << cc::fault_name(info.fault()) << ": "
              << info.fault_message() << std::endl;
  }
  return info.fault() != v1::FAULT_NONE ? kExitFault : kExitNotClosed;
}

// abort, reset, home: need the lease; estop: does not.
int cmd_simple(const Ctx& ctx, const std::string& command, const std::vector<std::string>& args) {
  const Parsed p = parse_args(command, args, {"--take-control"}, {}, 0);
  v1::Request req;
  bool needs_lease = true;
  if (command == "abort") {
    req.mutable_abort();
  } else if (command == "estop") {
    req.mutable_estop();
    needs_lease = false;
  } else if (command == "reset") {
    req.mutable_reset_fault();
  } else {
    req.mutable_home();
  }
  cc::Client c(cc::parse_address(ctx.address), ctx.tls);
  login(c, ctx, command == "estop");
  if (needs_lease && p.has("--take-control")) {
    // Takes the lease from its holder (a trace --wait elsewhere, or a client gone); logged.
    v1::Request t;
    t.mutable_take_control()->set_reason("contourctl " + command + " --take-control");
    (void)call(c, std::move(t));
  } else if (needs_lease) {
    acquire_control(c);
  }
  const v1::Response resp = call(c, std::move(req));
  std::cout << (resp.ack().message().empty() ? command + ": ok" : resp.ack().message())
            << std::endl;
  return kExitOk;
}

int cmd_list(const Ctx& ctx, const std::vector<std::string>& args) {
  const Parsed p = parse_args("list", args, {"--json"}, {}, 0);
  cc::Client c(cc::parse_address(ctx.address), ctx.tls);
  login(c, ctx);
  std::vector<v1::ContourInfo> all;
  std::uint32_t total = 0;
  for (;;) {
    v1::Request r;
    r.mutable_list_contours()->set_offset(static_cast<std::uint32_t>(all.size()));
    r.mutable_list_contours()->set_limit(1000);
    const v1::Response resp = call(c, std::move(r));
    total = resp.contours().total();
    for (const auto& i : resp.contours().contours()) all.push_back(i);
    if (resp.contours().contours_size() == 0 || all.size() >= total) break;
  }
  if (p.has("--json")) {
    ordered_json arr = ordered_json::array();
    for (const auto& i : all) {
      ordered_json j = info_json(i, false);
      j["parent_id"] = i.parent_id();
      j["location_id"] = i.location_id();
      arr.push_back(std::move(j));
    }
    print_json(arr);
    return kExitOk;
  }
  if (all.empty()) {
    std::cout << "no contours stored\n";
    return kExitOk;
  }
  std::cout << fmt::format(
      "{:>6}  {:<20}  {:<20}  {:<10}  {:>7}  {:>12}  {:<8}  {:<6}  {:<11}  {}\n", "ID", "NAME",
      "CREATED", "MODE", "POINTS", "PERIMETER", "CLOSED", "PARENT", "CALIBRATION", "FAULT");
  for (const auto& i : all) {
    std::string state = i.in_progress() ? "running" : (i.closed() ? "yes" : "no");
    if (!i.complete() && !i.in_progress()) state += "*";
    std::cout << fmt::format(
        "{:>6}  {:<20}  {:<20}  {:<10}  {:>7}  {:>9.1f} mm  {:<8}  {:<6}  {:<11}  {}\n", i.id(),
        i.name(),
        cc::format_utc(
            std::chrono::system_clock::time_point(std::chrono::milliseconds(i.created_unix_ms()))),
        cc::mode_name(i.mode()), i.point_count(), i.perimeter_mm(), state,
        i.parent_id() == 0 ? std::string("-") : std::to_string(i.parent_id()),
        i.calibration().empty() ? std::string("none") : i.calibration(),
        i.fault() == v1::FAULT_NONE ? "-" : cc::fault_name(i.fault()));
  }
  if (total > all.size()) std::cout << fmt::format("({} of {} shown)\n", all.size(), total);
  v1::Request lr;
  lr.mutable_list_locations()->set_limit(1000);
  const v1::Response locs = call(c, std::move(lr));
  if (locs.locations().locations_size() == 0) return kExitOk;
  std::cout << fmt::format("\n{:>6}  {:>6}  {:<20}  {:<8}  {:<32}  {:>10}  {}\n", "LOC", "REF",
                           "CREATED", "LOCATED", "POSE (X, Y mm, THETA deg)", "RESIDUAL", "METHOD");
  for (const auto& l : locs.locations().locations()) {
    std::cout << fmt::format(
        "{:>6}  {:>6}  {:<20}  {:<8}  {:<32}  {:>7.3f} mm  {}\n", l.id(), l.reference_id(),
        cc::format_utc(
            std::chrono::system_clock::time_point(std::chrono::milliseconds(l.created_unix_ms()))),
        !l.done() ? "running" : (l.ok() ? "yes" : "no"),
        fmt::format("{:.3f}, {:.3f}, {:.3f}", l.x_mm(), l.y_mm(), l.theta_deg()),
        l.residual_rms_mm(), l.method());
  }
  if (locs.locations().total() > static_cast<std::uint32_t>(locs.locations().locations_size()))
    std::cout << fmt::format("({} of {} locations shown)\n", locs.locations().locations_size(),
                             locs.locations().total());
  return kExitOk;
}

// The stable object of `locate --json` (clients/README.md).
ordered_json location_json(const v1::Location& l) {
  ordered_json touches = ordered_json::array();
  for (const auto& t : l.touches())
    touches.push_back(ordered_json{{"x_mm", t.x_mm()},
                                   {"y_mm", t.y_mm()},
                                   {"fx_n", t.fx_n()},
                                   {"fy_n", t.fy_n()},
                                   {"residual_mm", t.residual_mm()}});
  return ordered_json{{"id", l.id()},
                      {"reference_id", l.reference_id()},
                      {"x_mm", l.x_mm()},
                      {"y_mm", l.y_mm()},
                      {"theta_deg", l.theta_deg()},
                      {"sigma_x_mm", l.sigma_x_mm()},
                      {"sigma_y_mm", l.sigma_y_mm()},
                      {"sigma_theta_deg", l.sigma_theta_deg()},
                      {"residual_rms_mm", l.residual_rms_mm()},
                      {"touches", std::move(touches)},
                      {"duration_s", l.duration_s()},
                      {"ok", l.ok()},
                      {"message", l.message()}};
}

v1::Location get_location(cc::Client& c, std::uint64_t id) {
  v1::Request r;
  r.mutable_get_location()->set_id(id);
  return call(c, std::move(r)).location();
}

int cmd_locate(const Ctx& ctx, const std::vector<std::string>& args) {
  const Parsed p =
      parse_args("locate", args, {"--wait", "--json"}, {"--touches", "--near", "--param"}, 1);
  const std::uint64_t ref = parse_id(p, "locate");
  v1::Request req;
  auto& m = *req.mutable_locate_part();
  m.set_reference_id(ref);
  if (const auto v = p.value("--touches")) {
    const double n = parse_number(*v, "locate --touches");
    if (n < 1 || n != std::floor(n) || n > 1000)
      throw UsageError("locate: --touches needs a whole number of touches, got '" + *v + "'");
    m.set_touches_max(static_cast<std::uint32_t>(n));
  }
  if (const auto v = p.value("--near")) {
    std::vector<double> xyz;
    std::stringstream in(*v);
    std::string part;
    while (std::getline(in, part, ',')) xyz.push_back(parse_number(part, "locate --near"));
    if (xyz.size() != 3)
      throw UsageError("locate: --near needs X,Y,DEG (mm, mm, degrees), got '" + *v + "'");
    m.set_near_x_mm(xyz[0]);
    m.set_near_y_mm(xyz[1]);
    m.set_near_theta_deg(xyz[2]);
  }
  if (p.has("--param")) {
    for (const auto& kv : p.options.at("--param")) {
      const auto eq = kv.find('=');
      if (eq == std::string::npos || eq == 0)
        throw UsageError("locate: --param needs KEY=VALUE, got '" + kv + "'");
      (*m.mutable_params())[kv.substr(0, eq)] =
          parse_number(kv.substr(eq + 1), "locate --param " + kv.substr(0, eq));
    }
  }
  const bool wait = p.has("--wait"), json = p.has("--json");
  cc::Client c(cc::parse_address(ctx.address), ctx.tls);
  login(c, ctx);
  acquire_control(c);
  const v1::Response resp = call(c, std::move(req));
  if (!wait) release_control(c);
  const std::uint64_t id = resp.locate_started().location_id();
  if (!wait) {
    if (json)
      print_json(ordered_json{{"id", id}, {"reference_id", ref}});
    else
      std::cout << fmt::format("locating against contour {}: location {}\n", ref, id);
    return kExitOk;
  }
  v1::Location l;
  int shown = -1;
  for (;;) {
    l = get_location(c, id);
    if (!json && l.touches_size() != shown) {
      shown = l.touches_size();
      std::cerr << fmt::format(
          "location {}: {} touch(es){}\n", id, shown,
          l.trace_id() != 0 ? fmt::format(", tracing ({})", l.trace_id()) : std::string());
    }
    if (l.done()) break;
    std::this_thread::sleep_for(100ms);
  }
  if (json) {
    print_json(location_json(l));
  } else {
    std::cout << fmt::format("location {} of contour {}: {}\n", id, ref, l.message());
    if (l.ok())
      std::cout << fmt::format(
          "  pose x {:.3f} mm, y {:.3f} mm, theta {:.3f} deg; 1 sigma {:.4f} mm, {:.4f} mm, "
          "{:.4f} deg (statistical only); residual RMS {:.4f} mm; {} touches, {:.2f} s{}\n",
          l.x_mm(), l.y_mm(), l.theta_deg(), l.sigma_x_mm(), l.sigma_y_mm(), l.sigma_theta_deg(),
          l.residual_rms_mm(), l.touches_size(), l.duration_s(),
          l.theta_determined() ? "" : "; rotation not determined by the outline");
    for (const auto& a : l.alternatives())
      std::cout << fmt::format("  fits equally: x {:.3f} mm, y {:.3f} mm, theta {:.3f} deg\n",
                               a.x_mm(), a.y_mm(), a.theta_deg());
  }
  return l.ok() ? kExitOk : kExitNotLocated;
}

int cmd_show(const Ctx& ctx, const std::vector<std::string>& args) {
  const Parsed p = parse_args("show", args, {"--json"}, {}, 1);
  const std::uint64_t id = parse_id(p, "show");
  cc::Client c(cc::parse_address(ctx.address), ctx.tls);
  login(c, ctx);
  const v1::ContourInfo i = contour_info(c, id);
  if (p.has("--json")) {
    print_json(info_json(i, true));
    return kExitOk;
  }
  std::cout << fmt::format(
      "id           {}\nname         {}\ncreated      {}\nmode         {}\ndirection    {}\n",
      i.id(), i.name(),
      cc::format_utc(
          std::chrono::system_clock::time_point(std::chrono::milliseconds(i.created_unix_ms()))),
      cc::mode_name(i.mode()), cc::direction_name(i.direction()));
  std::cout << fmt::format(
      "closed       {}\ncomplete     {}{}\npoints       {}\nperimeter    {:.3f} mm\nduration     "
      "{:.3f} s\n",
      i.closed() ? "yes" : "no", i.complete() ? "yes" : "no",
      i.in_progress() ? " (recording now)" : "", i.point_count(), i.perimeter_mm(), i.duration_s());
  std::cout << fmt::format("calibration  {}\n",
                           i.calibration().empty() ? std::string("none") : i.calibration());
  std::cout << fmt::format("fault        {}\n",
                           i.fault() == v1::FAULT_NONE
                               ? std::string("none")
                               : cc::fault_name(i.fault()) + ": " + i.fault_message());
  std::cout << fmt::format(
      "backend      {}{}\nstart        ({:.2f}, {:.2f}) mm, heading {:.1f} deg\n", i.backend(),
      i.object().empty() ? "" : " (object " + i.object() + ")", i.start_x_mm(), i.start_y_mm(),
      i.heading_deg());
  std::map<std::string, double> sorted(i.params().begin(), i.params().end());
  if (!sorted.empty()) {
    std::cout << "params\n";
    for (const auto& [k, v] : sorted) std::cout << fmt::format("  {:<32} {}\n", k, v);
  }
  return kExitOk;
}

int cmd_export(const Ctx& ctx, const std::vector<std::string>& args) {
  const Parsed p = parse_args("export", args, {}, {"--format", "-o", "--output"}, 1);
  const std::uint64_t id = parse_id(p, "export");
  std::optional<std::string> out_path = p.value("-o");
  if (!out_path) out_path = p.value("--output");
  std::string format_name;
  if (const auto f = p.value("--format")) {
    format_name = *f;
  } else if (out_path && std::filesystem::path(*out_path).has_extension()) {
    format_name = std::filesystem::path(*out_path).extension().string().substr(1);
  } else {
    throw UsageError(
        "export: --format csv|json|svg|dxf is required (or -o FILE with one of those extensions)");
  }
  cc::ExportFormat format{};
  try {
    format = cc::parse_export_format(format_name);
  } catch (const std::invalid_argument& e) {
    throw UsageError(std::string("export: ") + e.what());
  }
  cc::Client c(cc::parse_address(ctx.address), ctx.tls);
  login(c, ctx);
  const cc::ExportContour contour = cc::fetch_contour(c, id);
  if (!out_path || *out_path == "-") {
    cc::write_export(std::cout, contour, format);
    std::cout.flush();
    return std::cout ? kExitOk : kExitError;
  }
  const std::filesystem::path target(*out_path);
  const std::filesystem::path tmp = target.string() + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out)
      throw std::runtime_error("cannot write " + target.string() + ": " + std::strerror(errno));
    if (format == cc::ExportFormat::kDxf) {
      out.close();
      cc::write_dxf(tmp, contour);
    } else {
      cc::write_export(out, contour, format);
      out.close();
      if (!out) throw std::runtime_error("writing " + tmp.string() + " failed");
    }
  }
  std::filesystem::rename(tmp, target);
  std::cerr << fmt::format("wrote contour {} ({} points) to {}\n", id, contour.points.size(),
                           target.string());
  return kExitOk;
}

int cmd_delete(const Ctx& ctx, const std::vector<std::string>& args) {
  const Parsed p = parse_args("delete", args, {}, {}, 1);
  const std::uint64_t id = parse_id(p, "delete");
  cc::Client c(cc::parse_address(ctx.address), ctx.tls);
  login(c, ctx);
  v1::Request r;
  r.mutable_delete_contour()->set_id(id);
  const v1::Response resp = call(c, std::move(r));
  std::cout << (resp.ack().message().empty() ? fmt::format("deleted contour {}", id)
                                             : resp.ack().message())
            << std::endl;
  return kExitOk;
}

int cmd_replay(const Ctx& ctx, const std::vector<std::string>& args) {
  const Parsed p =
      parse_args("replay", args, {"--wait", "--json", "--allow-other-backend"},
                 {"--speed-scale", "--offset-mm", "--location", "--mode", "--force"}, 1);
  const std::uint64_t id = parse_id(p, "replay");
  v1::Request req;
  v1::StartReplay& sr = *req.mutable_start_replay();
  sr.set_contour_id(id);
  double speed = 1.0, offset = 0.0;
  if (const auto v = p.value("--speed-scale")) speed = parse_number(*v, "replay --speed-scale");
  if (const auto v = p.value("--offset-mm")) offset = parse_number(*v, "replay --offset-mm");
  sr.set_speed_scale(speed);
  sr.set_normal_offset_mm(offset);
  std::string mode = "path";
  if (const auto v = p.value("--mode")) mode = *v;
  if (mode == "joints") {
    sr.set_mode(v1::REPLAY_MODE_JOINTS);
  } else if (mode == "path") {
    sr.set_mode(v1::REPLAY_MODE_PATH);
  } else if (mode == "contact") {
    sr.set_mode(v1::REPLAY_MODE_CONTACT);
  } else {
    throw UsageError("replay --mode: must be joints, path or contact, got '" + mode + "'");
  }
  std::uint64_t location = 0;
  if (const auto v = p.value("--location")) {
    const double d = parse_number(*v, "replay --location");
    if (!(d >= 1.0) || d != std::floor(d))
      throw UsageError("replay --location: must be a location id (1, 2, ...), got '" + *v + "'");
    location = static_cast<std::uint64_t>(d);
    sr.set_location_id(location);
  }
  if (const auto v = p.value("--force")) sr.set_process_force_n(parse_number(*v, "replay --force"));
  sr.set_allow_other_backend(p.has("--allow-other-backend"));
  const bool wait = p.has("--wait"), json = p.has("--json");

  cc::Client c(cc::parse_address(ctx.address), ctx.tls);
  login(c, ctx);
  if (wait) subscribe(c, stderr_is_tty() ? 10.0 : 1.0);
  acquire_control(c);
  const v1::Response resp = call(c, std::move(req));
  if (!wait) release_control(c);
  const v1::ReplayStarted& rs = resp.replay_started();
  const std::uint64_t recording = rs.recording_id();
  const auto recording_json = [&]() -> ordered_json {
    return recording != 0 ? ordered_json(recording) : ordered_json(nullptr);
  };
  if (!wait) {
    if (json) {
      print_json(ordered_json{{"id", id},
                              {"mode", mode},
                              {"contour_id", recording_json()},
                              {"planned_duration_s", rs.duration_s()},
                              {"path_length_mm", rs.path_length_mm()}});
    } else {
      std::cout << fmt::format(
          "replaying contour {} ({}): path {:.1f} mm, planned {:.2f} s{}\n", id, mode,
          rs.path_length_mm(), rs.duration_s(),
          recording != 0 ? fmt::format(", recording contour {}", recording) : std::string());
    }
    return kExitOk;
  }
  const v1::ContourInfo info = contour_info(c, id);
  if (!json) {
    std::cerr << fmt::format("replaying contour {} '{}' ({}): path {:.1f} mm, planned {:.2f} s\n",
                             id, info.name(), mode, rs.path_length_mm(), rs.duration_s());
  }
  const ReplayOutcome out = wait_for_replay(c, find_band(c, info));
  // A contact replay's whole duration (start to the end of its retreat, as a trace's is
  // counted) and its points are the recording's, once the store has finished it.
  double duration_s = out.duration_s;
  std::uint32_t recorded = 0;
  bool rec_closed = false;
  if (recording != 0) {
    const auto until = std::chrono::steady_clock::now() + 5s;
    for (;;) {
      const v1::ContourInfo ri = contour_info(c, recording);
      if (!ri.in_progress() || std::chrono::steady_clock::now() > until) {
        if (ri.duration_s() > 0.0) duration_s = ri.duration_s();
        recorded = ri.point_count();
        rec_closed = ri.closed();
        break;
      }
      std::this_thread::sleep_for(50ms);
    }
  }
  const bool completed = out.completed && (recording == 0 || rec_closed);
  if (json) {
    ordered_json j;
    j["id"] = id;
    j["name"] = info.name();
    j["mode"] = mode;
    j["location_id"] = location != 0 ? ordered_json(location) : ordered_json(nullptr);
    j["contour_id"] = recording_json();
    j["closed"] = info.closed();
    j["complete"] = completed;
    j["points"] = recording != 0 ? recorded : info.point_count();
    j["perimeter_mm"] = rs.path_length_mm();
    j["duration_s"] = duration_s;
    j["fault"] = fault_json(out.fault, out.fault_message);
    j["kind"] = "replay";
    j["speed_scale"] = speed;
    j["offset_mm"] = offset;
    j["progress"] = out.progress;
    j["planned_duration_s"] = rs.duration_s();
    j["trace_duration_s"] = info.duration_s();
    print_json(j);
  } else {
    std::cout << fmt::format(
        "replay of contour {} ({}): {}, {:.0f}% of {:.1f} mm in {:.2f} s (trace took {:.2f} "
        "s){}{}\n",
        id, mode, completed ? "completed" : "NOT completed", 100.0 * out.progress,
        rs.path_length_mm(), duration_s, info.duration_s(),
        recording != 0 ? fmt::format("; recorded contour {} ({} points)", recording, recorded)
                       : std::string(),
        out.fault == v1::FAULT_NONE
            ? std::string()
            : " — fault " + cc::fault_name(out.fault) + ": " + out.fault_message);
  }
  if (completed) return kExitOk;
  return out.fault != v1::FAULT_NONE ? kExitFault : kExitNotClosed;
}

std::uint64_t parse_positive_id(const std::string& t, const std::string& what) {
  if (t.empty() || t.find_first_not_of("0123456789") != std::string::npos || t.size() > 19 ||
      std::stoull(t) == 0) {
    throw UsageError(what + " must be a positive integer, got '" + t + "'");
  }
  return std::stoull(t);
}

// Reads only: no lease.
int cmd_compare(const Ctx& ctx, const std::vector<std::string>& args) {
  const Parsed p =
      parse_args("compare", args, {"--json"}, {"--location", "--tolerance", "--svg"}, 2);
  if (p.positionals.size() < 2) throw UsageError("compare: needs REF_ID OTHER_ID");
  v1::Request req;
  auto* m = req.mutable_compare_contours();
  m->set_reference_id(parse_positive_id(p.positionals[0], "compare: REF_ID"));
  m->set_other_id(parse_positive_id(p.positionals[1], "compare: OTHER_ID"));
  if (const auto v = p.value("--location"))
    m->set_location_id(parse_positive_id(*v, "compare --location"));
  if (const auto v = p.value("--tolerance")) {
    const double tol = parse_number(*v, "compare --tolerance");
    if (!(tol > 0.0))
      throw UsageError("compare --tolerance: must be positive (mm), got '" + *v + "'");
    m->set_tolerance_mm(tol);
  }
  cc::Client c(cc::parse_address(ctx.address), ctx.tls);
  login(c, ctx);
  const v1::Comparison cmp = call(c, std::move(req)).comparison();
  if (const auto svg = p.value("--svg")) {
    const cc::ExportContour other = cc::fetch_contour(c, cmp.other_id());
    std::ofstream out(*svg, std::ios::binary | std::ios::trunc);
    if (!out) throw std::runtime_error("cannot write " + *svg + ": " + std::strerror(errno));
    cc::write_comparison_svg(out, cmp, other.points);
    out.close();
    if (!out) throw std::runtime_error("writing " + *svg + " failed");
    std::cerr << fmt::format("wrote the comparison to {}\n", *svg);
  }
  if (p.has("--json")) {
    print_json(cc::comparison_json(cmp));
    return kExitOk;
  }
  std::cout << fmt::format(
      "contour {} against reference {} (aligned by {}: {:.3f}, {:.3f} mm, {:.3f} deg)\n"
      "RMS {:.3f} mm, out {:.3f} mm, in {:.3f} mm; {} feature{} beyond {:g} mm\n",
      cmp.other_id(), cmp.reference_id(), cmp.method(), cmp.alignment().x_mm(),
      cmp.alignment().y_mm(), cmp.alignment().theta_deg(), cmp.rms_mm(), cmp.max_out_mm(),
      cmp.max_in_mm(), cmp.features_size(), cmp.features_size() == 1 ? "" : "s",
      cmp.tolerance_mm());
  for (const auto& f : cmp.features()) {
    std::cout << fmt::format(
        "  {:<3} {:.3f} mm over {:.2f} mm at ({:.2f}, {:.2f}) mm, s {:.1f} mm\n",
        f.kind() == v1::Feature::KIND_IN ? "in" : "out", f.height_mm(), f.length_mm(), f.x_mm(),
        f.y_mm(), f.s_mm());
  }
  return kExitOk;
}

// The simulated table's part (no lease: these do not command the arm).
// ---------------------------------------------------------------------------------------------
// Calibration

// The stable object of `calibrate --json` and `calibration show --json` (docs/calibration.md):
// the issue's keys first, then the verdict. Lists are per joint, base first.
ordered_json calibration_json(const v1::Calibration& k) {
  const auto list = [](const auto& field) {
    ordered_json a = ordered_json::array();
    for (const auto& v : field) a.push_back(v);
    return a;
  };
  ordered_json origin = ordered_json::array();
  for (const auto& e : k.origin_error_mm()) origin.push_back({e.x_mm(), e.y_mm(), e.z_mm()});
  const auto& t = k.tool_offset_error_mm();
  return ordered_json{{"id", k.id()},
                      {"nominal_stiffness_n_m_per_rad", list(k.nominal_stiffness_n_m_per_rad())},
                      {"stiffness_n_m_per_rad", list(k.stiffness_n_m_per_rad())},
                      {"stiffness_sigma", list(k.stiffness_sigma())},
                      {"zero_offset_deg", list(k.zero_offset_deg())},
                      {"origin_error_mm", std::move(origin)},
                      {"tool_offset_error_mm", {t.x_mm(), t.y_mm(), t.z_mm()}},
                      {"condition_number", k.condition_number()},
                      {"residual_before_mm", k.residual_before_mm()},
                      {"residual_after_mm", k.residual_after_mm()},
                      {"unidentifiable", list(k.unidentifiable())},
                      {"duration_s", k.duration_s()},
                      {"dead_band_deg", list(k.dead_band_deg())},
                      {"dead_band_sigma_deg", list(k.dead_band_sigma_deg())},
                      {"ok", k.ok()},
                      {"active", k.active()},
                      {"message", k.message()}};
}

std::string calibration_state(const v1::Calibration& k) {
  if (!k.done()) return "running";
  return k.ok() ? (k.active() ? "active" : "ok") : "refused";
}

void print_calibration(const v1::Calibration& k) {
  std::cout << fmt::format(
      "calibration {} ({}): {}\n  artefact {}, {} backend, created {}\n  {} touches, {} "
      "readings, {:.1f} s\n",
      k.id(), calibration_state(k), k.message(), k.artefact(), k.backend(),
      cc::format_utc(
          std::chrono::system_clock::time_point(std::chrono::milliseconds(k.created_unix_ms()))),
      k.touches(), k.readings(), k.duration_s());
  if (!k.done()) return;
  std::cout << fmt::format(
      "  residual RMS {:.4f} mm nominal, {:.4f} mm calibrated; condition number {:.3g}\n",
      k.residual_before_mm(), k.residual_after_mm(), k.condition_number());
  const int n = std::max(
      {k.stiffness_n_m_per_rad_size(), k.zero_offset_deg_size(), k.origin_error_mm_size()});
  if (n > 0)
    std::cout << fmt::format("  {:<6} {:>12} {:>18} {:>12} {:>26}\n", "joint", "nominal N*m/rad",
                             "identified (1 sigma)", "zero deg", "origin error mm");
  for (int j = 0; j < n; ++j) {
    const auto at = [j](const auto& field) { return j < field.size() ? field[j] : 0.0; };
    std::string origin = "-";
    if (j < k.origin_error_mm_size()) {
      const auto& e = k.origin_error_mm(j);
      origin = fmt::format("{:.4f}, {:.4f}, {:.4f}", e.x_mm(), e.y_mm(), e.z_mm());
    }
    std::cout << fmt::format("  {:<6} {:>12.1f} {:>10.1f} ({:>6.1f}) {:>12.4f} {:>26}\n", j + 1,
                             at(k.nominal_stiffness_n_m_per_rad()), at(k.stiffness_n_m_per_rad()),
                             at(k.stiffness_sigma()), at(k.zero_offset_deg()), origin);
  }
  const auto& t = k.tool_offset_error_mm();
  std::cout << fmt::format(
      "  probe stiffness {:.0f} N/m (nominal {:.0f}, 1 sigma {:.0f}); tool offset error {:.4f}, "
      "{:.4f}, {:.4f} mm; tip radius error {:.4f} mm\n",
      k.probe_stiffness_n_per_m(), k.nominal_probe_stiffness_n_per_m(), k.probe_stiffness_sigma(),
      t.x_mm(), t.y_mm(), t.z_mm(), k.tip_radius_error_mm());
  if (k.dead_band_deg_size() > 0) {
    std::string bands;
    for (int j = 0; j < k.dead_band_deg_size(); ++j)
      bands += fmt::format("{}{:.4f} ({:.4f})", j == 0 ? "" : ", ", k.dead_band_deg(j),
                           j < k.dead_band_sigma_deg_size() ? k.dead_band_sigma_deg(j) : 0.0);
    std::cout << "  dead band deg (1 sigma), base first: " << bands << "\n";
  }
  if (k.force_drift_n_size() == 2)
    std::cout << fmt::format("  force drift {:.3f}, {:.3f} N\n", k.force_drift_n(0),
                             k.force_drift_n(1));
  for (int i = 0; i < k.compliance_sum_size() && i < k.compliance_sum_names_size(); ++i)
    std::cout << fmt::format("  determined only as a sum: {} = {:.4g} m/N\n",
                             k.compliance_sum_names(i), k.compliance_sum(i));
  if (k.unidentifiable_size() > 0) {
    std::string names;
    for (const auto& u : k.unidentifiable()) names += (names.empty() ? "" : ", ") + u;
    std::cout << "  unidentifiable (kept nominal): " << names << "\n";
  }
  for (const auto& w : k.warnings()) std::cout << "  warning: " << w << "\n";
}

v1::Calibration get_calibration(cc::Client& c, std::uint64_t id) {
  v1::Request r;
  r.mutable_get_calibration()->set_id(id);
  return call(c, std::move(r)).calibration();
}

std::string read_text_file(const std::string& path, const std::string& what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(what + ": cannot read " + path + ": " + std::strerror(errno));
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) throw std::runtime_error(what + ": reading " + path + " failed");
  return text;
}

std::uint64_t parse_calibration_id(const Parsed& p, const std::string& command) {
  if (p.positionals.empty()) throw UsageError(command + ": missing calibration ID");
  const std::string& t = p.positionals[0];
  if (t.empty() || t.find_first_not_of("0123456789") != std::string::npos || t.size() > 19 ||
      std::stoull(t) == 0)
    throw UsageError(command + ": calibration ID must be a positive integer, got '" + t + "'");
  return std::stoull(t);
}

int cmd_calibrate(const Ctx& ctx, const std::vector<std::string>& args) {
  const Parsed p =
      parse_args("calibrate", args, {"--wait", "--json"}, {"--artefact", "--only", "--param"}, 0);
  const auto path = p.value("--artefact");
  if (!path)
    throw UsageError(
        "calibrate: --artefact FILE is required (the artefact's part file, e.g. "
        "sim/parts/calibration-plate.json)");
  v1::Request req;
  auto& m = *req.mutable_calibrate();
  if (const auto only = p.value("--only")) {
    if (*only == "compliance")
      m.set_only(v1::Calibrate::ONLY_COMPLIANCE);
    else if (*only == "kinematics")
      m.set_only(v1::Calibrate::ONLY_KINEMATICS);
    else
      throw UsageError("calibrate: --only takes compliance or kinematics, got '" + *only + "'");
  }
  if (p.has("--param")) {
    for (const auto& kv : p.options.at("--param")) {
      const auto eq = kv.find('=');
      if (eq == std::string::npos || eq == 0)
        throw UsageError("calibrate: --param needs KEY=VALUE, got '" + kv + "'");
      (*m.mutable_params())[kv.substr(0, eq)] =
          parse_number(kv.substr(eq + 1), "calibrate --param " + kv.substr(0, eq));
    }
  }
  // Read here and sent as text: the daemon may run on another machine.
  m.set_artefact_json(read_text_file(*path, "calibrate --artefact"));
  m.set_artefact_name(std::filesystem::path(*path).filename().string());
  const bool wait = p.has("--wait"), json = p.has("--json");
  cc::Client c(cc::parse_address(ctx.address), ctx.tls);
  login(c, ctx);
  acquire_control(c);
  const v1::Response resp = call(c, std::move(req));
  if (!wait) release_control(c);
  const std::uint64_t id = resp.calibrate_started().calibration_id();
  if (!wait) {
    if (json)
      print_json(ordered_json{{"id", id}});
    else
      std::cout << fmt::format("calibrating on {}: calibration {}\n", *path, id);
    return kExitOk;
  }
  v1::Calibration k;
  std::uint32_t shown = 0;
  for (;;) {
    k = get_calibration(c, id);
    if (!json && k.touches() != shown) {
      shown = k.touches();
      std::cerr << fmt::format("calibration {}: {} touch(es)\n", id, shown);
    }
    if (k.done()) break;
    std::this_thread::sleep_for(200ms);
  }
  if (json)
    print_json(calibration_json(k));
  else
    print_calibration(k);
  return k.ok() ? kExitOk : kExitNotCalibrated;
}

int cmd_calibration(const Ctx& ctx, const std::vector<std::string>& args) {
  if (args.empty() ||
      (args[0] != "list" && args[0] != "show" && args[0] != "use" && args[0] != "clear"))
    throw UsageError("calibration: needs list, show ID, use ID or clear" +
                     (args.empty() ? std::string() : ", got '" + args[0] + "'"));
  const std::string sub = "calibration " + args[0];
  const std::vector<std::string> rest(args.begin() + 1, args.end());
  const bool takes_id = args[0] == "show" || args[0] == "use";
  const Parsed p = parse_args(sub, rest, {"--json"}, {}, takes_id ? 1 : 0);
  const bool json = p.has("--json");
  const std::uint64_t id = takes_id ? parse_calibration_id(p, sub) : 0;
  cc::Client c(cc::parse_address(ctx.address), ctx.tls);
  login(c, ctx);
  if (args[0] == "show") {
    const v1::Calibration k = get_calibration(c, id);
    if (json)
      print_json(calibration_json(k));
    else
      print_calibration(k);
    return kExitOk;
  }
  if (args[0] == "list") {
    std::vector<v1::Calibration> all;
    std::uint32_t total = 0;
    std::uint64_t active = 0;
    for (;;) {
      v1::Request r;
      r.mutable_list_calibrations()->set_offset(static_cast<std::uint32_t>(all.size()));
      r.mutable_list_calibrations()->set_limit(1000);
      const v1::Response resp = call(c, std::move(r));
      total = resp.calibrations().total();
      active = resp.calibrations().active_id();
      for (const auto& k : resp.calibrations().calibrations()) all.push_back(k);
      if (resp.calibrations().calibrations_size() == 0 || all.size() >= total) break;
    }
    if (json) {
      ordered_json arr = ordered_json::array();
      for (const auto& k : all) {
        ordered_json j = calibration_json(k);
        j["created"] = cc::format_utc(
            std::chrono::system_clock::time_point(std::chrono::milliseconds(k.created_unix_ms())));
        j["artefact"] = k.artefact();
        j["backend"] = k.backend();
        j["done"] = k.done();
        arr.push_back(std::move(j));
      }
      print_json(ordered_json{{"active_id", active}, {"calibrations", std::move(arr)}});
      return kExitOk;
    }
    std::cout << fmt::format("in use: {}\n", active == 0 ? std::string("the nominal model")
                                                         : fmt::format("calibration {}", active));
    if (all.empty()) {
      std::cout << "no calibrations stored\n";
      return kExitOk;
    }
    std::cout << fmt::format("{:>6}  {:<20}  {:<28}  {:<9}  {:<8}  {:>14}  {}\n", "ID", "CREATED",
                             "ARTEFACT", "BACKEND", "STATE", "RESIDUAL", "MESSAGE");
    for (const auto& k : all)
      std::cout << fmt::format("{:>6}  {:<20}  {:<28}  {:<9}  {:<8}  {:>11.4f} mm  {}\n", k.id(),
                               cc::format_utc(std::chrono::system_clock::time_point(
                                   std::chrono::milliseconds(k.created_unix_ms()))),
                               k.artefact(), k.backend(), calibration_state(k),
                               k.residual_after_mm(), k.message());
    if (total > all.size()) std::cout << fmt::format("({} of {} shown)\n", all.size(), total);
    return kExitOk;
  }
  v1::Request req;
  if (args[0] == "use")
    req.mutable_use_calibration()->set_id(id);
  else
    req.mutable_clear_calibration();
  acquire_control(c);
  const v1::Response resp = call(c, std::move(req));
  release_control(c);
  if (args[0] == "use") {
    if (json)
      print_json(calibration_json(resp.calibration()));
    else
      std::cout << fmt::format("calibration {} is the model in use\n", resp.calibration().id());
  } else if (json) {
    print_json(ordered_json{{"active_id", 0}, {"message", resp.ack().message()}});
  } else {
    std::cout << resp.ack().message() << "\n";
  }
  return kExitOk;
}

int cmd_sim(const Ctx& ctx, const std::vector<std::string>& args) {
  if (args.empty() || (args[0] != "place" && args[0] != "move" && args[0] != "remove"))
    throw UsageError("sim: needs place PART.json, move DX,DY,DTHETA or remove" +
                     (args.empty() ? std::string() : ", got '" + args[0] + "'"));
  const std::string sub = "sim " + args[0];
  const std::vector<std::string> rest(args.begin() + 1, args.end());
  v1::Request req;
  bool json = false;
  if (args[0] == "place") {
    const Parsed p = parse_args(sub, rest, {"--json"}, {}, 1);
    if (p.positionals.empty()) throw UsageError(sub + ": missing PART.json");
    const std::string& path = p.positionals[0];
    json = p.has("--json");
    // Read here and sent as text: the daemon may run on another machine.
    std::ifstream in(path, std::ios::binary);
    if (!in)
      throw std::runtime_error("sim place: cannot read " + path + ": " + std::strerror(errno));
    std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    if (in.bad()) throw std::runtime_error("sim place: reading " + path + " failed");
    req.mutable_sim_place_part()->set_part_json(std::move(text));
    req.mutable_sim_place_part()->set_source(path);
  } else if (args[0] == "move") {
    const Parsed p = parse_args(sub, rest, {}, {}, 1);
    if (p.positionals.empty()) throw UsageError(sub + ": missing DX,DY,DTHETA (mm, mm, degrees)");
    const std::string& t = p.positionals[0];
    const auto c1 = t.find(','), c2 = c1 == std::string::npos ? c1 : t.find(',', c1 + 1);
    if (c2 == std::string::npos || t.find(',', c2 + 1) != std::string::npos)
      throw UsageError(sub + ": needs DX,DY,DTHETA (mm, mm, degrees; e.g. 2,0,5), got '" + t + "'");
    auto* m = req.mutable_sim_move_part();
    m->set_dx_mm(parse_number(t.substr(0, c1), sub + " DX"));
    m->set_dy_mm(parse_number(t.substr(c1 + 1, c2 - c1 - 1), sub + " DY"));
    m->set_dtheta_deg(parse_number(t.substr(c2 + 1), sub + " DTHETA"));
  } else {
    (void)parse_args(sub, rest, {}, {}, 0);
    req.mutable_sim_remove_part();
  }
  cc::Client c(cc::parse_address(ctx.address), ctx.tls);
  login(c, ctx);
  const v1::Response resp = call(c, std::move(req));
  if (!resp.has_sim_part_placed()) {
    std::cout << (resp.ack().message().empty() ? sub + ": ok" : resp.ack().message()) << std::endl;
    return kExitOk;
  }
  const v1::SimPartPlaced& placed = resp.sim_part_placed();
  if (json) {
    print_json(ordered_json{{"name", placed.name()},
                            {"vertices", placed.vertex_count()},
                            {"height_mm", placed.height_mm()},
                            {"warnings", std::vector<std::string>(placed.warnings().begin(),
                                                                  placed.warnings().end())}});
  } else {
    std::cout << fmt::format("part '{}' placed: {} vertices, {:.1f} mm high\n", placed.name(),
                             placed.vertex_count(), placed.height_mm());
    for (const auto& w : placed.warnings()) std::cerr << "contourctl: warning: " << w << std::endl;
  }
  return kExitOk;
}

int run(const std::vector<std::string>& argv) {
  Ctx ctx;
  std::optional<std::string> connect;
  std::optional<std::string> ca_file;
  bool tls_asked = false;  // --tls, --ca-file or --cert-file on the command line
  std::size_t i = 0;
  for (; i < argv.size(); ++i) {
    const std::string& a = argv[i];
    if (a == "-h" || a == "--help" || a == "help") {
      std::cout << kUsage;
      return kExitOk;
    }
    if (a == "--version") {
      std::cout << "contourctl " << kVersion << "\n";
      return kExitOk;
    }
    if (a == "--connect" || a == "--token-file") {
      if (i + 1 >= argv.size()) throw UsageError(a + " needs a value");
      (a == "--connect" ? connect : ctx.token_file) = argv[++i];
      continue;
    }
    if (a == "--tls") {
      ctx.tls.enabled = true;
      tls_asked = true;
      continue;
    }
    if (const auto eq = a.find('='); a.rfind("--ca-file", 0) == 0 ||
                                     a.rfind("--cert-file", 0) == 0 ||
                                     a.rfind("--key-file", 0) == 0) {
      const std::string name = a.substr(0, eq);
      std::string value;
      if (eq != std::string::npos) {
        value = a.substr(eq + 1);
      } else {
        if (i + 1 >= argv.size()) throw UsageError(a + " needs a FILE");
        value = argv[++i];
      }
      if (name == "--ca-file")
        ca_file = value;
      else if (name == "--cert-file")
        ctx.tls.cert_file = value;
      else if (name == "--key-file")
        ctx.tls.key_file = value;
      else
        throw UsageError("unknown option '" + a + "'");
      if (::access(value.c_str(), R_OK) != 0)
        throw UsageError(name + " " + value + ": " + std::strerror(errno));
      if (name != "--key-file") tls_asked = true;
      continue;
    }
    if (a.rfind("--connect=", 0) == 0) {
      connect = a.substr(10);
      continue;
    }
    if (a.rfind("--token-file=", 0) == 0) {
      ctx.token_file = a.substr(13);
      continue;
    }
    if (!a.empty() && a[0] == '-') throw UsageError("unknown option '" + a + "'");
    break;
  }
  if (i >= argv.size()) throw UsageError("missing COMMAND");
  if (!ctx.token_file) {
    if (const char* env = std::getenv("CONTOURD_TOKEN_FILE"); env != nullptr && *env != '\0')
      ctx.token_file = env;
  }
  if (ctx.token_file && ::access(ctx.token_file->c_str(), R_OK) != 0) {
    throw UsageError("--token-file " + *ctx.token_file + ": " + std::strerror(errno));
  }
  ctx.address = connect ? *connect : cc::default_address();
  cc::Address address;
  try {
    address = cc::parse_address(ctx.address);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  if (ctx.tls.cert_file.empty() != ctx.tls.key_file.empty())
    throw UsageError("--cert-file and --key-file go together (a client certificate and its key)");
  const bool tcp = address.kind == cc::Address::Kind::kTcp;
  if (tls_asked && !tcp)
    throw UsageError("--tls, --ca-file and --cert-file are for tcp: addresses; " + ctx.address +
                     " is a Unix socket, which never uses TLS");
  if (!ca_file) {
    // The environment's CA file means TLS for a TCP address, and nothing for a Unix socket.
    if (const char* env = std::getenv("CONTOURD_CA_FILE"); env != nullptr && *env != '\0' && tcp) {
      ca_file = env;
      if (::access(env, R_OK) != 0)
        throw UsageError(std::string("CONTOURD_CA_FILE ") + env + ": " + std::strerror(errno));
    }
  }
  if (ca_file) ctx.tls.ca_file = *ca_file;
  ctx.tls.enabled = tcp && (tls_asked || ca_file.has_value());
  const std::string command = argv[i];
  const std::vector<std::string> args(argv.begin() + static_cast<std::ptrdiff_t>(i) + 1,
                                      argv.end());
  if (command == "status") return cmd_status(ctx, args);
  if (command == "watch") return cmd_watch(ctx, args);
  if (command == "trace") return cmd_trace(ctx, args);
  if (command == "abort" || command == "estop" || command == "reset" || command == "home") {
    return cmd_simple(ctx, command, args);
  }
  if (command == "list") return cmd_list(ctx, args);
  if (command == "show") return cmd_show(ctx, args);
  if (command == "export") return cmd_export(ctx, args);
  if (command == "delete") return cmd_delete(ctx, args);
  if (command == "replay") return cmd_replay(ctx, args);
  if (command == "compare") return cmd_compare(ctx, args);
  if (command == "locate") return cmd_locate(ctx, args);
  if (command == "calibrate") return cmd_calibrate(ctx, args);
  if (command == "calibration") return cmd_calibration(ctx, args);
  if (command == "sim") return cmd_sim(ctx, args);
  throw UsageError("unknown command '" + command + "'");
}

}  // namespace

int main(int argc, char** argv) {
  std::signal(SIGPIPE, SIG_IGN);
  std::ios::sync_with_stdio(true);
  const std::vector<std::string> args(argv + 1, argv + argc);
  try {
    return run(args);
  } catch (const UsageError& e) {
    std::cerr << "contourctl: " << e.what() << " (see contourctl --help)" << std::endl;
    return kExitUsage;
  } catch (const cc::ConnectError& e) {
    std::cerr << "contourctl: " << e.what() << std::endl;
    return kExitConnect;
  } catch (const cc::ApiError& e) {
    std::cerr << "contourctl: error " << e.what() << std::endl;
    return kExitError;
  } catch (const cc::ProtocolError& e) {
    std::cerr << "contourctl: " << e.what() << std::endl;
    return kExitConnectionLost;
  } catch (const std::exception& e) {
    std::cerr << "contourctl: " << e.what() << std::endl;
    return kExitError;
  }
}
