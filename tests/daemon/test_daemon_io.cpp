// The built contourd's I/O path under abuse: a client pipelining thousands of tiny requests
// (reading its answers, or not), 200 idle connections and then an e-stop from a new client,
// idle connections closed, the watchdog withheld while the I/O thread stalls and pinged through
// a flood, and the order of pushes at the end of a trace (events before the status that
// follows them; the contour final when its DONE event arrives).
#include <fcntl.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/un.h>

#include <atomic>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "harness.hpp"

using namespace contourd::test;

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
  NotifySocket(const NotifySocket&) = delete;
  NotifySocket& operator=(const NotifySocket&) = delete;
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

/// The daemon's resident memory, kB.
long rss_kb(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("VmRSS:", 0) == 0) return std::stol(line.substr(6));
  return -1;
}

std::string tiny_requests(const v1::Request& body, int count) {
  std::string out;
  v1::Request r = body;
  for (int i = 0; i < count; ++i) {
    r.set_request_id(static_cast<std::uint64_t>(1000000 + i));
    out += frame(r);
  }
  return out;
}

fs::path write_config(const fs::path& dir, const std::string& text) {
  const auto p = dir / "io.toml";
  std::ofstream(p) << text;
  return p;
}

/// The daemon's CPU time so far (user + system), s.
double cpu_s(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/stat");
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  std::istringstream fields(text.substr(text.rfind(')') + 2));
  std::string f;
  long ticks = 0;
  for (int i = 3; fields >> f; ++i) {
    if (i == 14 || i == 15) ticks += std::stol(f);
    if (i == 15) break;
  }
  return static_cast<double>(ticks) / static_cast<double>(::sysconf(_SC_CLK_TCK));
}

std::size_t open_fds(pid_t pid) {
  std::size_t n = 0;
  for ([[maybe_unused]] const auto& e :
       fs::directory_iterator("/proc/" + std::to_string(pid) + "/fd"))
    ++n;
  return n;
}

class DaemonIo : public DaemonTest {};

}  // namespace

