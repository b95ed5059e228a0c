// The built contourd over its whole life: full traces of the sample parts, replay, kill -9 and
// restart, SIGTERM mid-trace, sd_notify readiness and watchdog, start-up errors, the unit file.
#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/un.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <string>
#include <tuple>
#include <utility>

#include "contourd/part/part.hpp"
#include "harness.hpp"

using namespace contourd::test;

namespace {

v1::Response start_trace(Client& c, const std::map<std::string, double>& params = {},
                         const std::string& name = "t") {
  v1::Request r;
  auto* st = r.mutable_start_trace();
  st->set_name(name);
  for (const auto& [k, v] : params) (*st->mutable_params())[k] = v;
  return c.call(r);
}

/// Waits until the contour is no longer being recorded and the tracker is idle (or in fault).
v1::ContourInfo wait_trace_end(Client& c, std::uint64_t id, double timeout_s) {
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                           std::chrono::duration<double>(timeout_s));
  for (;;) {
    const auto info = contour_info(c, id);
    const auto s = c.status();
    if (!info.in_progress() &&
        (s.activity() == v1::ACTIVITY_IDLE || s.activity() == v1::ACTIVITY_FAULT))
      return info;
    if (Clock::now() > deadline)
      throw std::runtime_error("trace did not end in time: " + s.DebugString());
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
}

std::vector<v1::ContourPoint> all_points(Client& c, std::uint64_t id) {
  std::vector<v1::ContourPoint> out;
  std::uint32_t offset = 0;
  for (;;) {
    v1::Request r;
    r.mutable_get_contour()->set_id(id);
    r.mutable_get_contour()->set_offset(offset);
    r.mutable_get_contour()->set_limit(400);
    const auto resp = c.call(r);
    if (!resp.has_contour()) throw std::runtime_error(resp.DebugString());
    for (const auto& p : resp.contour().points()) out.push_back(p);
    offset += static_cast<std::uint32_t>(resp.contour().points_size());
    if (!resp.contour().more()) return out;
  }
}

class DaemonLife : public DaemonTest {};

}  // namespace

class DaemonTrace : public DaemonLife, public ::testing::WithParamInterface<const char*> {};

TEST_P(DaemonTrace, TracesTheSamplePartAndStoresAClosedContour) {
  const std::string part_file = std::string(CONTOURD_PARTS_DIR) + "/" + GetParam() + ".json";
  const auto part = contourd::sim::load_part(part_file);
  Daemon::Options o;
  o.object = part_file;
  daemon_ = std::make_unique<Daemon>(make_temp_dir(GetParam()), o);
  Client c(daemon_->socket_path());
  ASSERT_TRUE(c.acquire().has_control());
  v1::Request sub;
  sub.mutable_subscribe()->set_rate_hz(20);
  sub.mutable_subscribe()->set_events(true);
  ASSERT_TRUE(c.call(sub).has_subscribed());
  const auto started = start_trace(c, {}, GetParam());
  ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
  const auto id = started.trace_started().contour_id();
  const auto info = wait_trace_end(c, id, 120.0);
  EXPECT_TRUE(info.closed()) << info.DebugString();
  EXPECT_TRUE(info.complete()) << info.DebugString();
  EXPECT_EQ(info.fault(), v1::FAULT_NONE) << info.DebugString();
  EXPECT_EQ(info.object(), part.name);
  EXPECT_EQ(info.name(), GetParam());
  EXPECT_GT(info.duration_s(), 0.0);

  const auto pts = all_points(c, id);
  ASSERT_EQ(pts.size(), info.point_count());
  ASSERT_GT(pts.size(), 20U);
  std::vector<contourd::sim::Vec2> xy;
  for (std::size_t i = 0; i < pts.size(); ++i) {
    EXPECT_EQ(pts[i].seq(), i);
    EXPECT_EQ(pts[i].q_rad_size(), 5);
    xy.push_back({pts[i].x_mm() * 1e-3, pts[i].y_mm() * 1e-3});
  }
  const auto score = contourd::sim::score_contour(part, xy);
  std::printf(
      "%s: %zu points, perimeter %.1f mm (true %.1f mm), rms %.3f mm, max %.3f mm, coverage %.3f\n",
      GetParam(), pts.size(), info.perimeter_mm(), contourd::sim::perimeter(part.outline_m) * 1e3,
      score.rms_m * 1e3, score.max_m * 1e3, score.coverage);
  EXPECT_LT(score.max_m, 0.003);
  EXPECT_GT(score.coverage, 0.8);
  EXPECT_NEAR(info.perimeter_mm(), contourd::sim::perimeter(part.outline_m) * 1e3,
              0.1 * contourd::sim::perimeter(part.outline_m) * 1e3);

  // Subscribers saw the phases go by, and get status updates. At full sim speed the whole trace
  // can pass between two of the 20 Hz updates on a busy machine, so an update that has not come
  // yet is waited for (the guard only bounds a daemon that never pushes).
  bool saw_trace_event = false, saw_update = false;
  for (const auto& m : c.pushes()) {
    if (m.has_event() && m.event().phase() == v1::PHASE_TRACE) saw_trace_event = true;
    if (m.has_status_update()) saw_update = true;
  }
  EXPECT_TRUE(saw_trace_event);
  for (int i = 0; i < 100 && !saw_update; ++i) {
    const auto m = c.recv(0.1 * timeout_scale());
    if (m && m->has_status_update()) saw_update = true;
  }
  EXPECT_TRUE(saw_update) << "no status update in 10 s after the trace";

  // It is listed, newest first.
  v1::Request list;
  list.mutable_list_contours();
  const auto l = c.call(list);
  ASSERT_TRUE(l.has_contours());
  ASSERT_EQ(l.contours().contours_size(), 1);
  EXPECT_EQ(l.contours().contours(0).id(), id);
  EXPECT_EQ(l.contours().total(), 1U);
}

