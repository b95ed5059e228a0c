// The fault table (docs/FAULTS.md) on the built contourd and its simulated cell: each case
// brings a fault on while the arm works and checks what the table promises. The arm ends
// backed off (risen clear of the part) and still; the fault's code and message are in the
// status and in the stored contour; every point recorded up to the fault is stored; the daemon
// keeps serving; once the cause is gone and the fault reset, a new trace closes. Faults of the
// cell itself (sensor, motors, force spikes) come through the simulator's fault hooks, which
// the test hook CONTOURD_DEBUG_SIM_FAULTS hands lines to; the part through the API's sim
// requests; a full disk through a small file system in a user namespace.
//
// Each case prints one "fault-table:" line with what it measured: detect_s, the tracker time
// from the cause to the fault (the hook logs the tracker's clock when it applies a line),
// safe_s, the tracker time from the fault until the arm rests, and the points kept. The
// tracker's clock is the simulator's in lock-step, so the figures do not depend on the load.
#include <fcntl.h>
#include <sys/stat.h>
#include <sys/types.h>

#include <atomic>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>
#include <ostream>
#include <string>

#include "contourd/daemon/sim_faults.hpp"
#include "harness.hpp"

using namespace contourd::test;

namespace {

const std::string kParts = CONTOURD_PARTS_DIR;

v1::Response start_trace(Client& c, const std::map<std::string, double>& params = {},
                         const std::string& name = "t") {
  v1::Request r;
  r.mutable_start_trace()->set_name(name);
  // 15 mm from square-60's left wall, heading for it: a short approach.
  r.mutable_start_trace()->set_start_x_mm(-45.0);
  r.mutable_start_trace()->set_start_y_mm(0.0);
  for (const auto& [k, v] : params) (*r.mutable_start_trace()->mutable_params())[k] = v;
  return c.call(r);
}
/// Slow along the part (1 mm/s: minutes of tracker time, seconds of wall time even as fast as
/// the simulator goes), so that a test descheduled on a loaded machine still finds it walking.
v1::Response start_slow_trace(Client& c, double speed_m_s = 0.001) {
  return start_trace(c, {{"tangential_speed_m_s", speed_m_s}}, "slow");
}
template <typename Body>
v1::Response simple(Client& c, Body body) {
  v1::Request r;
  body(r);
  return c.call(r);
}
v1::Response reset_fault(Client& c) {
  return simple(c, [](v1::Request& r) { r.mutable_reset_fault(); });
}
v1::Response estop(Client& c) {
  return simple(c, [](v1::Request& r) { r.mutable_estop(); });
}
v1::Response abort_motion(Client& c) {
  return simple(c, [](v1::Request& r) { r.mutable_abort(); });
}
v1::Response home(Client& c) {
  return simple(c, [](v1::Request& r) { r.mutable_home(); });
}
/// The default `speed_scale` is slow: seconds of wall time even as fast as the simulator goes.
v1::Response replay(Client& c, std::uint64_t id, double speed_scale = 0.02) {
  return simple(c, [id, speed_scale](v1::Request& r) {
    r.mutable_start_replay()->set_contour_id(id);
    r.mutable_start_replay()->set_speed_scale(speed_scale);
    r.mutable_start_replay()->set_normal_offset_mm(1.0);
  });
}
void subscribe_events(Client& c) {
  const auto r = simple(c, [](v1::Request& r) {
    r.mutable_subscribe()->set_rate_hz(0.1);
    r.mutable_subscribe()->set_events(true);
  });
  if (!r.has_subscribed()) throw std::runtime_error("subscribe: " + r.DebugString());
}

Clock::duration seconds(double s) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

std::vector<v1::ContourPoint> all_points(Client& c, std::uint64_t id) {
  std::vector<v1::ContourPoint> out;
  for (std::uint32_t offset = 0;;) {
    v1::Request r;
    r.mutable_get_contour()->set_id(id);
    r.mutable_get_contour()->set_offset(offset);
    r.mutable_get_contour()->set_limit(2000);
    const auto resp = c.call(r);
    if (!resp.has_contour()) throw std::runtime_error(resp.DebugString());
    for (const auto& p : resp.contour().points()) out.push_back(p);
    offset += static_cast<std::uint32_t>(resp.contour().points_size());
    if (!resp.contour().more()) return out;
  }
}

/// Waits until the contour is no longer recorded and the tracker rests (idle or fault).
v1::ContourInfo wait_trace_end(Client& c, std::uint64_t id, double timeout_s = 120.0) {
  const auto deadline = Clock::now() + seconds(timeout_s);
  for (;;) {
    const auto info = contour_info(c, id);
    const auto s = c.status();
    if (!info.in_progress() &&
        (s.activity() == v1::ACTIVITY_IDLE || s.activity() == v1::ACTIVITY_FAULT))
      return info;
    if (Clock::now() > deadline)
      throw std::runtime_error("trace did not end in time: " + s.DebugString());
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
}

/// Tracing along the part with at least `points` recorded: the status then.
v1::Status wait_tracing(Client& c, std::uint32_t points = 40) {
  bool ok = false;
  const auto s = wait_status(
      c,
      [&](const v1::Status& s) {
        return s.phase() == v1::PHASE_TRACE && s.point_count() >= points;
      },
      120.0, &ok);
  if (!ok) throw std::runtime_error("not tracing: " + s.DebugString());
  return s;
}

bool wait_log(Daemon& d, const std::string& text, double timeout_s = 60.0) {
  const auto deadline = Clock::now() + seconds(timeout_s);
  while (Clock::now() < deadline) {
    if (d.log_text().find(text) != std::string::npos) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  return false;
}

/// A traced and closed contour is the baseline of every recovery.
std::uint64_t trace_closed(Client& c, const std::string& what) {
  const auto started = start_trace(c, {}, "after " + what);
  if (!started.has_trace_started()) {
    ADD_FAILURE() << what << ": the new trace was refused: " << started.DebugString();
    return 0;
  }
  const auto id = started.trace_started().contour_id();
  const auto info = wait_trace_end(c, id);
  EXPECT_TRUE(info.complete() && info.closed() && info.fault() == v1::FAULT_NONE)
      << what << ": the new trace did not close: " << info.DebugString();
  return id;
}

/// The daemon with the simulator's fault hooks on a FIFO of its directory.
class FaultTable : public DaemonTest {
 protected:
  void start(Daemon::Options o = {}, const std::string& tag = "ft") {
    const auto dir = make_temp_dir(tag);
    fifo_ = (dir / "faults").string();
    if (::mkfifo(fifo_.c_str(), 0600) != 0) throw std::runtime_error("mkfifo " + fifo_);
    o.env.emplace_back("CONTOURD_DEBUG_SIM_FAULTS", fifo_);
    options_ = o;
    daemon_ = std::make_unique<Daemon>(dir, o);
    connect();
  }
  /// The daemon again on the same directory (store, socket, FIFO).
  void restart() {
    const auto dir = daemon_->dir();
    c_.reset();
    counts_.clear();
    daemon_ = std::make_unique<Daemon>(dir, options_);
    connect();
  }
  void connect() {
    ASSERT_TRUE(wait_log(*daemon_, "simulator faults are read from")) << daemon_->log_text();
    c_ = std::make_unique<Client>(daemon_->socket_path());
    ASSERT_TRUE(c_->acquire().has_control());
    subscribe_events(*c_);
    v1::Request r;
    r.mutable_get_config();
    const auto cfg = c_->call(r);
    ASSERT_TRUE(cfg.has_config());
    safe_height_mm_ = cfg.config().default_params().at("safe_height_m") * 1e3;
  }

  /// Writes one line to the hook and returns the tracker time at which it was applied.
  double inject(const std::string& line) {
    // Non-blocking: a daemon that is gone is an error here, not a hang.
    const int fd = ::open(fifo_.c_str(), O_WRONLY | O_NONBLOCK | O_CLOEXEC);
    if (fd < 0) throw std::runtime_error("open " + fifo_);
    const std::string text = line + "\n";
    const bool written = ::write(fd, text.data(), text.size()) == static_cast<ssize_t>(text.size());
    ::close(fd);
    if (!written) throw std::runtime_error("write " + fifo_);
    const std::string mark = "sim fault '" + line + "' applied at tracker time ";
    const auto deadline = Clock::now() + seconds(30.0);
    while (Clock::now() < deadline) {
      const auto log = daemon_->log_text();
      std::size_t n = 0;
      std::size_t at = std::string::npos;
      for (auto p = log.find(mark); p != std::string::npos; p = log.find(mark, p + 1)) {
        ++n;
        at = p;
      }
      if (n > before_count(line)) {
        counts_[line] = n;
        return std::stod(log.substr(at + mark.size()));
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
    throw std::runtime_error("the hook did not apply '" + line + "'");
  }

  /// The first fault event since the last call (pushes received so far and to come).
  v1::Event fault_event(double timeout_s = 60.0) {
    const auto deadline = Clock::now() + seconds(timeout_s);
    for (;;) {
      auto& q = c_->pushes();
      while (!q.empty()) {
        auto m = std::move(q.front());
        q.pop_front();
        if (m.has_event() && m.event().fault() != v1::FAULT_NONE) return m.event();
      }
      if (Clock::now() > deadline) throw std::runtime_error("no fault event");
      auto m = c_->recv(0.05);
      if (m) q.push_back(std::move(*m));
    }
  }
  void drop_pushes() {
    while (c_->recv(0.0)) {
    }
    c_->pushes().clear();
  }

  /// The arm rests: the tracker idle or in fault and the joints unchanged over 0.05 s of
  /// tracker time; then they stay so for 0.2 s more. Returns the status at rest; rest_time_s_
  /// is the tracker time it was first seen resting.
  v1::Status expect_still(const std::string& what) {
    const auto deadline = Clock::now() + seconds(120.0);
    const auto resting = [](const v1::Status& s) {
      return s.activity() == v1::ACTIVITY_IDLE || s.activity() == v1::ACTIVITY_FAULT;
    };
    const auto same_q = [](const v1::Status& a, const v1::Status& b, double tol) {
      if (a.joint_q_rad_size() != b.joint_q_rad_size()) return false;
      for (int j = 0; j < a.joint_q_rad_size(); ++j)
        if (std::fabs(a.joint_q_rad(j) - b.joint_q_rad(j)) > tol) return false;
      return true;
    };
    v1::Status s1;
    for (;;) {
      s1 = c_->status();
      const auto s = wait_status(
          *c_,
          [&](const v1::Status& x) { return x.tracker_time_s() >= s1.tracker_time_s() + 0.05; },
          60.0);
      if (resting(s1) && resting(s) && same_q(s1, s, 1e-7)) break;
      if (Clock::now() > deadline) {
        ADD_FAILURE() << what << ": the arm did not come to rest: " << s.DebugString();
        return s;
      }
    }
    rest_time_s_ = s1.tracker_time_s();
    const auto s2 = wait_status(
        *c_, [&](const v1::Status& s) { return s.tracker_time_s() >= s1.tracker_time_s() + 0.25; },
        60.0);
    EXPECT_TRUE(same_q(s1, s2, 1e-6)) << what << ": the arm moved at rest:\n"
                                      << s1.DebugString() << "\n"
                                      << s2.DebugString();
    return s2;
  }

  /// Still, risen to the safe height (clear of the part) and, when the sensor still reads, no
  /// contact force.
  v1::Status expect_backed_off_and_still(const std::string& what, bool sensor_reads = true) {
    const auto s = expect_still(what);
    EXPECT_GT(s.tip_z_mm(), safe_height_mm_ - 1.0)
        << what << ": the tip did not rise clear: " << s.DebugString();
    if (sensor_reads) {
      EXPECT_LT(std::hypot(s.force_x_n(), s.force_y_n()), 1.0) << what;
    }
    return s;
  }

  /// The fault in the status and in the stored contour, every recorded point stored (at least
  /// `seen_before` of them, numbered without a gap), and another client served.
  v1::ContourInfo expect_recorded(const std::string& what, std::uint64_t id, v1::Fault fault,
                                  const std::string& message_part, std::uint32_t seen_before) {
    const auto s = c_->status();
    EXPECT_EQ(s.fault(), fault) << what << ": " << s.DebugString();
    EXPECT_NE(s.fault_message().find(message_part), std::string::npos)
        << what << ": status fault message: " << s.fault_message();
    const auto info = wait_trace_end(*c_, id);
    EXPECT_EQ(info.fault(), fault) << what << ": " << info.DebugString();
    EXPECT_NE(info.fault_message().find(message_part), std::string::npos)
        << what << ": stored fault message: " << info.fault_message();
    EXPECT_FALSE(info.complete());
    const auto pts = all_points(*c_, id);
    EXPECT_EQ(pts.size(), info.point_count()) << what;
    EXPECT_GE(pts.size(), seen_before) << what;
    for (std::size_t i = 0; i < pts.size(); ++i)
      if (pts[i].seq() != i) {
        ADD_FAILURE() << what << ": point " << i << " has seq " << pts[i].seq();
        break;
      }
    // Every point the tracker recorded for it (the status counts them) is in the store.
    EXPECT_EQ(s.contour_id(), id);
    if (s.contour_id() == id) {
      EXPECT_EQ(s.point_count(), info.point_count()) << what;
    }
    expect_serving(what);
    return info;
  }

  void expect_serving(const std::string& what) {
    Client other(daemon_->socket_path());
    const auto s = other.status();
    EXPECT_NE(s.activity(), v1::ACTIVITY_UNSPECIFIED) << what;
    v1::Request r;
    r.mutable_list_contours();
    EXPECT_TRUE(other.call(r).has_contours()) << what;
  }

  /// Reset and a new trace that closes; the tracker time from the reset to the new trace's
  /// first point is returned.
  double recover(const std::string& what) {
    const auto before = c_->status();
    if (before.fault() != v1::FAULT_NONE || before.needs_reset() ||
        before.activity() == v1::ACTIVITY_FAULT) {
      const auto r = reset_fault(*c_);
      EXPECT_TRUE(r.has_ack()) << what << ": " << r.DebugString();
    }
    const auto started = start_trace(*c_, {}, "after " + what);
    if (!started.has_trace_started()) {
      ADD_FAILURE() << what << ": the new trace was refused: " << started.DebugString();
      return NAN;
    }
    const auto id = started.trace_started().contour_id();
    const auto first = wait_status(
        *c_, [&](const v1::Status& s) { return s.contour_id() == id && s.point_count() > 0; },
        120.0);
    const auto info = wait_trace_end(*c_, id);
    EXPECT_TRUE(info.complete() && info.closed() && info.fault() == v1::FAULT_NONE)
        << what << ": the new trace did not close: " << info.DebugString();
    return first.tracker_time_s() - before.tracker_time_s();
  }

  std::size_t before_count(const std::string& line) const {
    const auto it = counts_.find(line);
    return it == counts_.end() ? 0 : it->second;
  }

  std::unique_ptr<Client> c_;
  Daemon::Options options_;
  std::string fifo_;
  double safe_height_mm_ = 0.0;
  double rest_time_s_ = 0.0;
  std::map<std::string, std::size_t> counts_;
};

/// `bound`: the cause came through a request, so detect_s runs from the status read before it
/// (an upper bound: at full speed the simulator runs on while the request is under way).
void print_row(const std::string& fault, double detect_s, double safe_s, std::size_t kept,
               double recover_s, const std::string& code, const std::string& message,
               bool bound = false) {
  char recover[64] = "the next case follows";
  if (!std::isnan(recover_s)) std::snprintf(recover, sizeof recover, "%.2f s", recover_s);
  std::printf(
      "fault-table: %s | detect_s %s%.3f | safe_s %.3f | points kept %zu | reset to tracing "
      "again %s | %s: %s\n",
      fault.c_str(), bound ? "<= " : "", detect_s, safe_s, kept, recover, code.c_str(),
      message.c_str());
  std::fflush(stdout);
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Faults of the cell, mid-trace.

namespace {

/// A fault of the cell brought on mid-trace through the hook (`cause`), taken away (`clear`).
struct HookCase {
  const char* name;
  const char* cause;
  const char* clear;
  v1::Fault fault;
  const char* message_part;
  bool sensor_reads;  ///< the force sensor still reads while the cause is on
  bool backs_off;     ///< false: the arm cannot be commanded, it holds where it is
  /// The cause goes as soon as the fault is seen (a stall the back-off relieves), not once
  /// the arm rests.
  bool clear_at_fault = false;
  /// contourd --sim-speed: a cause cleared at the fault must come within the fault's own
  /// timeouts of tracker time (a stalled retreat times out after move_timeout_s, 2 s), which
  /// pacing at 4x real time leaves half a second of wall time for.
  const char* sim_speed = "max";
  /// Non-null: the status's message at rest (how the safe stop ended) says this.
  const char* end_message = nullptr;
  /// The fault comes within this much tracker time of the cause (the hook's tracker time is
  /// read after it applied the line, so the bound holds however the threads are scheduled).
  double detect_max_s = std::numeric_limits<double>::infinity();
};
// Test names and failures show the case by its name.
void PrintTo(const HookCase& k, std::ostream* os) { *os << k.name; }

}  // namespace

class FaultTableHook : public FaultTable, public ::testing::WithParamInterface<HookCase> {
 protected:
  void run(const HookCase& k) {
    Daemon::Options o;
    o.sim_speed = k.sim_speed;
    start(o);
    const bool paced = std::string(k.sim_speed) != "max";
    const auto started = start_slow_trace(*c_, paced ? 0.01 : 0.001);
    ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
    const auto id = started.trace_started().contour_id();
    const auto before = wait_tracing(*c_);
    drop_pushes();
    const double t0 = inject(k.cause);
    const auto ev = fault_event();
    EXPECT_EQ(ev.fault(), k.fault) << ev.DebugString();
    EXPECT_LT(ev.tracker_time_s() - t0, k.detect_max_s) << k.name << ": " << ev.DebugString();
    if (k.clear_at_fault) inject(k.clear);
    const auto rest =
        k.backs_off ? expect_backed_off_and_still(k.name, k.sensor_reads) : expect_still(k.name);
    if (k.end_message != nullptr) {
      EXPECT_NE(rest.message().find(k.end_message), std::string::npos)
          << k.name << ": how the safe stop ended: " << rest.message();
      std::printf("fault-table: %s | at rest: %s | |F| %.2f N | tip z %.1f mm\n", k.name,
                  rest.message().c_str(), std::hypot(rest.force_x_n(), rest.force_y_n()),
                  rest.tip_z_mm());
    }
    const auto info = expect_recorded(k.name, id, k.fault, k.message_part, before.point_count());
    if (!k.clear_at_fault) inject(k.clear);
    const double rec = recover(k.name);
    print_row(k.name, ev.tracker_time_s() - t0, rest_time_s_ - ev.tracker_time_s(),
              info.point_count(), rec, v1::Fault_Name(info.fault()), info.fault_message());
  }
};

TEST_P(FaultTableHook, MidTraceEndsSafeKeepsThePointsAndRecovers) { run(GetParam()); }

INSTANTIATE_TEST_SUITE_P(
    Cell, FaultTableHook,
    ::testing::Values(HookCase{"force sensor silent", "force-dropout on", "force-dropout off",
                               v1::FAULT_SENSOR_STALE, "stale", false, true},
                      // The sensor's device in fault is stale at once, not after
                      // sensor_stale_s (50 ms) of walking on its last reading.
                      HookCase{"force link lost (garbage, CRC errors)", "force-link-lost on",
                               "force-link-lost off", v1::FAULT_SENSOR_STALE,
                               "the force sensor's device is in fault", false, true, false, "max",
                               nullptr, 0.010},
                      HookCase{"arm link lost", "arm-link-lost on", "arm-link-lost off",
                               v1::FAULT_ARM, "arm driver reports a fault", true, false},
                      HookCase{"motor stall (base joint)", "joint-jam 0 on", "joint-jam 0 off",
                               v1::FAULT_JAM, "stalled", true, true, true, "4"}),
    [](const ::testing::TestParamInfo<HookCase>& i) {
      std::string n;
      for (const char* p = i.param.cause; *p != '\0'; ++p)
        if (std::isalnum(static_cast<unsigned char>(*p))) n += *p;
      return n;
    });

// Readings that keep coming but repeat one value (a frozen converter behind a link that repeats
// its last frame): in contact, with the arm moving, the reading must change; unchanged for
// sensor_frozen_s over sensor_frozen_travel_m of travel it is a stale sensor. The status keeps
// showing the frozen value, so the force is not asserted at rest.
TEST_F(FaultTableHook, FrozenForceReadingsAreDetected) {
  run(HookCase{"force readings frozen", "force-freeze on", "force-freeze off",
               v1::FAULT_SENSOR_STALE, "have not changed", false, true});
}

// A motor that stays stalled through the safe stop: the jam stays the fault (its code and
// message), the stalled drive is held where it stopped, the other joints back off along the
// force what they can and rise to the safe height, clear of the part, so no force is left.
TEST_F(FaultTableHook, AMotorThatStaysStalledKeepsItsJamAndBacksOff) {
  run(HookCase{"motor stays stalled (base joint)", "joint-jam 0 on", "joint-jam 0 off",
               v1::FAULT_JAM, "stalled", true, true, false, "max", "held where it stalled"});
}

namespace {

/// The force on the part of a probe pushed towards the table centre by `f_n` from where the
/// status puts the tip: backing off along the force on the probe goes outwards.
std::string spike_towards_centre(const v1::Status& s, double f_n, double duration_s) {
  const double r = std::hypot(s.tip_x_mm(), s.tip_y_mm());
  const double ux = r > 1.0 ? s.tip_x_mm() / r : 1.0;
  const double uy = r > 1.0 ? s.tip_y_mm() / r : 0.0;
  char line[128];
  std::snprintf(line, sizeof line, "force-spike %.3f %.3f 0 %.3f", -ux * f_n, -uy * f_n,
                duration_s);
  return line;
}

constexpr double kSpikeN = 40.0;  // above the default [safety] f_safety_n (25 N)
constexpr double kSpikeS = 0.15;

}  // namespace

// A force above the safety force in each phase: the phase named in the message, the arm backed
// off along the force and risen, the fault reset, and the next phase's case on the same daemon.
TEST_F(FaultTable, ForceSpikeAboveTheSafetyForceInEachPhase) {
  // Four times real time: a homing move lasts long enough in wall time for the spike to be
  // sent while it runs.
  Daemon::Options o;
  o.sim_speed = "4";
  start(o);
  const auto base_id = trace_closed(*c_, "start");
  ASSERT_NE(base_id, 0U);

  {  // trace
    const std::string what = "force spike in trace";
    const auto started = start_slow_trace(*c_, 0.01);  // 4x real time: slow enough
    ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
    const auto id = started.trace_started().contour_id();
    const auto before = wait_tracing(*c_);
    drop_pushes();
    const double t0 = inject(spike_towards_centre(c_->status(), kSpikeN, kSpikeS));
    const auto ev = fault_event();
    (void)expect_backed_off_and_still(what);
    const auto info =
        expect_recorded(what, id, v1::FAULT_SAFETY_FORCE, "during trace", before.point_count());
    print_row(what, ev.tracker_time_s() - t0, rest_time_s_ - ev.tracker_time_s(),
              info.point_count(), NAN, v1::Fault_Name(info.fault()), info.fault_message());
    ASSERT_TRUE(reset_fault(*c_).has_ack());
  }
  {  // retreat: an aborted trace backs off and rises
    const std::string what = "force spike in retreat";
    const auto started = start_slow_trace(*c_, 0.01);  // 4x real time: slow enough
    ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
    const auto id = started.trace_started().contour_id();
    const auto before = wait_tracing(*c_);
    drop_pushes();
    ASSERT_TRUE(abort_motion(*c_).has_ack());
    const double t0 = inject(spike_towards_centre(c_->status(), kSpikeN, kSpikeS));
    const auto ev = fault_event();
    (void)expect_backed_off_and_still(what);
    const auto info =
        expect_recorded(what, id, v1::FAULT_SAFETY_FORCE, "during retreat", before.point_count());
    print_row(what, ev.tracker_time_s() - t0, rest_time_s_ - ev.tracker_time_s(),
              info.point_count(), NAN, v1::Fault_Name(info.fault()), info.fault_message());
    ASSERT_TRUE(reset_fault(*c_).has_ack());
  }
  {  // replay of the closed contour (path mode: nothing recorded)
    const std::string what = "force spike in replay";
    const auto r = replay(*c_, base_id, 0.3);
    ASSERT_TRUE(r.has_replay_started()) << r.DebugString();
    bool ok = false;
    (void)wait_status(
        *c_,
        [](const v1::Status& s) {
          return s.phase() == v1::PHASE_REPLAY && s.replay_progress() > 0.05;
        },
        120.0, &ok);
    ASSERT_TRUE(ok) << "the replay never got under way";
    drop_pushes();
    const double t0 = inject(spike_towards_centre(c_->status(), kSpikeN, kSpikeS));
    const auto ev = fault_event();
    const auto s = expect_backed_off_and_still(what);
    EXPECT_EQ(s.fault(), v1::FAULT_SAFETY_FORCE) << s.DebugString();
    EXPECT_NE(s.fault_message().find("during replay"), std::string::npos) << s.fault_message();
    expect_serving(what);
    print_row(what, ev.tracker_time_s() - t0, rest_time_s_ - ev.tracker_time_s(), 0, NAN,
              v1::Fault_Name(s.fault()), s.fault_message());
    ASSERT_TRUE(reset_fault(*c_).has_ack());
  }
  {  // homing from where the replay's fault left the arm
    const std::string what = "force spike in homing";
    // Should the move end before the spike comes (a descheduled test), the spike meets the
    // arm idle: a check of its own, then the arm is taken away from home and homed again.
    for (int attempt = 1; attempt <= 3; ++attempt) {
      const auto h = home(*c_);
      ASSERT_TRUE(h.has_ack()) << h.DebugString();
      drop_pushes();
      const double t0 = inject(spike_towards_centre(c_->status(), kSpikeN, kSpikeS));
      const auto ev = fault_event();
      const auto s = expect_backed_off_and_still(what);
      EXPECT_EQ(s.fault(), v1::FAULT_SAFETY_FORCE) << s.DebugString();
      const bool in_homing = s.fault_message().find("during homing") != std::string::npos;
      if (!in_homing && attempt < 3) {
        EXPECT_NE(s.fault_message().find("during idle"), std::string::npos) << s.fault_message();
        ASSERT_TRUE(reset_fault(*c_).has_ack());
        const auto away = start_slow_trace(*c_, 0.01);  // 4x real time: slow enough
        ASSERT_TRUE(away.has_trace_started()) << away.DebugString();
        (void)wait_tracing(*c_, 1);
        ASSERT_TRUE(abort_motion(*c_).has_ack());
        (void)wait_trace_end(*c_, away.trace_started().contour_id());
        continue;
      }
      EXPECT_TRUE(in_homing) << s.fault_message();
      expect_serving(what);
      const double rec = recover(what);
      print_row(what, ev.tracker_time_s() - t0, rest_time_s_ - ev.tracker_time_s(), 0, rec,
                v1::Fault_Name(s.fault()), s.fault_message());
      break;
    }
  }
}

// ---------------------------------------------------------------------------------------------
// The part, by hand (the API's sim requests).

TEST_F(FaultTable, PartRemovedOrMovedMidTrace) {
  start();
  Client hands(daemon_->socket_path());
  const std::string square = read_file(kParts + "/square-60.json");
  struct Move {
    const char* what;
    double dx_mm, dy_mm;  // 0, 0: removed
    v1::Fault fault;
    const char* message_part;
  };
  // Knocked 1.5 mm into the probe: the contact spring's force is far above the safety force.
  // Shifted 5 mm away, more than the stop radius: the probe follows the wall, and the trace
  // comes back to a displaced outline (closure missed). A shift of no more than the stop
  // radius (3 mm) is not caught (tracker/src/TRACKER.md, "Part moved").
  const Move moves[] = {
      {"part removed", 0.0, 0.0, v1::FAULT_LOST_CONTACT, "lost contact"},
      {"part knocked (1.5, 1.5) mm into the probe", 1.5, 1.5, v1::FAULT_SAFETY_FORCE,
       "safety force"},
      {"part shifted 5 mm away from the probe", 5.0, 0.0, v1::FAULT_PART_MOVED, ""},
  };
  for (const Move& m : moves) {
    const std::string what = m.what;
    const bool removed = m.dx_mm == 0.0 && m.dy_mm == 0.0;
    const auto started = start_slow_trace(*c_);
    ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
    const auto id = started.trace_started().contour_id();
    const auto before = wait_tracing(*c_);
    drop_pushes();
    // The request sets the simulator's hook; the fault begins no earlier than this status.
    const double t0 = c_->status().tracker_time_s();
    const auto r = simple(hands, [&](v1::Request& q) {
      if (removed) {
        q.mutable_sim_remove_part();
      } else {
        q.mutable_sim_move_part()->set_dx_mm(m.dx_mm);
        q.mutable_sim_move_part()->set_dy_mm(m.dy_mm);
      }
    });
    ASSERT_TRUE(r.has_ack()) << r.DebugString();
    const auto ev = fault_event(120.0);
    (void)expect_backed_off_and_still(what);
    const auto info = expect_recorded(what, id, m.fault, m.message_part, before.point_count());
    EXPECT_FALSE(info.fault_message().empty());
    // The operator puts the part back where it stood.
    const auto back = simple(hands, [&](v1::Request& q) {
      if (removed) {
        q.mutable_sim_place_part()->set_part_json(square);
        q.mutable_sim_place_part()->set_source("square-60.json");
      } else {
        q.mutable_sim_move_part()->set_dx_mm(-m.dx_mm);
        q.mutable_sim_move_part()->set_dy_mm(-m.dy_mm);
      }
    });
    ASSERT_TRUE(back.has_ack() || back.has_sim_part_placed()) << back.DebugString();
    const double rec = recover(what);
    print_row(what, ev.tracker_time_s() - t0, rest_time_s_ - ev.tracker_time_s(),
              info.point_count(), rec, v1::Fault_Name(info.fault()), info.fault_message(), true);
  }
}

// ---------------------------------------------------------------------------------------------
// E-stop: the arm holds where it is at once (it does not back off: an e-stop stops motion).

TEST_F(FaultTable, EStopDuringTraceAndReplayHoldsAtOnce) {
  start();
  const auto base_id = trace_closed(*c_, "start");
  ASSERT_NE(base_id, 0U);
  Client panel(daemon_->socket_path());  // any client may stop the arm, lease or not
  {
    const std::string what = "e-stop in trace";
    const auto started = start_slow_trace(*c_);
    ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
    const auto id = started.trace_started().contour_id();
    const auto before = wait_tracing(*c_);
    drop_pushes();
    const double t0 = c_->status().tracker_time_s();
    ASSERT_TRUE(estop(panel).has_ack());
    const auto ev = fault_event();
    (void)expect_still(what);
    const auto info = expect_recorded(what, id, v1::FAULT_ESTOP, "was trace", before.point_count());
    const double rec = recover(what);
    print_row(what, ev.tracker_time_s() - t0, rest_time_s_ - ev.tracker_time_s(),
              info.point_count(), rec, v1::Fault_Name(info.fault()), info.fault_message(), true);
  }
  {
    const std::string what = "e-stop in replay";
    const auto r = replay(*c_, base_id);
    ASSERT_TRUE(r.has_replay_started()) << r.DebugString();
    // At once: a replay of minutes of tracker time lasts under a second of wall time here.
    drop_pushes();
    const double t0 = c_->status().tracker_time_s();
    ASSERT_TRUE(estop(panel).has_ack());
    const auto ev = fault_event();
    const auto s = expect_still(what);
    EXPECT_EQ(s.fault(), v1::FAULT_ESTOP) << s.DebugString();
    EXPECT_NE(s.fault_message().find("was replay"), std::string::npos) << s.fault_message();
    expect_serving(what);
    const double rec = recover(what);
    print_row(what, ev.tracker_time_s() - t0, rest_time_s_ - ev.tracker_time_s(), 0, rec,
              v1::Fault_Name(s.fault()), s.fault_message(), true);
  }
}

// ---------------------------------------------------------------------------------------------
// The clients.

TEST_F(FaultTable, LeaseHolderVanishesMidTrace) {
  Daemon::Options o;
  o.extra_args = {"--lease-grace-s", "0.5"};
  start(o);
  const std::string what = "lease holder vanished";
  c_->call([] {
    v1::Request r;
    r.mutable_release_control();
    return r;
  }());
  std::uint64_t id = 0;
  v1::Status before;
  {
    Client holder(daemon_->socket_path());
    ASSERT_TRUE(holder.acquire().has_control());
    const auto started = start_slow_trace(holder);
    ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
    id = started.trace_started().contour_id();
    before = wait_tracing(holder);
    drop_pushes();
  }  // gone mid-trace
  const double t0 = c_->status().tracker_time_s();
  const auto ev = fault_event();
  (void)expect_backed_off_and_still(what);
  const auto info =
      expect_recorded(what, id, v1::FAULT_LEASE_LOST, "did not come back", before.point_count());
  ASSERT_TRUE(c_->acquire().has_control());
  const double rec = recover(what);
  print_row(what, ev.tracker_time_s() - t0, rest_time_s_ - ev.tracker_time_s(), info.point_count(),
            rec, v1::Fault_Name(info.fault()), info.fault_message(), true);
}

TEST_F(FaultTable, TwoHundredIdleConnectionsMidTraceAndANewClientsEStop) {
  start();
  const std::string what = "200 idle connections, then an e-stop";
  const auto started = start_slow_trace(*c_);
  ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
  const auto id = started.trace_started().contour_id();
  const auto before = wait_tracing(*c_);
  std::vector<std::unique_ptr<Client>> idle;
  for (int i = 0; i < 200; ++i) idle.push_back(std::make_unique<Client>(daemon_->socket_path()));
  EXPECT_EQ(c_->status().activity(), v1::ACTIVITY_TRACING) << "the crowd disturbed the trace";
  Client late(daemon_->socket_path());
  drop_pushes();
  const double t0 = c_->status().tracker_time_s();
  const auto r = estop(late);
  ASSERT_TRUE(r.has_ack()) << r.DebugString();
  const auto ev = fault_event();
  (void)expect_still(what);
  idle.clear();
  const auto info = expect_recorded(what, id, v1::FAULT_ESTOP, "was trace", before.point_count());
  const double rec = recover(what);
  print_row(what, ev.tracker_time_s() - t0, rest_time_s_ - ev.tracker_time_s(), info.point_count(),
            rec, v1::Fault_Name(info.fault()), info.fault_message(), true);
}

TEST_F(FaultTable, RequestFloodMidTraceDoesNotDisturbIt) {
  start();
  const std::string what = "request flood";
  const auto started = start_trace(*c_, {}, "under a flood");
  ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
  const auto id = started.trace_started().contour_id();
  // A client that pipelines GetStatus without reading, and one that reads as fast as it can.
  Client flooder(daemon_->socket_path()), reader(daemon_->socket_path());
  std::string burst;
  v1::Request q;
  q.mutable_get_status();
  for (int i = 0; i < 2000; ++i) {
    q.set_request_id(static_cast<std::uint64_t>(i + 1));
    burst += frame(q);
  }
  std::atomic<bool> stop{false};
  std::atomic<std::uint64_t> answered{0};
  std::thread flood([&] {
    const int fl = ::fcntl(flooder.fd(), F_GETFL);
    ::fcntl(flooder.fd(), F_SETFL, fl | O_NONBLOCK);
    while (!stop) {
      if (::send(flooder.fd(), burst.data(), burst.size(), MSG_NOSIGNAL) < 0 && errno != EAGAIN)
        break;
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
  });
  std::thread read_flood([&] {
    try {
      while (!stop) {
        reader.status();
        ++answered;
      }
    } catch (const std::exception&) {
    }
  });
  const auto info = wait_trace_end(*c_, id);
  stop = true;
  flood.join();
  read_flood.join();
  EXPECT_TRUE(info.complete() && info.closed() && info.fault() == v1::FAULT_NONE)
      << "the flood disturbed the trace: " << info.DebugString();
  const auto pts = all_points(*c_, id);
  EXPECT_EQ(pts.size(), info.point_count());
  expect_serving(what);
  std::printf(
      "fault-table: %s | no fault: trace closed, %u points | %lu statuses answered to the "
      "reading client meanwhile\n",
      what.c_str(), info.point_count(), static_cast<unsigned long>(answered.load()));
}

// ---------------------------------------------------------------------------------------------
// The daemon's own end.

TEST_F(FaultTable, KillNineMidTraceLosesAtMostTheLastBatch) {
  // Twice real time: the store commits a batch every 50 ms of wall time, so at this pace the
  // points not committed at the kill span at most about 0.1 s of tracker time.
  Daemon::Options o;
  o.sim_speed = "2";
  start(o);
  const std::string what = "kill -9 and restart";
  const auto started = start_slow_trace(*c_, 0.01);
  ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
  const auto id = started.trace_started().contour_id();
  bool ok = false;
  const auto before = wait_status(
      *c_,
      [](const v1::Status& s) { return s.phase() == v1::PHASE_TRACE && s.points_stored() >= 40; },
      120.0, &ok);
  ASSERT_TRUE(ok) << before.DebugString();
  const auto kill_at = Clock::now();
  ASSERT_EQ(daemon_->stop(SIGKILL), 128 + SIGKILL);
  restart();
  const double restart_s = std::chrono::duration<double>(Clock::now() - kill_at).count();
  const auto s = expect_still(what);
  EXPECT_TRUE(s.needs_reset()) << s.DebugString();
  EXPECT_NE(s.message().find("did not stop cleanly"), std::string::npos) << s.message();
  const auto info = contour_info(*c_, id);
  EXPECT_FALSE(info.in_progress());
  EXPECT_FALSE(info.complete());
  EXPECT_EQ(info.fault(), v1::FAULT_CRASH) << info.DebugString();
  const auto pts = all_points(*c_, id);
  ASSERT_EQ(pts.size(), info.point_count());
  ASSERT_FALSE(pts.empty());
  for (std::size_t i = 0; i < pts.size(); ++i) ASSERT_EQ(pts[i].seq(), i);
  EXPECT_GE(pts.size(), before.points_stored());
  // What was recorded before the last status and is not in the store: at most the last batch
  // (0.05 s of wall time, 0.1 s of tracker time at this pace). The margin on top is a hang
  // guard for a loaded machine, whose store thread may commit late.
  const double lost_s = before.trace_time_s() - pts.back().t_s();
  EXPECT_LT(lost_s, 0.1 + 0.25) << "points lost beyond the last batch";
  expect_serving(what);
  const auto refused = start_trace(*c_);
  ASSERT_TRUE(refused.has_error()) << refused.DebugString();
  EXPECT_EQ(refused.error().code(), v1::Error::NEEDS_RESET);
  const double rec = recover(what);
  std::printf(
      "fault-table: %s | the run marker found at start | restart %.2f s wall | points kept %zu, "
      "lost before the kill %.3f s of trace time (<= 0 : none) | reset to tracing again %.2f s | "
      "%s: %s\n",
      what.c_str(), restart_s, pts.size(), lost_s, rec, v1::Fault_Name(info.fault()).c_str(),
      info.fault_message().c_str());
}

TEST_F(FaultTable, SigtermMidTraceRetreatsFlushesAndRestartsClean) {
  start();
  const std::string what = "SIGTERM mid-trace";
  const auto started = start_slow_trace(*c_);
  ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
  const auto id = started.trace_started().contour_id();
  const auto before = wait_tracing(*c_);
  const auto term_at = Clock::now();
  EXPECT_EQ(daemon_->stop(SIGTERM, 60.0), 0);
  const double stop_s = std::chrono::duration<double>(Clock::now() - term_at).count();
  const auto log = daemon_->log_text();
  EXPECT_NE(log.find("stopping the running trace safely"), std::string::npos) << log;
  EXPECT_NE(log.find("safe stop done"), std::string::npos) << log;
  restart();
  const auto s = expect_still(what);
  EXPECT_FALSE(s.needs_reset()) << "a clean stop needs no reset: " << s.DebugString();
  const auto info = contour_info(*c_, id);
  EXPECT_FALSE(info.in_progress());
  EXPECT_FALSE(info.complete());
  EXPECT_EQ(info.fault(), v1::FAULT_SHUTDOWN) << info.DebugString();
  EXPECT_FALSE(info.fault_message().empty());
  const auto pts = all_points(*c_, id);
  ASSERT_EQ(pts.size(), info.point_count());
  EXPECT_GE(pts.size(), before.point_count());
  for (std::size_t i = 0; i < pts.size(); ++i) ASSERT_EQ(pts[i].seq(), i);
  expect_serving(what);
  const double rec = recover(what);
  std::printf(
      "fault-table: %s | retreated and exited 0 in %.2f s wall | points kept %zu | reset to "
      "tracing again %.2f s | %s: %s\n",
      what.c_str(), stop_s, pts.size(), rec, v1::Fault_Name(info.fault()).c_str(),
      info.fault_message().c_str());
}

// ---------------------------------------------------------------------------------------------
// The store's disk: a small tmpfs of its own, mounted in a user namespace (no privilege
// needed), that the test fills and empties through /proc/PID/root.

namespace {

bool namespaces_work() { return std::system("unshare -rm true >/dev/null 2>&1") == 0; }

/// contourd --sim on a store in a tmpfs of `size_kb` its own mount namespace holds.
class NamespacedDaemon {
 public:
  NamespacedDaemon(const fs::path& dir, int size_kb, const std::vector<std::string>& extra,
                   const std::string& fifo)
      : dir_(dir), db_dir_(dir / "db") {
    fs::create_directories(db_dir_);
    const char* bin = std::getenv("CONTOURD_TEST_BIN");
    std::vector<std::string> args = {"/usr/bin/unshare",
                                     "-rm",
                                     "/bin/sh",
                                     "-c",
                                     "mount -t tmpfs -o size=" + std::to_string(size_kb) +
                                         "k tmpfs \"$1\" && shift && exec \"$@\"",
                                     "sh",
                                     db_dir_.string(),
                                     bin != nullptr && *bin != '\0' ? bin : CONTOURD_BIN,
                                     "--sim",
                                     "--sim-speed",
                                     "max",
                                     "--listen",
                                     "unix:" + socket_path(),
                                     "--db",
                                     (db_dir_ / "contours.db").string()};
    for (const auto& a : extra) args.push_back(a);
    pid_ = spawn(args, dir / "contourd.log", dir / "contourd.log",
                 {"CONTOURD_DEBUG_SIM_FAULTS=" + fifo});
    const auto deadline = Clock::now() + seconds(30.0);
    while (Clock::now() < deadline) {
      const int fd = connect_unix(socket_path());
      if (fd >= 0) {
        ::close(fd);
        return;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    throw std::runtime_error("contourd in its namespace did not start: " + log_text());
  }
  ~NamespacedDaemon() {
    ::kill(pid_, SIGKILL);
    int st = 0;
    ::waitpid(pid_, &st, 0);
  }
  NamespacedDaemon(const NamespacedDaemon&) = delete;
  NamespacedDaemon& operator=(const NamespacedDaemon&) = delete;

  [[nodiscard]] std::string socket_path() const { return (dir_ / "api.sock").string(); }
  [[nodiscard]] std::string log_text() const { return read_file(dir_ / "contourd.log"); }
  /// A file in the store's directory as the daemon sees it.
  [[nodiscard]] fs::path in_store(const std::string& name) const {
    return fs::path("/proc/" + std::to_string(pid_) + "/root") / db_dir_.relative_path() / name;
  }
  /// Fills the store's file system to the last byte; returns the bytes written.
  std::size_t fill(const std::string& name) const {
    const int fd = ::open(in_store(name).c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
    if (fd < 0)
      throw std::runtime_error("open " + in_store(name).string() + ": " + std::strerror(errno));
    std::string chunk(4096, 'x');
    std::size_t total = 0;
    for (;;) {
      const ssize_t n = ::write(fd, chunk.data(), chunk.size());
      if (n <= 0) break;
      total += static_cast<std::size_t>(n);
    }
    ::close(fd);
    return total;
  }

 private:
  fs::path dir_;
  fs::path db_dir_;
  pid_t pid_ = -1;
};

}  // namespace

TEST_F(FaultTable, DiskFullMidTraceKeepsThePointsAndWritesThemOnceThereIsRoom) {
  if (!namespaces_work()) GTEST_SKIP() << "unshare -rm is not permitted here: no tmpfs of our own";
  const auto dir = make_temp_dir("full");
  fifo_ = (dir / "faults").string();
  ASSERT_EQ(::mkfifo(fifo_.c_str(), 0600), 0);
  const auto cfg = dir / "contourd.toml";
  std::ofstream(cfg) << "[store]\nmin_free_mb = 1\n";
  NamespacedDaemon d(dir, 8192, {"--config", cfg.string()}, fifo_);
  c_ = std::make_unique<Client>(d.socket_path());
  ASSERT_TRUE(c_->acquire().has_control());
  subscribe_events(*c_);
  {
    v1::Request r;
    r.mutable_get_config();
    safe_height_mm_ = c_->call(r).config().default_params().at("safe_height_m") * 1e3;
  }
  const std::string what = "disk full";
  const auto started = start_slow_trace(*c_);
  ASSERT_TRUE(started.has_trace_started()) << started.DebugString() << d.log_text();
  const auto id = started.trace_started().contour_id();
  bool ok = false;
  const auto before = wait_status(
      *c_,
      [](const v1::Status& s) { return s.phase() == v1::PHASE_TRACE && s.points_stored() >= 40; },
      120.0, &ok);
  ASSERT_TRUE(ok) << before.DebugString();
  const double t0 = c_->status().tracker_time_s();
  const std::size_t filled = d.fill("filler");
  // The store thread finds the disk full at its next batch; the trace retreats (an abort: the
  // tracker itself has no fault) and the status says FAULT_STORE while records wait in memory.
  const auto full = wait_status(
      *c_, [](const v1::Status& s) { return s.fault() == v1::FAULT_STORE; }, 60.0, &ok);
  ASSERT_TRUE(ok) << "the full disk never showed in the status: " << full.DebugString();
  const double seen_s = full.tracker_time_s();
  (void)expect_backed_off_and_still(what);
  auto s = c_->status();
  EXPECT_EQ(s.fault(), v1::FAULT_STORE) << s.DebugString();
  EXPECT_NE(s.fault_message().find("full"), std::string::npos) << s.fault_message();
  EXPECT_NE(s.store_error().find("full"), std::string::npos) << s.store_error();
  EXPECT_TRUE(contour_info(*c_, id).in_progress()) << "ended on a disk it cannot write";
  const std::uint32_t recorded = s.point_count();
  // Reads still work on a full disk.
  {
    Client other(d.socket_path());
    v1::Request r;
    r.mutable_list_contours();
    EXPECT_TRUE(other.call(r).has_contours());
  }
  // Room again: the held points and the end are written.
  const auto freed_at = c_->status().tracker_time_s();
  fs::remove(d.in_store("filler"));
  const auto info = wait_trace_end(*c_, id);
  const double written_s = c_->status().tracker_time_s() - freed_at;
  s = c_->status();
  EXPECT_EQ(s.store_error(), "") << "the store writes again";
  EXPECT_EQ(info.fault(), v1::FAULT_STORE) << info.DebugString();
  EXPECT_NE(info.fault_message().find("store"), std::string::npos) << info.fault_message();
  const auto pts = all_points(*c_, id);
  EXPECT_EQ(pts.size(), info.point_count());
  EXPECT_EQ(info.point_count(), recorded) << "every recorded point is stored";
  EXPECT_GE(info.point_count(), before.point_count());
  for (std::size_t i = 0; i < pts.size(); ++i) ASSERT_EQ(pts[i].seq(), i);
  // Below [store] min_free_mb a trace is refused up front with the figure.
  d.fill("filler");
  const auto refused = start_trace(*c_);
  ASSERT_TRUE(refused.has_error()) << refused.DebugString();
  EXPECT_EQ(refused.error().code(), v1::Error::RESOURCE_EXHAUSTED) << refused.DebugString();
  EXPECT_NE(refused.error().message().find("min_free_mb"), std::string::npos)
      << refused.error().message();
  fs::remove(d.in_store("filler"));
  const double rec = recover(what);
  std::printf(
      "fault-table: %s | detect_s <= %.3f | safe_s %.3f | points kept %zu (held in memory, written "
      "%.2f s of tracker time after room returned) | reset to tracing again %.2f s | %s: %s | "
      "filler %zu bytes\n",
      what.c_str(), seen_s - t0, rest_time_s_ - seen_s, pts.size(), written_s, rec,
      v1::Fault_Name(info.fault()).c_str(), info.fault_message().c_str(), filled);
}

TEST_F(FaultTable, ReadOnlyDatabaseIsRefusedAtStartNamingIt) {
  // A store that turns read-only under a running daemon cannot be arranged without privilege
  // (a remount fails while the database is open for writing); at start it can.
  if (!namespaces_work()) GTEST_SKIP() << "unshare -rm is not permitted here";
  const auto dir = make_temp_dir("ro");
  const auto db_dir = dir / "db";
  fs::create_directories(db_dir);
  const char* bin = std::getenv("CONTOURD_TEST_BIN");
  const std::vector<std::string> args = {"/usr/bin/unshare",
                                         "-rm",
                                         "/bin/sh",
                                         "-c",
                                         "mount -t tmpfs -o size=1024k tmpfs \"$1\" && mount -o "
                                         "remount,ro \"$1\" && shift && exec \"$@\"",
                                         "sh",
                                         db_dir.string(),
                                         bin != nullptr && *bin != '\0' ? bin : CONTOURD_BIN,
                                         "--sim",
                                         "--listen",
                                         "unix:" + (dir / "api.sock").string(),
                                         "--db",
                                         (db_dir / "contours.db").string()};
  const pid_t pid = spawn(args, dir / "contourd.log", dir / "contourd.log");
  int st = 0;
  ASSERT_EQ(::waitpid(pid, &st, 0), pid);
  const auto log = read_file(dir / "contourd.log");
  EXPECT_NE(exit_code_of(st), 0) << log;
  EXPECT_NE(log.find((db_dir / "contours.db").string()), std::string::npos) << log;
  std::printf("fault-table: database read-only at start | exit %d | %s", exit_code_of(st),
              log.substr(log.rfind('\n', log.size() - 2) + 1).c_str());
}

// ---------------------------------------------------------------------------------------------
// The hook's language.

TEST(SimFaultLines, ParseWithTheirValuesAndBadOnesNameTheFix) {
  using contourd::daemon::parse_sim_fault;
  using K = contourd::daemon::SimFault::Kind;
  std::string why;
  const auto jam = parse_sim_fault("joint-jam 2 on", why);
  ASSERT_TRUE(jam) << why;
  EXPECT_EQ(jam->kind, K::kJointJam);
  EXPECT_EQ(jam->joint, 2U);
  EXPECT_TRUE(jam->on);
  const auto spike = parse_sim_fault("force-spike 40 -1.5 0 0.25", why);
  ASSERT_TRUE(spike) << why;
  EXPECT_EQ(spike->kind, K::kForceSpike);
  EXPECT_DOUBLE_EQ(spike->f_n[0], 40.0);
  EXPECT_DOUBLE_EQ(spike->f_n[1], -1.5);
  EXPECT_DOUBLE_EQ(spike->duration_s, 0.25);
  const auto off = parse_sim_fault("force-dropout off", why);
  ASSERT_TRUE(off) << why;
  EXPECT_EQ(off->kind, K::kForceDropout);
  EXPECT_FALSE(off->on);
  EXPECT_TRUE(parse_sim_fault("clear", why));
  const std::pair<const char*, const char*> bad[] = {
      {"melt", "unknown sim fault 'melt'"},
      {"force-dropout maybe", "give on or off"},
      {"joint-jam -1 on", "joint index"},
      {"joint-jam 1.5 on", "joint index"},
      {"force-spike 1 2 3 0", "DURATION_S > 0"},
      {"force-spike 1 2 nan 0.1", "FX_N FY_N FZ_N"},
      {"", "empty"},
  };
  for (const auto& [line, reason] : bad) {
    why.clear();
    EXPECT_FALSE(parse_sim_fault(line, why)) << line;
    EXPECT_NE(why.find(reason), std::string::npos) << line << ": " << why;
  }
}