// One 64 KiB read holds thousands of tiny requests; a client that sends them and never reads
// must not make the daemon queue megabytes of answers.
TEST_F(DaemonIo, AClientThatPipelinesAndDoesNotReadStaysBounded) {
  const auto dir = make_temp_dir("io-noread");
  Daemon::Options o;
  o.extra_args = {"--config", write_config(dir, "[io]\nmax_queued_bytes = 65536\n").string()};
  daemon_ = std::make_unique<Daemon>(dir, o);
  Client probe(daemon_->socket_path());
  (void)probe.status();
  const long rss0 = rss_kb(daemon_->pid());

  // GetConfig answers are kilobytes each: 300 000 of them unbounded would be gigabytes.
  v1::Request get_config;
  get_config.mutable_get_config();
  const std::string flood = tiny_requests(get_config, 300000);
  Client flooder(daemon_->socket_path());
  ASSERT_EQ(::fcntl(flooder.fd(), F_SETFL, O_NONBLOCK), 0);
  std::size_t sent = 0;
  for (int stuck = 0; sent < flood.size() && stuck < 50;) {
    const ssize_t n = ::send(flooder.fd(), flood.data() + sent, flood.size() - sent, MSG_NOSIGNAL);
    if (n > 0) {
      sent += static_cast<std::size_t>(n);
      stuck = 0;
      continue;
    }
    ASSERT_TRUE(errno == EAGAIN || errno == EWOULDBLOCK) << std::strerror(errno);
    ++stuck;  // the daemon stopped reading us: give it a moment, then stop
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  // Another client is answered while the flooder's answers pile up unread.
  for (int i = 0; i < 20; ++i) ASSERT_TRUE(probe.status().uptime_s() > 0.0);
  const long rss1 = rss_kb(daemon_->pid());
  std::printf(
      "flooder sent %zu of %zu bytes before the daemon stopped reading it; RSS %ld -> %ld kB\n",
      sent, flood.size(), rss0, rss1);
  EXPECT_LT(sent, flood.size()) << "the daemon read every request without the answers being read";
  EXPECT_LT(rss1 - rss0, 32 * 1024) << "the daemon's memory grew with the unread answers";
  EXPECT_NE(daemon_->log_text().find("not reading its responses"), std::string::npos);

  // Reading now drains it: the answers come in order, and the flooder is served again.
  ASSERT_EQ(::fcntl(flooder.fd(), F_SETFL, 0), 0);
  std::uint64_t expect = 1000000;
  std::size_t answered = 0;
  while (answered < 200) {
    auto m = flooder.recv(10.0);
    ASSERT_TRUE(m.has_value()) << "no answer after " << answered;
    ASSERT_TRUE(m->has_response());
    ASSERT_EQ(m->response().request_id(), expect++);
    ASSERT_TRUE(m->response().has_config());
    ++answered;
  }
}

// A client that pipelines tiny requests and reads its answers as fast as it can keeps the I/O
// thread busy: the others are still answered and the watchdog is still pinged.
TEST_F(DaemonIo, AReadingFlooderDoesNotStarveOthersOrTheWatchdog) {
  const auto dir = make_temp_dir("io-flood");
  NotifySocket ns(dir / "notify.sock");
  Daemon::Options o;
  o.sim_speed = "1";
  o.env = {{"NOTIFY_SOCKET", ns.path()}, {"WATCHDOG_USEC", "2000000"}};
  daemon_ = std::make_unique<Daemon>(dir, o);
  Client probe(daemon_->socket_path());

  std::atomic<bool> stop{false};
  std::atomic<std::uint64_t> answered{0};
  std::atomic<bool> flood_failed{false};
  Client flooder(daemon_->socket_path());
  v1::Request get_status;
  get_status.mutable_get_status();
  const std::string chunk = tiny_requests(get_status, 2000);
  std::thread reader([&] {
    while (!stop) {
      auto m = flooder.recv(0.5);
      if (m && m->has_response()) ++answered;
      if (flooder.eof()) {
        if (!stop) flood_failed = true;
        return;
      }
    }
  });
  std::thread writer([&] {
    while (!stop) {
      try {
        flooder.send_raw(chunk);
      } catch (const std::exception&) {
        if (!stop) flood_failed = true;
        return;
      }
    }
  });
  // Pings while the flood runs; the probe's requests are answered meanwhile. As long as the flood
  // takes to get 2000 answers at this machine's speed (a sanitizer build on a loaded machine is
  // slow), not a fixed time.
  int pings = 0, probes = 0;
  const std::uint64_t answered_before = answered;
  for (int tries = 0; (pings < 3 || answered - answered_before <= 2000U) && tries < 1200; ++tries) {
    const auto m = ns.recv(0.1);
    if (m == "WATCHDOG=1") ++pings;
    if (probe.status().uptime_s() > 0.0) ++probes;
  }
  const std::uint64_t flood_answers = answered - answered_before;
  stop = true;
  ::shutdown(flooder.fd(), SHUT_RDWR);
  writer.join();
  reader.join();
  std::printf("during the flood: %d watchdog pings, %d probe answers, %llu flood answers\n", pings,
              probes, static_cast<unsigned long long>(flood_answers));
  EXPECT_GE(pings, 3);
  EXPECT_GT(flood_answers, 2000U) << "the flood did not run";
  EXPECT_GE(probes, 3);
  EXPECT_FALSE(flood_failed);
  EXPECT_EQ(daemon_->log_text().find("I/O thread stalled"), std::string::npos);
}

TEST_F(DaemonIo, TwoHundredIdleConnectionsDoNotLockOutANewClientsEStop) {
  const auto dir = make_temp_dir("io-idle200");
  Daemon::Options o;
  // Long enough that a loaded machine does not close the late client's slot under the test.
  o.extra_args = {"--config", write_config(dir, "[io]\nreserve_timeout_s = 60\n").string()};
  daemon_ = std::make_unique<Daemon>(dir, o);
  std::vector<std::unique_ptr<Client>> idle;
  for (int i = 0; i < 200; ++i) idle.push_back(std::make_unique<Client>(daemon_->socket_path()));
  // Every connection has been taken in (each new one may have closed an older reserve one).
  Client late(daemon_->socket_path());
  v1::Request estop;
  estop.mutable_estop();
  const auto r = late.call(estop);
  EXPECT_TRUE(r.has_ack()) << r.DebugString();
  // The late client holds a reserve slot: nothing but EStop and GetStatus.
  v1::Request list;
  list.mutable_list_contours();
  const auto refused = late.call(list);
  ASSERT_TRUE(refused.has_error()) << refused.DebugString();
  EXPECT_EQ(refused.error().code(), v1::Error::UNAVAILABLE);
  EXPECT_NE(refused.error().message().find("reserve slot"), std::string::npos)
      << refused.error().message();
  EXPECT_NE(refused.error().message().find("io.max_clients_per_uid"), std::string::npos)
      << refused.error().message();
  // The first ones got full slots and are answered in full.
  const auto full = idle.front()->call(list);
  EXPECT_TRUE(full.has_contours()) << full.DebugString();
  EXPECT_NE(daemon_->log_text().find("reserve slot taken over by a new connection"),
            std::string::npos);
  // Once the crowd leaves, a new client gets a full slot again.
  idle.clear();
  late.close();
  bool full_again = false;
  for (int i = 0; i < 200 && !full_again; ++i) {
    Client c(daemon_->socket_path());
    full_again = c.call(list).has_contours();
    if (!full_again) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  EXPECT_TRUE(full_again);
}

TEST_F(DaemonIo, AnIdleConnectionIsClosedAndASubscriberIsKept) {
  const auto dir = make_temp_dir("io-idle");
  Daemon::Options o;
  o.extra_args = {"--config", write_config(dir, "[io]\nidle_timeout_s = 0.3\n").string()};
  daemon_ = std::make_unique<Daemon>(dir, o);
  Client subscriber(daemon_->socket_path());
  v1::Request sub;
  sub.mutable_subscribe()->set_rate_hz(1);
  sub.mutable_subscribe()->set_events(true);
  ASSERT_TRUE(subscriber.call(sub).has_subscribed());
  Client idle(daemon_->socket_path());
  (void)idle.status();
  // The idle one is closed without a word...
  for (int i = 0; i < 100 && !idle.eof(); ++i) {
    const auto m = idle.recv(1.0);
    EXPECT_FALSE(m.has_value());
  }
  EXPECT_TRUE(idle.eof());
  EXPECT_NE(daemon_->log_text().find("no request and no subscription"), std::string::npos);
  // ... the subscriber, quiet as long, is not.
  EXPECT_GT(subscriber.status().uptime_s(), 0.0);
}

TEST_F(DaemonIo, TheWatchdogIsWithheldWhileTheIoThreadStalls) {
  const auto dir = make_temp_dir("io-stall");
  NotifySocket ns(dir / "notify.sock");
  Daemon::Options o;
  o.sim_speed = "1";
  o.env = {{"NOTIFY_SOCKET", ns.path()},
           {"WATCHDOG_USEC", "400000"},
           {"CONTOURD_DEBUG_STALL_IO", "1.5:1.5"}};
  daemon_ = std::make_unique<Daemon>(dir, o);
  const auto t_start = Clock::now();
  std::vector<double> pings;
  while (std::chrono::duration<double>(Clock::now() - t_start).count() < 5.0) {
    const auto m = ns.recv(0.5);
    if (m == "WATCHDOG=1")
      pings.push_back(std::chrono::duration<double>(Clock::now() - t_start).count());
  }
  ASSERT_GE(pings.size(), 5U);
  double longest_gap = 0.0;
  for (std::size_t i = 1; i < pings.size(); ++i)
    longest_gap = std::max(longest_gap, pings[i] - pings[i - 1]);
  // Pings every 100 ms, except while the I/O thread slept (1.5 s): the tracker kept running.
  EXPECT_GT(longest_gap, 1.0) << "the watchdog kept being pinged while the I/O thread stalled";
  EXPECT_NE(daemon_->log_text().find("I/O thread stalled"), std::string::npos);
  EXPECT_NE(daemon_->log_text().find("I/O thread running again"), std::string::npos);
}

// A subscriber is told of the retreat and the end before a status saying idle, and a client
// that reads the contour on its DONE event reads it finished.
TEST_F(DaemonIo, PushesKeepTheirOrderAndTheDoneEventFollowsTheCommit) {
  const auto dir = make_temp_dir("io-order");
  // Paced: at full sim speed a trace can end between two pushes when the machine is busy, and the
  // tracing status this test orders against would never be sent.
  Daemon::Options o;
  o.sim_speed = "5";
  daemon_ = std::make_unique<Daemon>(dir, o);
  Client c(daemon_->socket_path());
  ASSERT_TRUE(c.acquire().has_control());
  v1::Request sub;
  sub.mutable_subscribe()->set_rate_hz(200);
  sub.mutable_subscribe()->set_events(true);
  ASSERT_TRUE(c.call(sub).has_subscribed());
  for (int run = 0; run < 3; ++run) {
    v1::Request st;
    st.mutable_start_trace()->set_name("order-" + std::to_string(run));
    const auto started = c.call(st);
    ASSERT_TRUE(started.has_trace_started()) << started.DebugString();
    const auto id = started.trace_started().contour_id();
    // Not cleared: at full speed the trace's events can arrive before its TraceStarted reply,
    // and they are kept in pushes() with everything else in order. Events are told apart by
    // their contour; the statuses queued before this run say idle, which counts only after a
    // tracing status.
    bool tracing_seen = false, retreat_seen = false, done_seen = false;
    int idle_before_done = 0;
    const auto deadline = Clock::now() + std::chrono::seconds(120);
    while (!done_seen && Clock::now() < deadline) {
      std::optional<v1::ServerMessage> m;
      if (!c.pushes().empty()) {
        m = std::move(c.pushes().front());
        c.pushes().pop_front();
      } else {
        m = c.recv(10.0);
      }
      ASSERT_TRUE(m.has_value()) << "no push";
      if (m->has_status_update()) {
        const auto a = m->status_update().activity();
        if (a == v1::ACTIVITY_TRACING) tracing_seen = true;
        if (tracing_seen && a == v1::ACTIVITY_IDLE) ++idle_before_done;
      }
      if (m->has_event() && m->event().contour_id() == id) {
        if (m->event().phase() == v1::PHASE_RETREAT) retreat_seen = true;
        if (m->event().phase() == v1::PHASE_DONE) {
          done_seen = true;
          // Read on the event: final.
          const auto info = contour_info(c, id);
          EXPECT_FALSE(info.in_progress()) << info.DebugString();
          EXPECT_TRUE(info.closed()) << info.DebugString();
          EXPECT_TRUE(info.complete()) << info.DebugString();
          EXPECT_GT(info.point_count(), 20U);
        }
      }
    }
    ASSERT_TRUE(done_seen) << "run " << run;
    EXPECT_TRUE(retreat_seen) << "run " << run;
    EXPECT_TRUE(tracing_seen) << "run " << run;
    EXPECT_EQ(idle_before_done, 0) << "run " << run << ": a status said idle before the DONE event";
    // Idle again before the next run.
    bool idle = false;
    (void)wait_status(
        c, [](const v1::Status& s) { return s.activity() == v1::ACTIVITY_IDLE; }, 60.0, &idle);
    ASSERT_TRUE(idle);
  }
}

// Out of file descriptors, accept fails at once for as long as clients wait: the loop pauses
// instead of spinning, tells a waiting client why, and serves again once descriptors are free.
TEST_F(DaemonIo, OutOfDescriptorsTheAcceptLoopBacksOffAndRecovers) {
  const auto dir = make_temp_dir("io-emfile");
  daemon_ = std::make_unique<Daemon>(dir);
  {
    Client warm(daemon_->socket_path());
    (void)warm.status();
  }
  // Room for a few clients more than the daemon has open now.
  rlimit old{};
  ASSERT_EQ(::prlimit(daemon_->pid(), RLIMIT_NOFILE, nullptr, &old), 0) << std::strerror(errno);
  const rlimit lim{open_fds(daemon_->pid()) + 6, old.rlim_max};
  ASSERT_EQ(::prlimit(daemon_->pid(), RLIMIT_NOFILE, &lim, nullptr), 0) << std::strerror(errno);
  std::vector<std::unique_ptr<Client>> clients;
  for (int i = 0; i < 20; ++i) clients.push_back(std::make_unique<Client>(daemon_->socket_path()));
  bool paused = false;
  for (int i = 0; i < 500 && !paused; ++i) {
    paused = daemon_->log_text().find("pausing accepts") != std::string::npos;
    if (!paused) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  ASSERT_TRUE(paused) << "the daemon never ran out of descriptors";
  // A waiting client is told why; the spinning this replaces would burn a core.
  const double cpu0 = cpu_s(daemon_->pid());
  const auto t0 = Clock::now();
  bool told = false;
  for (int round = 0; round < 50 && !told; ++round) {
    for (auto& c : clients) {
      pollfd p{c->fd(), POLLIN, 0};
      if (c->eof() || ::poll(&p, 1, 0) <= 0) continue;
      const auto m = c->recv(1.0);
      if (m && m->has_response() && m->response().has_error() &&
          m->response().error().message().find("out of file descriptors") != std::string::npos)
        told = true;
    }
    if (!told) std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  std::this_thread::sleep_for(std::chrono::seconds(1));
  const double cpu = cpu_s(daemon_->pid()) - cpu0;
  const double wall = std::chrono::duration<double>(Clock::now() - t0).count();
  std::printf("out of descriptors: %.3f s CPU in %.3f s\n", cpu, wall);
  EXPECT_TRUE(told) << "no waiting client was told the daemon is out of descriptors";
  EXPECT_LT(cpu, 0.5 * wall) << "the accept loop spins";
  // Descriptors back: served again.
  ASSERT_EQ(::prlimit(daemon_->pid(), RLIMIT_NOFILE, &old, nullptr), 0) << std::strerror(errno);
  clients.clear();
  bool served = false;
  for (int i = 0; i < 100 && !served; ++i) {
    try {
      Client c(daemon_->socket_path());
      served = c.status().uptime_s() > 0.0;
    } catch (const std::exception&) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  }
  EXPECT_TRUE(served);
}

// A client that stops reading with a write in flight is cut off after io.write_timeout_s; the
// others are not.
TEST_F(DaemonIo, AWriteThatDoesNotFinishClosesTheConnection) {
  const auto dir = make_temp_dir("io-write");
  Daemon::Options o;
  o.extra_args = {"--config", write_config(dir, "[io]\nwrite_timeout_s = 0.3\n").string()};
  daemon_ = std::make_unique<Daemon>(dir, o);
  Client stuck(daemon_->socket_path());
  ASSERT_EQ(::fcntl(stuck.fd(), F_SETFL, O_NONBLOCK), 0);
  v1::Request get_config;
  get_config.mutable_get_config();
  const std::string flood = tiny_requests(get_config, 20000);
  std::size_t sent = 0;
  for (int stuck_sends = 0; sent < flood.size() && stuck_sends < 20;) {
    const ssize_t n = ::send(stuck.fd(), flood.data() + sent, flood.size() - sent, MSG_NOSIGNAL);
    if (n > 0) {
      sent += static_cast<std::size_t>(n);
    } else {
      ++stuck_sends;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  }
  bool cut = false;
  for (int i = 0; i < 1000 && !cut; ++i) {
    cut = daemon_->log_text().find("did not finish in 0.3 s (io.write_timeout_s)") !=
          std::string::npos;
    if (!cut) std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_TRUE(cut);
  // What was written before the cut is there to read, then the end of the stream.
  ASSERT_EQ(::fcntl(stuck.fd(), F_SETFL, 0), 0);
  while (stuck.recv(10.0)) {
  }
  EXPECT_TRUE(stuck.eof());
  Client other(daemon_->socket_path());
  EXPECT_GT(other.status().uptime_s(), 0.0);
}