INSTANTIATE_TEST_SUITE_P(SampleParts, DaemonTrace,
                         ::testing::Values("square-60", "l-bracket", "disc-40"),
                         [](const auto& info) {
                           std::string n = info.param;
                           for (auto& ch : n)
                             if (ch == '-') ch = '_';
                           return n;
                         });

TEST_F(DaemonLife, FindsAnOffCentrePartWhenNoStartPointIsGiven) {
  // A 40 x 25 mm plate far from the table centre and from the default start line (y = 0): a
  // StartTrace without a start point must search the table for it.
  const fs::path dir = make_temp_dir("search");
  const std::string part_file = (dir / "plate.json").string();
  {
    std::FILE* f = std::fopen(part_file.c_str(), "w");
    ASSERT_NE(f, nullptr);
    std::fputs(R"({"name": "plate", "units": "mm", "outline": [[0, 0], [40, 0], [40, 25], [0, 25]],
                   "height_mm": 20, "pose": {"x_mm": 70, "y_mm": 80, "theta_deg": 20}})",
               f);
    std::fclose(f);
  }
  const auto part = contourd::sim::load_part(part_file);
  Daemon::Options o;
  o.object = part_file;
  daemon_ = std::make_unique<Daemon>(dir, o);
  Client c(daemon_->socket_path());
  ASSERT_TRUE(c.acquire().has_control());
  const auto started = start_trace(c, {}, "plate");
  ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
  const auto info = wait_trace_end(c, started.trace_started().contour_id(), 120.0);
  EXPECT_TRUE(info.closed()) << info.DebugString();
  EXPECT_EQ(info.fault(), v1::FAULT_NONE) << info.DebugString();
  std::vector<contourd::sim::Vec2> xy;
  for (const auto& pt : all_points(c, started.trace_started().contour_id())) {
    xy.push_back({pt.x_mm() * 1e-3, pt.y_mm() * 1e-3});
  }
  const auto score = contourd::sim::score_contour(part, xy);
  EXPECT_LT(score.rms_m, 0.25e-3);
  EXPECT_LT(score.max_m, 1.0e-3);
  EXPECT_GT(score.coverage, 0.95);
}

TEST_F(DaemonLife, ReplaysAStoredContourThenDeletesIt) {
  daemon_ = std::make_unique<Daemon>(make_temp_dir("replay"));
  Client c(daemon_->socket_path());
  ASSERT_TRUE(c.acquire().has_control());
  const auto started = start_trace(c);
  ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
  const auto id = started.trace_started().contour_id();
  const auto info = wait_trace_end(c, id, 120.0);
  ASSERT_TRUE(info.closed()) << info.DebugString();
  v1::Request sub;
  sub.mutable_subscribe()->set_rate_hz(10);
  sub.mutable_subscribe()->set_events(true);
  ASSERT_TRUE(c.call(sub).has_subscribed());

  v1::Request r;
  r.mutable_start_replay()->set_contour_id(id);
  r.mutable_start_replay()->set_speed_scale(0.5);
  r.mutable_start_replay()->set_normal_offset_mm(1.0);
  const auto resp = c.call(r);
  ASSERT_TRUE(resp.has_replay_started()) << resp.DebugString();
  EXPECT_GT(resp.replay_started().duration_s(), 0.0);
  EXPECT_GT(resp.replay_started().path_length_mm(), 100.0);
  // At full speed the replay may be over before the first poll; the events say it ran.
  bool ok = false;
  const auto s = wait_status(
      c, [](const v1::Status& s) { return s.activity() == v1::ACTIVITY_IDLE; }, 120.0, &ok);
  ASSERT_TRUE(ok) << s.DebugString();
  bool saw_replay = false;
  for (const auto& m : c.pushes())
    if (m.has_event() && m.event().phase() == v1::PHASE_REPLAY) saw_replay = true;
  EXPECT_TRUE(saw_replay);
  EXPECT_EQ(s.activity(), v1::ACTIVITY_IDLE) << s.DebugString();
  EXPECT_EQ(s.fault(), v1::FAULT_NONE) << s.DebugString();

  // Busy rules: a second StartTrace while one runs is refused. The running trace walks at
  // 1 mm/s: minutes of simulated time, seconds of wall time even at full speed, so a test process
  // descheduled on a loaded machine still finds it running.
  const auto second = start_trace(c, {{"tangential_speed_m_s", 0.001}});
  ASSERT_TRUE(second.has_trace_started());
  const auto busy = start_trace(c);
  ASSERT_TRUE(busy.has_error());
  EXPECT_EQ(busy.error().code(), v1::Error::BUSY);
  v1::Request del;
  del.mutable_delete_contour()->set_id(second.trace_started().contour_id());
  const auto dresp = c.call(del);
  ASSERT_TRUE(dresp.has_error());
  EXPECT_EQ(dresp.error().code(), v1::Error::BUSY);
  v1::Request abort;
  abort.mutable_abort();
  EXPECT_TRUE(c.call(abort).has_ack());
  const auto aborted = wait_trace_end(c, second.trace_started().contour_id(), 60.0);
  EXPECT_FALSE(aborted.complete());

  del.mutable_delete_contour()->set_id(id);
  EXPECT_TRUE(c.call(del).has_ack());
  v1::Request get;
  get.mutable_get_contour()->set_id(id);
  EXPECT_EQ(c.call(get).error().code(), v1::Error::NOT_FOUND);
}

TEST_F(DaemonLife, KillNineMidTraceKeepsThePointsAndMarksTheContourIncomplete) {
  const auto dir = make_temp_dir("kill9");
  Daemon::Options o;
  o.sim_speed = "5";
  daemon_ = std::make_unique<Daemon>(dir, o);
  std::uint64_t id = 0;
  std::uint64_t stored_before = 0;
  std::uint32_t recorded_before = 0;
  {
    Client c(daemon_->socket_path());
    ASSERT_TRUE(c.acquire().has_control());
    // Slow along the part, so the trace is still walking when the signal comes.
    const auto started = start_trace(c, {{"tangential_speed_m_s", 0.02}});
    ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
    id = started.trace_started().contour_id();
    bool ok = false;
    const auto s = wait_status(
        c, [](const v1::Status& s) { return s.points_stored() >= 40; }, 60.0, &ok);
    ASSERT_TRUE(ok) << s.DebugString();
    stored_before = s.points_stored();
    recorded_before = s.point_count();
  }
  ASSERT_EQ(daemon_->stop(SIGKILL), 128 + SIGKILL);
  daemon_ = std::make_unique<Daemon>(dir, o);
  EXPECT_NE(daemon_->log_text().find("marked incomplete"), std::string::npos);
  Client c(daemon_->socket_path());
  const auto info = contour_info(c, id);
  EXPECT_FALSE(info.in_progress());
  EXPECT_FALSE(info.complete());
  EXPECT_FALSE(info.closed());
  EXPECT_EQ(info.fault(), v1::FAULT_CRASH);
  EXPECT_GE(info.point_count(), stored_before);
  const auto pts = all_points(c, id);
  ASSERT_EQ(pts.size(), info.point_count());
  for (std::size_t i = 0; i < pts.size(); ++i) ASSERT_EQ(pts[i].seq(), i);
  std::printf("kill -9: %u points recorded, %lu committed before the kill, %zu kept\n",
              recorded_before, static_cast<unsigned long>(stored_before), pts.size());
}

TEST_F(DaemonLife, SigtermMidTraceRetreatsFlushesAndExitsZero) {
  Daemon::Options o;
  o.sim_speed = "5";
  daemon_ = std::make_unique<Daemon>(make_temp_dir("term"), o);
  std::uint64_t id = 0;
  std::uint32_t recorded = 0;
  {
    Client c(daemon_->socket_path());
    ASSERT_TRUE(c.acquire().has_control());
    // Slow along the part, so the trace is still walking when the signal comes.
    const auto started = start_trace(c, {{"tangential_speed_m_s", 0.02}});
    ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
    id = started.trace_started().contour_id();
    bool ok = false;
    const auto s = wait_status(
        c, [](const v1::Status& s) { return s.point_count() >= 30; }, 60.0, &ok);
    ASSERT_TRUE(ok) << s.DebugString();
    recorded = s.point_count();
    EXPECT_EQ(daemon_->stop(SIGTERM, 60.0), 0);
  }
  const auto log = daemon_->log_text();
  EXPECT_NE(log.find("stopping the running trace safely"), std::string::npos) << log;
  EXPECT_NE(log.find("safe stop done"), std::string::npos) << log;
  // Restart on the same store: the contour was ended properly (not found "in progress").
  Daemon::Options o2;
  daemon_ = std::make_unique<Daemon>(daemon_->dir(), o2);
  EXPECT_EQ(daemon_->log_text().find("marked incomplete"), std::string::npos);
  Client c(daemon_->socket_path());
  const auto info = contour_info(c, id);
  EXPECT_FALSE(info.in_progress());
  EXPECT_FALSE(info.complete());
  EXPECT_EQ(info.fault(), v1::FAULT_SHUTDOWN) << info.DebugString();
  EXPECT_GE(info.point_count(), recorded);
}

// ---------------------------------------------------------------------------------------------

namespace {

class NotifySocket {
 public:
  explicit NotifySocket(const fs::path& path) : path_(path.string()) {
    fd_ = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    sockaddr_un sa{};
    sa.sun_family = AF_UNIX;
    std::strncpy(sa.sun_path, path_.c_str(), sizeof sa.sun_path - 1);
    if (::bind(fd_, reinterpret_cast<sockaddr*>(&sa), sizeof sa) != 0)
      throw std::runtime_error("bind notify socket");
  }
  ~NotifySocket() { ::close(fd_); }
  /// Next datagram, or empty on timeout.
  std::string recv(double timeout_s) {
    pollfd p{fd_, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(timeout_s * 1000)) <= 0) return {};
    char buf[4096];
    const ssize_t n = ::recv(fd_, buf, sizeof buf, 0);
    return n > 0 ? std::string(buf, static_cast<std::size_t>(n)) : std::string();
  }
  [[nodiscard]] const std::string& path() const { return path_; }

 private:
  std::string path_;
  int fd_ = -1;
};

}  // namespace

TEST_F(DaemonLife, NotifiesReadyPingsTheWatchdogOnlyWhileTheTrackerRunsAndSaysStopping) {
  const auto dir = make_temp_dir("notify");
  NotifySocket ns(dir / "notify.sock");
  Daemon::Options o;
  o.sim_speed = "1";
  o.env = {{"NOTIFY_SOCKET", ns.path()},
           {"WATCHDOG_USEC", "400000"},
           {"CONTOURD_DEBUG_STALL_TRACKER", "1.5:1.5"}};
  daemon_ = std::make_unique<Daemon>(dir, o);
  const auto t_start = Clock::now();
  std::vector<std::pair<double, std::string>> msgs;
  while (std::chrono::duration<double>(Clock::now() - t_start).count() < 5.0) {
    const auto m = ns.recv(0.5);
    if (!m.empty())
      msgs.emplace_back(std::chrono::duration<double>(Clock::now() - t_start).count(), m);
  }
  ASSERT_FALSE(msgs.empty());
  EXPECT_EQ(msgs.front().second.rfind("READY=1", 0), 0U) << msgs.front().second;
  std::vector<double> pings;
  for (const auto& [t, m] : msgs)
    if (m == "WATCHDOG=1") pings.push_back(t);
  ASSERT_GE(pings.size(), 10U);
  double longest_gap = 0.0, gap_start = 0.0;
  for (std::size_t i = 1; i < pings.size(); ++i)
    if (pings[i] - pings[i - 1] > longest_gap) {
      longest_gap = pings[i] - pings[i - 1];
      gap_start = pings[i - 1];
    }
  // Pings every 100 ms, except while the tracker thread was stalled (1.5 s from t = 1.5 s).
  EXPECT_GT(longest_gap, 1.0) << "the watchdog kept being pinged while the tracker was stalled";
  EXPECT_GT(gap_start, 1.0);
  EXPECT_GT(pings.back(), gap_start + longest_gap - 0.01) << "pings did not resume";
  EXPECT_NE(daemon_->log_text().find("tracker thread stalled"), std::string::npos);

  EXPECT_EQ(daemon_->stop(SIGTERM), 0);
  bool stopping = false;
  for (int i = 0; i < 20 && !stopping; ++i) {
    const auto m = ns.recv(0.2);
    if (m.rfind("STOPPING=1", 0) == 0) stopping = true;
  }
  EXPECT_TRUE(stopping);
}

TEST_F(DaemonLife, SighupReloadsTheLogLevel) {
  const auto dir = make_temp_dir("hup");
  const auto cfg = dir / "c.toml";
  std::ofstream(cfg) << "[daemon]\nlog_level = \"info\"\n";
  Daemon::Options o;
  o.extra_args = {"--config", cfg.string()};
  daemon_ = std::make_unique<Daemon>(dir, o);
  std::ofstream(cfg) << "[daemon]\nlog_level = \"debug\"\n";
  ::kill(daemon_->pid(), SIGHUP);
  bool reloaded = false;
  for (int i = 0; i < 100 && !reloaded; ++i) {
    reloaded = daemon_->log_text().find("SIGHUP: reloaded") != std::string::npos;
    if (!reloaded) std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_TRUE(reloaded);
  EXPECT_NE(daemon_->log_text().find("log level debug"), std::string::npos);
  std::ofstream(cfg) << "[daemon]\nlog_levl = \"debug\"\n";
  ::kill(daemon_->pid(), SIGHUP);
  bool kept = false;
  for (int i = 0; i < 100 && !kept; ++i) {
    kept = daemon_->log_text().find("keeping the running configuration") != std::string::npos;
    if (!kept) std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_TRUE(kept);
  EXPECT_TRUE(daemon_->running());
}

// ---------------------------------------------------------------------------------------------

TEST_F(DaemonLife, BadConfigFileExitsTwoNamingFileAndLine) {
  const auto dir = make_temp_dir("badcfg");
  const auto cfg = dir / "bad.toml";
  std::ofstream(cfg) << "[api]\nmax_clients = 4\nlisten_on = \"x\"\n";
  Daemon::Options o;
  o.wait_ready = false;
  o.extra_args = {"--config", cfg.string()};
  daemon_ = std::make_unique<Daemon>(dir, o);
  EXPECT_EQ(daemon_->wait_exit(10.0), 2);
  EXPECT_NE(daemon_->log_text().find("bad.toml:3:"), std::string::npos) << daemon_->log_text();
  EXPECT_NE(daemon_->log_text().find("unknown key 'api.listen_on'"), std::string::npos);
}

TEST_F(DaemonLife, NonLoopbackTcpIsRefusedAtStart) {
  const auto dir = make_temp_dir("tcp");
  Daemon::Options o;
  o.wait_ready = false;
  o.extra_args = {"--listen", "tcp:0.0.0.0:7450"};
  daemon_ = std::make_unique<Daemon>(dir, o);
  EXPECT_EQ(daemon_->wait_exit(10.0), 2);
  EXPECT_NE(daemon_->log_text().find("remote access needs the authenticated transport (TLS)"),
            std::string::npos)
      << daemon_->log_text();
}

TEST_F(DaemonLife, ReplacesAStaleSocketButNotALiveOne) {
  const auto dir = make_temp_dir("stale");
  {
    // A socket file nobody listens on, as a crashed run leaves behind.
    const int fd = ::socket(AF_UNIX, SOCK_STREAM, 0);
    sockaddr_un sa{};
    sa.sun_family = AF_UNIX;
    std::strncpy(sa.sun_path, (dir / "api.sock").c_str(), sizeof sa.sun_path - 1);
    ASSERT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&sa), sizeof sa), 0);
    ::close(fd);
  }
  daemon_ = std::make_unique<Daemon>(dir);
  EXPECT_NE(daemon_->log_text().find("removing stale socket"), std::string::npos)
      << daemon_->log_text();
  // A second daemon on the same socket must refuse and leave the first alone.
  const auto dir2 = make_temp_dir("stale2");
  Daemon::Options o;
  o.wait_ready = false;
  o.extra_args = {"--listen",
                  "unix:" + daemon_->socket_path()};  // the later --listen adds to the list
  Daemon second(dir2, o);
  EXPECT_EQ(second.wait_exit(10.0), 1);
  EXPECT_NE(second.log_text().find("another process is listening"), std::string::npos)
      << second.log_text();
  Client c(daemon_->socket_path());
  EXPECT_EQ(c.status().backend(), "sim");
}

TEST_F(DaemonLife, FallsBackToUserDirectoriesWhenTheSystemOnesAreNotWritable) {
  const auto dir = make_temp_dir("fallback");
  Daemon::Options o;
  o.default_paths_socket = (dir / "xdg/contourd/api.sock").string();
  // Paths below /proc cannot be created, not even by root.
  o.env = {{"RUNTIME_DIRECTORY", "/proc/contourd-test/run"},
           {"STATE_DIRECTORY", "/proc/contourd-test/state"},
           {"XDG_RUNTIME_DIR", (dir / "xdg").string()},
           {"XDG_STATE_HOME", (dir / "state").string()}};
  daemon_ = std::make_unique<Daemon>(dir, o);
  const auto log = daemon_->log_text();
  EXPECT_NE(log.find("/proc/contourd-test/run is not writable: the API socket goes to"),
            std::string::npos)
      << log;
  EXPECT_NE(log.find("/proc/contourd-test/state is not writable: the contour store goes to"),
            std::string::npos)
      << log;
  Client c(daemon_->socket_path());
  v1::Request r;
  r.mutable_get_config();
  EXPECT_EQ(c.call(r).config().db_path(), (dir / "state/contourd/contours.db").string());
}

TEST_F(DaemonLife, ListensOnLoopbackTcpAndLetsInAClientWithTheToken) {
  const auto dir = make_temp_dir("tcp-ok");
  const int port = 20000 + static_cast<int>(::getpid() % 20000);
  const auto token = dir / "operator.token";
  std::FILE* f = std::fopen(token.c_str(), "w");
  ASSERT_NE(f, nullptr);
  std::fputs("lifecycle-operator-token-0123\n", f);
  std::fclose(f);
  fs::permissions(token, fs::perms::owner_read | fs::perms::owner_write);
  Daemon::Options o;
  o.extra_args = {"--listen", "tcp:127.0.0.1:" + std::to_string(port),  // besides the socket
                  "--operator-token-file", token.string()};
  daemon_ = std::make_unique<Daemon>(dir, o);
  sockaddr_in sa{};
  sa.sin_family = AF_INET;
  sa.sin_port = htons(static_cast<std::uint16_t>(port));
  sa.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  // The Unix socket (what the harness waits for) is bound before the TCP one.
  int fd = -1;
  for (int attempt = 0; attempt < 500; ++attempt) {
    fd = ::socket(AF_INET, SOCK_STREAM, 0);
    if (::connect(fd, reinterpret_cast<sockaddr*>(&sa), sizeof sa) == 0) break;
    ::close(fd);
    fd = -1;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ASSERT_GE(fd, 0) << "cannot connect to port " << port << "\n" << daemon_->log_text();
  // A status request before the token, the token, the status again.
  std::string out;
  for (int id = 4; id <= 6; ++id) {
    v1::Request r;
    r.set_request_id(static_cast<std::uint64_t>(id));
    if (id == 5)
      r.mutable_authenticate()->set_token("lifecycle-operator-token-0123");
    else
      r.mutable_get_status();
    out += frame(r);
  }
  ASSERT_EQ(::send(fd, out.data(), out.size(), 0), static_cast<ssize_t>(out.size()));
  std::vector<v1::ServerMessage> got;
  std::string buf;
  char chunk[4096];
  while (got.size() < 3) {
    pollfd p{fd, POLLIN, 0};
    ASSERT_GT(::poll(&p, 1, 10000), 0) << "no answer within 10 s";
    const ssize_t n = ::recv(fd, chunk, sizeof chunk, 0);
    ASSERT_GT(n, 0);
    buf.append(chunk, static_cast<std::size_t>(n));
    for (;;) {  // whole frames off the front
      std::uint32_t len = 0;
      std::size_t i = 0;
      bool complete = false;
      for (; i < buf.size() && i < 5; ++i) {
        len |= static_cast<std::uint32_t>(buf[i] & 0x7F) << (7 * i);
        if (!(buf[i] & 0x80)) {
          complete = true;
          break;
        }
      }
      if (!complete || buf.size() < i + 1 + len) break;
      v1::ServerMessage m;
      ASSERT_TRUE(m.ParseFromArray(buf.data() + i + 1, static_cast<int>(len)));
      got.push_back(m);
      buf.erase(0, i + 1 + len);
    }
  }
  EXPECT_EQ(got[0].response().request_id(), 4U);
  EXPECT_EQ(got[0].response().error().code(), v1::Error::UNAUTHENTICATED);
  EXPECT_EQ(got[1].response().authenticated().role(), "operator");
  EXPECT_EQ(got[2].response().status().backend(), "sim");
  EXPECT_EQ(got[2].response().status().role(), "operator");
  ::close(fd);
}

TEST_F(DaemonLife, RefusesATokenFileOthersCanReadAtStart) {
  const auto dir = make_temp_dir("token-mode");
  const auto token = dir / "viewer.token";
  std::FILE* f = std::fopen(token.c_str(), "w");
  ASSERT_NE(f, nullptr);
  std::fputs("lifecycle-viewer-token-012345\n", f);
  std::fclose(f);
  fs::permissions(token, fs::perms::owner_read | fs::perms::owner_write | fs::perms::group_read |
                             fs::perms::others_read);
  Daemon::Options o;
  o.wait_ready = false;
  o.extra_args = {"--viewer-token-file", token.string()};
  daemon_ = std::make_unique<Daemon>(dir, o);
  EXPECT_EQ(daemon_->wait_exit(10.0), 2);
  const std::string log = daemon_->log_text();
  EXPECT_NE(log.find(token.string() + ": mode 0644 lets group or others read"), std::string::npos)
      << log;
  EXPECT_NE(log.find("chmod 600"), std::string::npos) << log;
}

TEST_F(DaemonLife, LogsWithSyslogPrefixesUnderSystemd) {
  const auto dir = make_temp_dir("journal");
  Daemon::Options o;
  o.env = {{"JOURNAL_STREAM", "8:12345"}};
  daemon_ = std::make_unique<Daemon>(dir, o);
  EXPECT_EQ(daemon_->stop(SIGTERM), 0);
  const auto log = daemon_->log_text();
  EXPECT_EQ(log.rfind("<6>", 0), 0U) << log;
  EXPECT_NE(log.find("\n<6>contourd"), std::string::npos) << log;
}

TEST(SystemdUnit, VerifiesCleanly) {
  if (std::system("command -v systemd-analyze >/dev/null 2>&1") != 0)
    GTEST_SKIP() << "systemd-analyze not installed";
  const auto dir = make_temp_dir("unit");
  std::ifstream in(CONTOURD_SOURCE_DIR "/systemd/contourd.service");
  std::stringstream ss;
  ss << in.rdbuf();
  std::string unit = ss.str();
  // verify checks that ExecStart exists: point it at the built binary.
  const std::string from = "/usr/bin/contourd";
  for (auto pos = unit.find(from); pos != std::string::npos; pos = unit.find(from, pos + 1))
    unit.replace(pos, from.size(), CONTOURD_BIN);
  std::ofstream(dir / "contourd.service") << unit;
  const std::string cmd = "systemd-analyze verify " + (dir / "contourd.service").string() + " 2>&1";
  FILE* p = ::popen(cmd.c_str(), "r");
  ASSERT_NE(p, nullptr);
  std::string out;
  char buf[512];
  while (std::fgets(buf, sizeof buf, p)) out += buf;
  const int rc = ::pclose(p);
  EXPECT_EQ(rc, 0) << out;
  EXPECT_EQ(out, "") << "systemd-analyze verify printed warnings";
}

namespace {

/// Output and exit status of a shell command.
std::pair<std::string, int> run_command(const std::string& cmd) {
  FILE* p = ::popen((cmd + " 2>&1").c_str(), "r");
  if (p == nullptr) return {"popen failed", -1};
  std::string out;
  char buf[512];
  while (std::fgets(buf, sizeof buf, p)) out += buf;
  return {out, ::pclose(p)};
}

/// The exposure level `systemd-analyze security --offline=true` gives the shipped unit with the
/// drop-in `dropin` (a file of systemd/dropins/, or empty for none), -1 if it prints none.
double exposure_of_unit(const std::string& dropin, std::string& out) {
  const auto root = make_temp_dir("unitroot");
  const auto units = root / "etc/systemd/system";
  std::filesystem::create_directories(units / "contourd.service.d");
  std::filesystem::copy_file(CONTOURD_SOURCE_DIR "/systemd/contourd.service",
                             units / "contourd.service");
  if (!dropin.empty())
    std::filesystem::copy_file(CONTOURD_SOURCE_DIR "/systemd/dropins/" + dropin,
                               units / "contourd.service.d" / dropin);
  int rc = 0;
  std::tie(out, rc) = run_command(
      "systemd-analyze security --offline=true --root=" + root.string() + " contourd.service");
  const std::string key = "Overall exposure level for contourd.service: ";
  const auto at = out.find(key);
  if (rc != 0 || at == std::string::npos) return -1.0;
  return std::stod(out.substr(at + key.size()));
}

}  // namespace

TEST(SystemdUnit, ShippedUnitExposureIsAtMostOnePointSeven) {
  if (std::system("command -v systemd-analyze >/dev/null 2>&1") != 0)
    GTEST_SKIP() << "systemd-analyze not installed";
  std::string out;
  const double level = exposure_of_unit("", out);
  ASSERT_GT(level, 0.0) << out;
  EXPECT_LE(level, 1.7) << out;
}

TEST(SystemdUnit, UnixSocketOnlyDropInExposureIsAtMostOnePointFive) {
  if (std::system("command -v systemd-analyze >/dev/null 2>&1") != 0)
    GTEST_SKIP() << "systemd-analyze not installed";
  std::string out;
  const double level = exposure_of_unit("unix-only.conf", out);
  ASSERT_GT(level, 0.0) << out;
  EXPECT_LE(level, 1.5) << out;
  // The drop-in must have been read: it lowers the shipped unit's level.
  std::string shipped;
  EXPECT_LT(level, exposure_of_unit("", shipped)) << out;
}
