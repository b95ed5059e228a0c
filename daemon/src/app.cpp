// The daemon put together. The one Asio TU: API server, sessions and the control lease,
// signals, the watchdog and the tracker thread's reply/event pump all run on one io_context.
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it

#include "contourd/daemon/app.hpp"

#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <boost/asio.hpp>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstring>
#include <deque>
#include <filesystem>
#include <future>
#include <fmt/format.h>
#include <map>
#include <optional>
#include <spdlog/spdlog.h>

#include "contour/v1/api.pb.h"
#include "contourd/daemon/api_convert.hpp"
#include "contourd/daemon/backend.hpp"
#include "contourd/daemon/framing.hpp"
#include "contourd/daemon/logging.hpp"
#include "contourd/daemon/notify.hpp"
#include "contourd/daemon/params_map.hpp"
#include "contourd/daemon/store.hpp"
#include "contourd/daemon/tracker_thread.hpp"

#include "contourd/version.hpp"

namespace contourd::daemon {
namespace {

namespace asio = boost::asio;
namespace v1 = contour::v1;
using asio::awaitable;
using asio::use_awaitable;
using Proto = asio::generic::stream_protocol;
using Socket = Proto::socket;
using Acceptor = asio::basic_socket_acceptor<Proto>;
using namespace std::chrono_literals;

constexpr std::uint32_t kMaxPointsPage = 5000;     // keeps a page well under 1 MiB
constexpr std::uint32_t kMaxContoursPage = 1000;
constexpr std::size_t kMaxQueuedBytes = 4U << 20;  // status pushes are dropped above this

void set_error(v1::Response& r, v1::Error::Code code, std::string field, std::string message) {
  auto* e = r.mutable_error();
  e->set_code(code);
  e->set_field(std::move(field));
  e->set_message(std::move(message));
}

std::string now_name() {
  const auto t = std::chrono::system_clock::to_time_t(std::chrono::system_clock::now());
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "trace-%Y%m%d-%H%M%S", &tm);
  return buf;
}

}  // namespace

class Session;

struct App::Impl {
  explicit Impl(Config c);
  ~Impl();

  // set-up
  void listen_unix(const ListenAddress& a);
  void listen_tcp(const ListenAddress& a);
  awaitable<void> accept_loop(Acceptor& acceptor, bool unix_socket);
  awaitable<void> pump_loop();
  awaitable<void> watchdog_loop();
  awaitable<void> device_monitor_loop();
  awaitable<void> signal_loop();
  awaitable<void> shutdown(const char* why);

  // requests
  awaitable<void> handle(Session& s, const v1::Request& req);
  awaitable<std::optional<CommandReply>> command(TrackerCommand c);
  bool need_lease(Session& s, v1::Response& r, const char* what);
  void fill_status_for(Session& s, v1::Status& out);
  awaitable<void> start_trace(Session& s, const v1::StartTrace& m, v1::Response& r);
  awaitable<void> start_replay(Session& s, const v1::StartReplay& m, v1::Response& r);
  awaitable<void> simple_command(TrackerCommand::Kind kind, v1::Response& r, const char* what);
  awaitable<void> reset_fault(v1::Response& r);
  /// "arm (dynamixel arm on PATH): <what the driver says>" for each device in fault or not
  /// active, joined by "; "; empty when both are active without error.
  std::string device_faults() const;
  void fill_config(v1::Config& out);

  void session_finished(Session& s);

  Config config;
  asio::io_context io;
  Notifier notifier;
  std::chrono::steady_clock::time_point started = std::chrono::steady_clock::now();
  std::unique_ptr<Store> store;
  SpscRing<StoreRecord> store_ring{16384};
  std::unique_ptr<StoreWriter> writer;
  tracker::Kinematics kin;
  BackendSetup backend;
  std::unique_ptr<TrackerThread> tt;
  std::vector<std::unique_ptr<Acceptor>> acceptors;
  std::vector<std::string> unix_paths;
  std::map<std::uint64_t, std::shared_ptr<Session>> sessions;
  std::uint64_t next_session = 1;
  std::uint64_t lease_holder = 0;
  std::uint64_t next_command = 1;
  struct Pending {
    explicit Pending(asio::io_context& io) : timer(io) {}
    asio::steady_timer timer;
    bool done = false;
    CommandReply reply;
  };
  std::map<std::uint64_t, std::shared_ptr<Pending>> pending;
  std::unique_ptr<tracker::ReplayPlan> plan;       // in use by (or last given to) the tracker
  asio::signal_set signals{io};
  asio::steady_timer pump_timer{io};
  asio::steady_timer watchdog_timer{io};
  asio::steady_timer stall_timer{io};
  asio::steady_timer device_timer{io};
  std::string last_device_faults;   // what device_monitor_loop last logged
  bool stopping = false;
  bool finished = false;
  int exit_code = 0;
};

// ---------------------------------------------------------------------------------------------

class Session : public std::enable_shared_from_this<Session> {
 public:
  Session(App::Impl& app, Socket socket, std::uint64_t id, std::string peer)
      : app_(app), socket_(std::move(socket)), id_(id), peer_(std::move(peer)),
        decoder_(app.config.max_frame_bytes), wake_(app.io), push_timer_(app.io), discard_timer_(app.io) {}

  void start() {
    auto self = shared_from_this();
    asio::co_spawn(app_.io, [self]() { return self->reader(); }, asio::detached);
    asio::co_spawn(app_.io, [self]() { return self->writer(); }, asio::detached);
  }

  void send(const v1::ServerMessage& m, bool droppable = false) {
    if (writer_done_ || (closing_ && droppable)) return;
    if (droppable && queued_bytes_ > kMaxQueuedBytes) {
      ++dropped_;
      return;
    }
    std::string f = encode_frame(m);
    queued_bytes_ += f.size();
    outq_.push_back(std::move(f));
    wake_.cancel();
  }

  void subscribe(double rate_hz, bool events) {
    rate_hz_ = rate_hz;
    events_ = events;
    const bool was = subscribed_;
    subscribed_ = true;
    if (!was) {
      auto self = shared_from_this();
      const std::uint64_t gen = ++sub_gen_;
      asio::co_spawn(app_.io, [self, gen]() { return self->pusher(gen); }, asio::detached);
    }
  }
  void unsubscribe() {
    subscribed_ = false;
    events_ = false;
    ++sub_gen_;
    push_timer_.cancel();
  }
  [[nodiscard]] bool wants_events() const noexcept { return subscribed_ && events_; }
  void close() {
    boost::system::error_code ec;
    socket_.close(ec);
    wake_.cancel();
    push_timer_.cancel();
    discard_timer_.cancel();
    ++sub_gen_;
  }
  [[nodiscard]] std::uint64_t id() const noexcept { return id_; }
  [[nodiscard]] const std::string& peer() const noexcept { return peer_; }

 private:
  awaitable<void> reader() {
    auto self = shared_from_this();
    std::vector<char> buf(65536);
    bool sync_lost = false;
    try {
      for (;;) {
        for (;;) {
          const auto r = decoder_.next();
          if (r == FrameDecoder::Result::kNeedMore) break;
          if (r == FrameDecoder::Result::kFrame) {
            v1::Request req;
            const auto f = decoder_.frame();
            if (!req.ParseFromArray(f.data(), static_cast<int>(f.size()))) {
              spdlog::warn("client {}: malformed frame ({} bytes) ignored", id_, f.size());
              v1::ServerMessage m;
              set_error(*m.mutable_response(), v1::Error::MALFORMED_FRAME, "",
                        fmt::format("a {}-byte frame did not parse as contour.v1.Request", f.size()));
              send(m);
              continue;
            }
            co_await app_.handle(*this, req);
            if (writer_done_) co_return finish_reader();
            continue;
          }
          v1::ServerMessage m;
          if (r == FrameDecoder::Result::kTooLarge) {
            spdlog::warn("client {}: frame of {} bytes exceeds the limit of {} bytes; closing", id_,
                         decoder_.declared_size(), app_.config.max_frame_bytes);
            set_error(*m.mutable_response(), v1::Error::FRAME_TOO_LARGE, "",
                      fmt::format("frame of {} bytes exceeds the limit of {} bytes; closing the connection",
                                  decoder_.declared_size(), app_.config.max_frame_bytes));
          } else {
            spdlog::warn("client {}: invalid length prefix; closing", id_);
            set_error(*m.mutable_response(), v1::Error::MALFORMED_FRAME, "",
                      "invalid varint32 length prefix; closing the connection");
          }
          send(m);
          sync_lost = true;
          break;
        }
        if (sync_lost) break;
        // Back-pressure: a client that sends requests but does not read the answers stops
        // being read until its queue drains (its memory stays bounded; others are unaffected).
        while (queued_bytes_ > kMaxQueuedBytes && !writer_done_) {
          if (!backpressure_logged_) {
            spdlog::warn("client {}: not reading its responses ({} bytes queued); pausing its requests", id_,
                         queued_bytes_);
            backpressure_logged_ = true;
          }
          discard_timer_.expires_after(5ms);
          boost::system::error_code ec;
          co_await discard_timer_.async_wait(asio::redirect_error(use_awaitable, ec));
        }
        if (writer_done_) break;
        const std::size_t n = co_await socket_.async_read_some(asio::buffer(buf), use_awaitable);
        decoder_.append(buf.data(), n);
      }
      // The stream is out of sync: let the writer deliver the error, discard what the client
      // still sends (so closing does not reset the connection before it reads the error),
      // and give up after a few seconds.
      closing_ = true;
      wake_.cancel();
      discard_timer_.expires_after(3s);
      discard_timer_.async_wait([self](boost::system::error_code ec) {
        if (!ec) {
          boost::system::error_code ignored;
          self->socket_.close(ignored);
        }
      });
      for (;;) (void)co_await socket_.async_read_some(asio::buffer(buf), use_awaitable);
    } catch (const boost::system::system_error& e) {
      if (!sync_lost && decoder_.buffered() > 0)
        spdlog::warn("client {}: connection ended inside a frame ({} bytes buffered{}): truncated frame dropped",
                     id_, decoder_.buffered(),
                     decoder_.pending_size() ? fmt::format(" of {}", decoder_.pending_size()) : std::string());
      else if (e.code() != asio::error::eof && e.code() != asio::error::operation_aborted &&
               e.code() != asio::error::bad_descriptor)
        spdlog::debug("client {}: read: {}", id_, e.code().message());
    } catch (const std::exception& e) {
      spdlog::error("client {}: {}", id_, e.what());
    }
    finish_reader();
  }

  void finish_reader() {
    reader_done_ = true;
    closing_ = true;
    discard_timer_.cancel();
    wake_.cancel();
    if (writer_done_) finish();
  }

  awaitable<void> writer() {
    auto self = shared_from_this();
    try {
      for (;;) {
        if (outq_.empty()) {
          if (closing_) break;
          wake_.expires_at(asio::steady_timer::time_point::max());
          boost::system::error_code ec;
          co_await wake_.async_wait(asio::redirect_error(use_awaitable, ec));
          continue;
        }
        std::string f = std::move(outq_.front());
        outq_.pop_front();
        co_await asio::async_write(socket_, asio::buffer(f), use_awaitable);
        queued_bytes_ -= f.size();
      }
      boost::system::error_code ec;
      socket_.shutdown(Socket::shutdown_send, ec);
    } catch (const boost::system::system_error& e) {
      if (e.code() != asio::error::operation_aborted && e.code() != asio::error::bad_descriptor)
        spdlog::debug("client {}: write: {}", id_, e.code().message());
      boost::system::error_code ec;
      socket_.close(ec);
    }
    writer_done_ = true;
    outq_.clear();
    if (reader_done_) finish();
  }

  awaitable<void> pusher(std::uint64_t gen) {
    auto self = shared_from_this();
    while (subscribed_ && gen == sub_gen_ && !writer_done_) {
      push_timer_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
          std::chrono::duration<double>(1.0 / rate_hz_)));
      boost::system::error_code ec;
      co_await push_timer_.async_wait(asio::redirect_error(use_awaitable, ec));
      if (!subscribed_ || gen != sub_gen_ || writer_done_) break;
      v1::ServerMessage m;
      app_.fill_status_for(*this, *m.mutable_status_update());
      send(m, true);
    }
  }

  void finish() {
    if (finished_) return;
    finished_ = true;
    boost::system::error_code ec;
    socket_.close(ec);
    push_timer_.cancel();
    ++sub_gen_;
    if (dropped_ > 0) spdlog::info("client {}: {} status updates dropped (slow reader)", id_, dropped_);
    app_.session_finished(*this);
  }

  App::Impl& app_;
  Socket socket_;
  std::uint64_t id_;
  std::string peer_;
  FrameDecoder decoder_;
  std::deque<std::string> outq_;
  std::size_t queued_bytes_ = 0;
  std::uint64_t dropped_ = 0;
  asio::steady_timer wake_;
  asio::steady_timer push_timer_;
  asio::steady_timer discard_timer_;
  bool closing_ = false;
  bool backpressure_logged_ = false;
  bool reader_done_ = false;
  bool writer_done_ = false;
  bool finished_ = false;
  bool subscribed_ = false;
  bool events_ = false;
  double rate_hz_ = 10.0;
  std::uint64_t sub_gen_ = 0;
};

// ---------------------------------------------------------------------------------------------

App::Impl::Impl(Config c) : config(std::move(c)), kin(tracker::default_arm()) {
  // Signal handlers before anything can be told we are up (a client that sees the socket may
  // send SIGTERM at once).
  signals.add(SIGTERM);
  signals.add(SIGINT);
  signals.add(SIGHUP);
  // Store first: a bad path should fail before the arm moves.
  store = std::make_unique<Store>(config.db_path);
  if (const int n = store->mark_interrupted(); n > 0)
    spdlog::warn("store: {} contour(s) left in progress by the previous run marked incomplete", n);
  backend = make_backend(config, kin.spec());
  // Quantised encoders: a move counts as complete when every joint is within
  // move_tolerance_rad of its set-point, which a 4096-count servo (1.5 mrad per count) cannot
  // meet at the default 0.05 mrad. The default is raised to one count; an explicit setting
  // below it is kept, with a warning.
  if (const double step = backend.position_resolution_rad; step > config.params.move_tolerance_rad) {
    if (config.param_overrides.count("move_tolerance_rad") == 0) {
      spdlog::info("tracker: move_tolerance_rad {:.5f} rad -> {:.5f} rad (one encoder count of the {})",
                   config.params.move_tolerance_rad, step, backend.arm_description);
      config.params.move_tolerance_rad = step;
    } else {
      spdlog::warn("tracker: move_tolerance_rad {:.5f} rad is below one encoder count ({:.5f} rad) of the {}: "
                   "stepwise moves may never count as complete (TIMEOUT faults)",
                   config.params.move_tolerance_rad, step, backend.arm_description);
    }
  }
  spdlog::info("backend {} up{}", backend.backend->name(),
               backend.object_path.empty() ? std::string()
                                           : fmt::format(" (part '{}' from {})", backend.object_name, backend.object_path));
  for (const auto& a : config.listen) {
    if (a.kind == ListenAddress::Kind::kUnix) listen_unix(a);
    else listen_tcp(a);
  }
  writer = std::make_unique<StoreWriter>(*store, store_ring, config.batch_points, config.batch_interval_s);
  auto initial = std::make_unique<tracker::Tracker>(kin, config.params);
  TrackerThread::Options o;
  o.period_s = config.period_s;
  o.realtime = config.realtime;
  o.rt_priority = config.rt_priority;
  o.sim_speed = backend.backend->lockstep() ? config.sim_speed : 1.0;
  tt = std::make_unique<TrackerThread>(*backend.backend, kin, std::move(initial), store_ring, o);
}

App::Impl::~Impl() {
  if (tt) tt->stop();
  if (writer) writer->stop();
  if (backend.backend) {
    (void)backend.backend->arm().deactivate();
    (void)backend.backend->force_sensor().deactivate();
  }
  for (const auto& p : unix_paths) ::unlink(p.c_str());
}

void App::Impl::listen_unix(const ListenAddress& a) {
  namespace fs = std::filesystem;
  const fs::path path(a.path);
  std::error_code fs_ec;
  if (path.has_parent_path()) fs::create_directories(path.parent_path(), fs_ec);
  boost::system::error_code ec;
  struct stat st {};
  if (::lstat(a.path.c_str(), &st) == 0) {
    if (!S_ISSOCK(st.st_mode))
      throw std::runtime_error(fmt::format("listen {}: {} exists and is not a socket; not replacing it",
                                           a.to_string(), a.path));
    // A socket file: is anybody listening on it?
    const int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_un sa{};
    sa.sun_family = AF_UNIX;
    std::strncpy(sa.sun_path, a.path.c_str(), sizeof sa.sun_path - 1);
    const int r = ::connect(fd, reinterpret_cast<sockaddr*>(&sa), sizeof sa);
    const int err = errno;
    ::close(fd);
    if (r == 0)
      throw std::runtime_error(fmt::format("listen {}: another process is listening on {} (is contourd "
                                           "already running?)", a.to_string(), a.path));
    if (err != ECONNREFUSED && err != ENOENT)
      throw std::runtime_error(fmt::format("listen {}: cannot check the existing socket {}: {}",
                                           a.to_string(), a.path, std::strerror(err)));
    spdlog::info("removing stale socket {} (nobody listens on it)", a.path);
    ::unlink(a.path.c_str());
  }
  auto acc = std::make_unique<Acceptor>(io);
  const Proto::endpoint ep{asio::local::stream_protocol::endpoint(a.path)};
  acc->open(ep.protocol());
  const mode_t old_mask = ::umask(static_cast<mode_t>(0777 & ~config.socket_mode));
  acc->bind(ep, ec);
  ::umask(old_mask);
  if (ec) throw std::runtime_error(fmt::format("listen {}: bind: {}", a.to_string(), ec.message()));
  ::chmod(a.path.c_str(), static_cast<mode_t>(config.socket_mode));
  acc->listen(asio::socket_base::max_listen_connections);
  unix_paths.push_back(a.path);
  acceptors.push_back(std::move(acc));
  spdlog::info("listening on {} (mode {:04o})", a.to_string(), config.socket_mode);
}

void App::Impl::listen_tcp(const ListenAddress& a) {
  std::vector<asio::ip::address> addrs;
  if (a.host == "localhost") addrs = {asio::ip::make_address("127.0.0.1")};
  else addrs = {asio::ip::make_address(a.host)};
  for (const auto& addr : addrs) {
    if (!addr.is_loopback())
      throw std::runtime_error(fmt::format("listen {}: not a loopback address; remote access needs the "
                                           "authenticated transport", a.to_string()));
    auto acc = std::make_unique<Acceptor>(io);
    const Proto::endpoint ep{asio::ip::tcp::endpoint(addr, a.port)};
    acc->open(ep.protocol());
    acc->set_option(asio::socket_base::reuse_address(true));
    boost::system::error_code ec;
    acc->bind(ep, ec);
    if (ec) throw std::runtime_error(fmt::format("listen {}: bind: {}", a.to_string(), ec.message()));
    acc->listen(asio::socket_base::max_listen_connections);
    acceptors.push_back(std::move(acc));
    spdlog::info("listening on {}", a.to_string());
  }
}

awaitable<void> App::Impl::accept_loop(Acceptor& acceptor, bool unix_socket) {
  for (;;) {
    boost::system::error_code ec;
    Socket sock = co_await acceptor.async_accept(asio::redirect_error(use_awaitable, ec));
    if (ec) {
      if (ec == asio::error::operation_aborted || stopping) co_return;
      spdlog::warn("accept: {}", ec.message());
      continue;
    }
    if (stopping) continue;
    std::string peer = unix_socket ? "unix" : "tcp";
    if (unix_socket) {
      ucred cred{};
      socklen_t len = sizeof cred;
      if (::getsockopt(sock.native_handle(), SOL_SOCKET, SO_PEERCRED, &cred, &len) == 0)
        peer = fmt::format("unix pid {} uid {}", cred.pid, cred.uid);
    } else {
      sock.set_option(asio::ip::tcp::no_delay(true), ec);
    }
    if (sessions.size() >= config.max_clients) {
      spdlog::warn("refusing a client ({}): {} clients connected (api.max_clients)", peer, sessions.size());
      v1::ServerMessage m;
      set_error(*m.mutable_response(), v1::Error::UNAVAILABLE, "",
                fmt::format("too many clients ({}); try again later", config.max_clients));
      const std::string f = encode_frame(m);
      (void)::send(sock.native_handle(), f.data(), f.size(), MSG_DONTWAIT | MSG_NOSIGNAL);
      sock.close(ec);
      continue;
    }
    const std::uint64_t id = next_session++;
    auto s = std::make_shared<Session>(*this, std::move(sock), id, peer);
    sessions[id] = s;
    spdlog::info("client {} connected ({}); {} connected", id, peer, sessions.size());
    s->start();
  }
}

void App::Impl::session_finished(Session& s) {
  if (lease_holder == s.id()) {
    lease_holder = 0;
    spdlog::info("client {} disconnected holding the control lease: lease released", s.id());
  }
  sessions.erase(s.id());
  spdlog::info("client {} disconnected; {} connected", s.id(), sessions.size());
}

awaitable<void> App::Impl::pump_loop() {
  while (!finished) {
    CommandReply r;
    while (tt->poll_reply(r)) {
      delete r.dispose;
      auto it = pending.find(r.id);
      if (it != pending.end()) {
        it->second->reply = r;
        it->second->done = true;
        it->second->timer.cancel();
      }
    }
    TrackerEvent e;
    while (tt->poll_event(e)) {
      const char* phase = tracker::to_string(e.phase);
      if (e.fault != tracker::FaultCode::kNone)
        spdlog::warn("tracker: {} (fault {}): {}", phase, tracker::to_string(e.fault), e.message);
      else
        spdlog::info("tracker: {}{}{}", phase, e.message[0] ? ": " : "", e.message);
      notifier.status(fmt::format("{}{}", phase, e.contour_id ? fmt::format(", contour {}", e.contour_id) : ""));
      v1::ServerMessage m;
      auto* ev = m.mutable_event();
      ev->set_tracker_time_s(e.t_s);
      ev->set_phase(to_proto(e.phase));
      ev->set_fault(fault_to_proto(static_cast<int>(e.fault)));
      std::string text = e.message;
      if (e.fault == tracker::FaultCode::kArm || e.fault == tracker::FaultCode::kSensorStale ||
          e.fault == tracker::FaultCode::kSensorRange) {
        if (const std::string dev = device_faults(); !dev.empty()) {
          text += " [" + dev + "]";
          spdlog::warn("tracker fault caused by: {}", dev);
        }
      }
      ev->set_message(text);
      ev->set_contour_id(static_cast<std::uint64_t>(e.contour_id));
      for (auto& [id, s] : sessions)
        if (s->wants_events()) s->send(m, true);
    }
    pump_timer.expires_after(1ms);
    boost::system::error_code ec;
    co_await pump_timer.async_wait(asio::redirect_error(use_awaitable, ec));
  }
}

awaitable<void> App::Impl::watchdog_loop() {
  const auto interval = notifier.watchdog_interval();
  if (interval.count() <= 0) co_return;
  spdlog::info("systemd watchdog: {} ms; pinging every {} ms while the tracker thread runs",
               interval.count() / 1000, interval.count() / 4000);
  std::uint64_t last = tt->heartbeat();
  bool stalled = false;
  while (!finished) {
    watchdog_timer.expires_after(interval / 4);
    boost::system::error_code ec;
    co_await watchdog_timer.async_wait(asio::redirect_error(use_awaitable, ec));
    if (finished) break;
    const std::uint64_t hb = tt->heartbeat();
    if (hb != last) {
      notifier.watchdog();
      if (stalled) spdlog::warn("tracker thread running again: watchdog pings resumed");
      stalled = false;
    } else if (!stalled) {
      stalled = true;
      spdlog::error("tracker thread stalled (no cycle for {} ms): withholding watchdog pings",
                    interval.count() / 4000);
    }
    last = hb;
  }
}

awaitable<void> App::Impl::signal_loop() {
  for (;;) {
    boost::system::error_code ec;
    const int sig = co_await signals.async_wait(asio::redirect_error(use_awaitable, ec));
    if (ec) co_return;
    if (sig == SIGHUP) {
      if (config.config_file.empty()) {
        spdlog::info("SIGHUP: no config file to reload");
        continue;
      }
      try {
        const Config fresh = load_config_file(config.config_file);
        if (fresh.log_level != config.log_level) {
          set_log_level(fresh.log_level);
          config.log_level = fresh.log_level;
        }
        config.max_subscribe_rate_hz = fresh.max_subscribe_rate_hz;
        spdlog::info("SIGHUP: reloaded {}: log level {}, api.max_subscribe_rate_hz {}; other settings "
                     "take effect at the next start", config.config_file, config.log_level,
                     config.max_subscribe_rate_hz);
      } catch (const std::exception& e) {
        spdlog::error("SIGHUP: keeping the running configuration: {}", e.what());
      }
      continue;
    }
    co_await shutdown(sig == SIGTERM ? "SIGTERM" : "SIGINT");
    co_return;
  }
}

awaitable<void> App::Impl::shutdown(const char* why) {
  if (stopping) co_return;
  stopping = true;
  spdlog::info("{}: stopping", why);
  notifier.stopping(fmt::format("stopping ({})", why));
  for (auto& a : acceptors) {
    boost::system::error_code ec;
    a->close(ec);
  }
  const auto st = tt->status();
  if (st.activity == Activity::kTracing || st.activity == Activity::kReplaying || st.activity == Activity::kHoming) {
    spdlog::info("stopping the running {} safely (retreat)", st.activity == Activity::kTracing ? "trace" : "motion");
    TrackerCommand c;
    c.kind = TrackerCommand::Kind::kShutdown;
    (void)co_await command(c);
    const auto deadline = std::chrono::steady_clock::now() +
                          std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                              std::chrono::duration<double>(config.shutdown_timeout_s));
    asio::steady_timer t(io);
    for (;;) {
      const auto s = tt->status();
      if (s.activity == Activity::kIdle || s.activity == Activity::kFault) {
        spdlog::info("safe stop done ({})", tracker::to_string(s.phase));
        break;
      }
      if (std::chrono::steady_clock::now() > deadline) {
        spdlog::error("safe stop did not finish in {} s (phase {}); stopping anyway", config.shutdown_timeout_s,
                      tracker::to_string(s.phase));
        exit_code = 1;
        break;
      }
      t.expires_after(5ms);
      co_await t.async_wait(use_awaitable);
    }
  }
  finished = true;
  for (auto& [id, s] : std::map(sessions)) s->close();
  signals.cancel();
  pump_timer.cancel();
  watchdog_timer.cancel();
  device_timer.cancel();
  stall_timer.cancel();
  for (auto& [id, p] : pending) p->timer.cancel();
}

// ---------------------------------------------------------------------------------------------
// Requests

awaitable<std::optional<CommandReply>> App::Impl::command(TrackerCommand c) {
  c.id = next_command++;
  auto p = std::make_shared<Pending>(io);
  if (!tt->send(c)) co_return std::nullopt;
  pending[c.id] = p;
  p->timer.expires_after(5s);
  boost::system::error_code ec;
  co_await p->timer.async_wait(asio::redirect_error(use_awaitable, ec));
  pending.erase(c.id);
  if (!p->done) co_return std::nullopt;
  co_return p->reply;
}

bool App::Impl::need_lease(Session& s, v1::Response& r, const char* what) {
  if (lease_holder == s.id()) return true;
  set_error(r, v1::Error::NOT_LEASE_HOLDER, "",
            lease_holder == 0 ? fmt::format("{} needs the control lease: send AcquireControl first", what)
                              : fmt::format("{} needs the control lease, which client {} holds", what, lease_holder));
  return false;
}

void App::Impl::fill_status_for(Session& s, v1::Status& out) {
  const StatusSnapshot snap = tt->status();
  fill_status(snap, config.period_s, tt->options().sim_speed, out);
  out.set_backend(backend.backend->name());
  out.set_uptime_s(std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count());
  out.set_connected_clients(static_cast<std::uint32_t>(sessions.size()));
  out.set_lease_held(lease_holder != 0);
  out.set_you_hold_control(lease_holder == s.id());
  out.set_points_stored(writer->committed(snap.contour_id));
  // A device fault reaches the status with what the driver says (the tracker thread only
  // knows that the arm or the sensor is not ok).
  // While idle the tracker has no fault of its own: the device's shows (FAULT_ARM for the arm,
  // FAULT_SENSOR_RANGE for a saturated force table, else FAULT_SENSOR_STALE) until it recovers
  // or ResetFault resets it.
  if (const std::string dev = device_faults(); !dev.empty()) {
    if (out.fault() == v1::FAULT_NONE) {
      const bool arm_down = backend.backend->arm().state() != drivers::DeviceState::kActive;
      const bool saturated = backend.backend->force_sensor().last_error().find("saturated") != std::string::npos;
      out.set_fault(arm_down ? v1::FAULT_ARM : saturated ? v1::FAULT_SENSOR_RANGE : v1::FAULT_SENSOR_STALE);
      out.set_fault_message(dev);
    } else {
      const std::string& tracker_text = out.fault_message();
      out.set_fault_message(tracker_text.empty() ? dev : tracker_text + " [" + dev + "]");
    }
  }
}

std::string App::Impl::device_faults() const {
  std::string s;
  auto add = [&s](const drivers::Device& d, const char* role, const std::string& what) {
    const auto st = d.state();
    if (st == drivers::DeviceState::kActive) return;
    std::string text = d.last_error();
    if (text.empty()) text = fmt::format("state {}", drivers::to_string(st));
    s += fmt::format("{}{} ({}): {}", s.empty() ? "" : "; ", role, what, text);
  };
  add(backend.backend->arm(), "arm", backend.arm_description.empty() ? backend.backend->name() + " arm" : backend.arm_description);
  add(backend.backend->force_sensor(), "force table",
      backend.force_description.empty() ? backend.backend->name() + " force table" : backend.force_description);
  return s;
}

awaitable<void> App::Impl::device_monitor_loop() {
  while (!finished) {
    const std::string now = device_faults();
    if (now != last_device_faults) {
      if (!now.empty()) spdlog::error("device fault: {}", now);
      else spdlog::info("devices ok again ({} arm and force table active)", backend.backend->name());
      last_device_faults = now;
    }
    device_timer.expires_after(50ms);
    boost::system::error_code ec;
    co_await device_timer.async_wait(asio::redirect_error(use_awaitable, ec));
  }
}

awaitable<void> App::Impl::reset_fault(v1::Response& r) {
  // The devices first (a Dynamixel REBOOT and bring-up takes most of a second: run it off the
  // I/O thread and poll), then the tracker's own fault.
  std::string device_report;
  const bool arm_fault = backend.backend->arm().state() == drivers::DeviceState::kFault;
  const bool force_fault = backend.backend->force_sensor().state() == drivers::DeviceState::kFault;
  if (arm_fault || force_fault) {
    auto job = std::async(std::launch::async, [this, arm_fault, force_fault] {
      std::string report;
      auto reset_one = [&report](drivers::Device& d, const char* role) {
        const auto ec = d.reset();
        const std::string line = ec ? fmt::format("{} reset failed: {} ({})", role, ec.message(), d.last_error())
                                    : fmt::format("{} reset: {}", role, drivers::to_string(d.state()));
        if (ec) spdlog::error("ResetFault: {}", line);
        else spdlog::info("ResetFault: {}", line);
        report += (report.empty() ? "" : "; ") + line;
      };
      if (arm_fault) reset_one(backend.backend->arm(), "arm");
      if (force_fault) reset_one(backend.backend->force_sensor(), "force table");
      return report;
    });
    asio::steady_timer t(io);
    while (job.wait_for(0s) != std::future_status::ready) {
      t.expires_after(5ms);
      boost::system::error_code ec;
      co_await t.async_wait(asio::redirect_error(use_awaitable, ec));
    }
    device_report = job.get();
  }
  TrackerCommand c;
  c.kind = TrackerCommand::Kind::kResetFault;
  const auto reply = co_await command(c);
  if (!reply) {
    set_error(r, v1::Error::UNAVAILABLE, "", "ResetFault: the tracker thread did not answer");
  } else if (!reply->ok && device_report.empty()) {
    set_error(r, v1::Error::BUSY, "", fmt::format("ResetFault: {}", reply->message));
  } else if (device_report.find("failed") != std::string::npos) {
    set_error(r, v1::Error::UNAVAILABLE, "", fmt::format("ResetFault: {}", device_report));
  } else {
    r.mutable_ack()->set_message(device_report.empty() ? std::string(reply->message)
                                                       : device_report + "; tracker: " + reply->message);
  }
}

void App::Impl::fill_config(v1::Config& out) {
  out.set_version(CONTOURD_VERSION);
  out.set_toml(config.to_toml());
  for (const auto& a : config.listen) out.add_listen(a.to_string());
  out.set_backend(backend.backend->name());
  out.set_object(backend.object_path);
  out.set_period_s(config.period_s);
  out.set_db_path(config.db_path);
  out.set_max_frame_bytes(config.max_frame_bytes);
  out.set_max_subscribe_rate_hz(config.max_subscribe_rate_hz);
  auto& dp = *out.mutable_default_params();
  for (const auto& [k, v] : params_to_map(config.params)) dp[k] = v;
  out.set_default_mode(to_proto(config.params.mode));
  out.set_default_direction(to_proto(config.params.direction));
  out.set_joint_count(static_cast<std::uint32_t>(kin.joint_count()));
}

awaitable<void> App::Impl::simple_command(TrackerCommand::Kind kind, v1::Response& r, const char* what) {
  TrackerCommand c;
  c.kind = kind;
  const auto reply = co_await command(c);
  if (!reply) {
    set_error(r, v1::Error::UNAVAILABLE, "", fmt::format("{}: the tracker thread did not answer", what));
  } else if (!reply->ok) {
    set_error(r, v1::Error::BUSY, "", fmt::format("{}: {}", what, reply->message));
  } else {
    r.mutable_ack()->set_message(reply->message);
  }
}

awaitable<void> App::Impl::start_trace(Session& s, const v1::StartTrace& m, v1::Response& r) {
  (void)s;
  tracker::TrackerParams p = config.params;
  if (m.mode() == v1::TRACE_MODE_STEPWISE) p.mode = tracker::Mode::kStepwise;
  else if (m.mode() == v1::TRACE_MODE_CONTINUOUS) p.mode = tracker::Mode::kContinuous;
  else if (m.mode() != v1::TRACE_MODE_UNSPECIFIED) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "start_trace.mode", fmt::format("unknown mode {}", static_cast<int>(m.mode())));
    co_return;
  }
  if (m.direction() == v1::DIRECTION_CW) p.direction = tracker::Direction::kCw;
  else if (m.direction() == v1::DIRECTION_CCW) p.direction = tracker::Direction::kCcw;
  else if (m.direction() != v1::DIRECTION_UNSPECIFIED) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "start_trace.direction",
              fmt::format("unknown direction {}", static_cast<int>(m.direction())));
    co_return;
  }
  // Overrides, in name order so the first bad one reported is deterministic.
  const std::map<std::string, double> overrides(m.params().begin(), m.params().end());
  for (const auto& [name, value] : overrides) {
    const std::string err = set_param(p, name, value);
    if (!err.empty()) {
      set_error(r, v1::Error::INVALID_ARGUMENT, "start_trace.params." + name, err);
      co_return;
    }
  }
  if (const auto issues = tracker::validate(p, kin); !issues.empty()) {
    std::string msg;
    for (const auto& i : issues) msg += (msg.empty() ? "" : "; ") + i.parameter + ": " + i.message;
    set_error(r, v1::Error::INVALID_ARGUMENT, "start_trace.params." + issues.front().parameter, msg);
    co_return;
  }
  if (m.has_start_x_mm() != m.has_start_y_mm()) {
    set_error(r, v1::Error::INVALID_ARGUMENT, m.has_start_x_mm() ? "start_trace.start_y_mm" : "start_trace.start_x_mm",
              "give both start_x_mm and start_y_mm, or neither");
    co_return;
  }
  tracker::TraceRequest req;
  const double x_mm = m.has_start_x_mm() ? m.start_x_mm() : config.start_x_mm;
  const double y_mm = m.has_start_y_mm() ? m.start_y_mm() : config.start_y_mm;
  if (!std::isfinite(x_mm) || !std::isfinite(y_mm)) {
    set_error(r, v1::Error::INVALID_ARGUMENT, std::isfinite(x_mm) ? "start_trace.start_y_mm" : "start_trace.start_x_mm",
              "start point must be finite");
    co_return;
  }
  req.start_m = {x_mm * 1e-3, y_mm * 1e-3};
  tracker::JointVector q;
  if (!kin.inverse({req.start_m.x, req.start_m.y, p.tracing_height_m}, kin.spec().home_rad, q)) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "start_trace.start_x_mm",
              fmt::format("start point ({:.1f}, {:.1f}) mm is not reachable at the tracing height {:.1f} mm",
                          x_mm, y_mm, p.tracing_height_m * 1e3));
    co_return;
  }
  if (m.has_heading_deg()) {
    if (!std::isfinite(m.heading_deg())) {
      set_error(r, v1::Error::INVALID_ARGUMENT, "start_trace.heading_deg", "heading must be finite");
      co_return;
    }
    req.heading_rad = m.heading_deg() * M_PI / 180.0;
  } else if (config.heading_deg) {
    req.heading_rad = *config.heading_deg * M_PI / 180.0;
  } else {
    req.heading_rad = (req.start_m.norm() > 1e-9) ? std::atan2(-req.start_m.y, -req.start_m.x) + 0.0 : 0.0;  // + 0.0: no "-0 deg"
  }
  // No start point given: the part may lie anywhere on the table, so search the reachable area
  // (unless the configuration says to use the default start point as one approach line).
  // The raster is TraceRequest's default (the reachable area, lines 15 mm apart).
  req.search = m.search() || (!m.has_start_x_mm() && config.search_without_start);
  if (stopping) {
    set_error(r, v1::Error::UNAVAILABLE, "", "contourd is stopping");
    co_return;
  }
  if (const auto st = tt->status(); st.activity != Activity::kIdle) {
    set_error(r, v1::Error::BUSY, "",
              fmt::format("the tracker is busy ({}); Abort or ResetFault first", tracker::to_string(st.phase)));
    co_return;
  }
  std::unique_ptr<tracker::Tracker> fresh;
  try {
    fresh = std::make_unique<tracker::Tracker>(kin, p);
  } catch (const std::invalid_argument& e) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "start_trace.params", e.what());
    co_return;
  }
  ContourMeta meta;
  meta.name = m.name().empty() ? now_name() : m.name();
  meta.created_unix_ms = std::chrono::duration_cast<std::chrono::milliseconds>(
                             std::chrono::system_clock::now().time_since_epoch()).count();
  meta.params = p;
  meta.start_x_m = req.start_m.x;
  meta.start_y_m = req.start_m.y;
  meta.heading_rad = req.heading_rad;
  meta.backend = backend.backend->name();
  meta.object = backend.object_name;
  meta.joint_count = static_cast<std::uint32_t>(kin.joint_count());
  std::int64_t id = 0;
  try {
    id = store->create_contour(meta);
  } catch (const std::exception& e) {
    set_error(r, v1::Error::INTERNAL, "", fmt::format("store: {}", e.what()));
    co_return;
  }
  TrackerCommand c;
  c.kind = TrackerCommand::Kind::kStartTrace;
  c.fresh = fresh.release();
  c.request = req;
  c.contour_id = id;
  const auto reply = co_await command(c);
  if (!reply) {
    // The command may still be taken later: keep the contour row so its points have a home
    // (the tracker thread ends it, or the next start marks it interrupted).
    set_error(r, v1::Error::UNAVAILABLE, "",
              fmt::format("the tracker thread did not answer in time; contour {} may still start", id));
    co_return;
  }
  if (!reply->ok) {
    try {
      store->remove(id);
    } catch (const std::exception&) {
    }
    set_error(r, v1::Error::BUSY, "", reply->message);
    co_return;
  }
  spdlog::info("contour {} '{}': trace started ({}, {}, start ({:.1f}, {:.1f}) mm, heading {:.1f} deg)", id,
               meta.name, to_string(p.mode), to_string(p.direction), x_mm, y_mm, req.heading_rad * 180.0 / M_PI);
  auto* ok = r.mutable_trace_started();
  ok->set_contour_id(static_cast<std::uint64_t>(id));
  ok->set_name(meta.name);
}

awaitable<void> App::Impl::start_replay(Session& s, const v1::StartReplay& m, v1::Response& r) {
  (void)s;
  const double scale = m.speed_scale() == 0.0 ? 1.0 : m.speed_scale();
  if (!(scale > 0.0 && scale <= 1.0)) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "start_replay.speed_scale",
              fmt::format("speed_scale must be in (0, 1], got {}", m.speed_scale()));
    co_return;
  }
  if (!std::isfinite(m.normal_offset_mm()) || m.normal_offset_mm() < 0.0 || m.normal_offset_mm() > 50.0) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "start_replay.normal_offset_mm",
              fmt::format("normal_offset_mm must be in 0..50, got {}", m.normal_offset_mm()));
    co_return;
  }
  const auto meta = store->get(static_cast<std::int64_t>(m.contour_id()));
  if (!meta) {
    set_error(r, v1::Error::NOT_FOUND, "start_replay.contour_id", fmt::format("no contour {}", m.contour_id()));
    co_return;
  }
  if (meta->in_progress || !meta->closed) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "start_replay.contour_id",
              fmt::format("contour {} is {}: only closed contours can be replayed", m.contour_id(),
                          meta->in_progress ? "still being recorded" : "not closed"));
    co_return;
  }
  if (const auto st = tt->status(); st.activity != Activity::kIdle || stopping) {
    set_error(r, stopping ? v1::Error::UNAVAILABLE : v1::Error::BUSY, "",
              fmt::format("the tracker is busy ({})", tracker::to_string(st.phase)));
    co_return;
  }
  tracker::ReplayOptions o;
  o.speed_scale = scale;
  o.normal_offset_m = m.normal_offset_mm() * 1e-3;
  o.tracing_height_m = meta->params.tracing_height_m;
  o.tip_radius_m = kin.spec().tip_radius_m;
  o.f_abort_n = meta->params.f_jam_n;
  std::unique_ptr<tracker::ReplayPlan> next;
  try {
    const auto points = store->points(meta->id, 0, meta->point_count + 1);
    next = std::make_unique<tracker::ReplayPlan>(tracker::plan_replay(points, kin, o, config.period_s));
  } catch (const std::invalid_argument& e) {
    set_error(r, v1::Error::INVALID_ARGUMENT, "start_replay", e.what());
    co_return;
  } catch (const std::exception& e) {
    set_error(r, v1::Error::INTERNAL, "", e.what());
    co_return;
  }
  TrackerCommand c;
  c.kind = TrackerCommand::Kind::kStartReplay;
  c.plan = next.get();
  const auto reply = co_await command(c);
  if (!reply) {
    // The tracker may still pick the plan up: keep it alive for good.
    (void)next.release();
    set_error(r, v1::Error::UNAVAILABLE, "", "the tracker thread did not answer");
    co_return;
  }
  if (!reply->ok) {
    set_error(r, v1::Error::BUSY, "", reply->message);
    co_return;
  }
  plan = std::move(next);  // the previous plan is no longer in use: the tracker was idle
  spdlog::info("replay of contour {} started: {:.1f} mm in {:.2f} s", meta->id, plan->path_length_m * 1e3,
               plan->duration_s);
  auto* ok = r.mutable_replay_started();
  ok->set_contour_id(static_cast<std::uint64_t>(meta->id));
  ok->set_duration_s(plan->duration_s);
  ok->set_path_length_mm(plan->path_length_m * 1e3);
}

awaitable<void> App::Impl::handle(Session& s, const v1::Request& req) {
  v1::ServerMessage msg;
  v1::Response& r = *msg.mutable_response();
  r.set_request_id(req.request_id());
  using B = v1::Request::BodyCase;
  try {
    switch (req.body_case()) {
      case B::kGetStatus:
        fill_status_for(s, *r.mutable_status());
        break;
      case B::kSubscribe: {
        const double rate = req.subscribe().rate_hz();
        if (!(rate >= 0.1 && rate <= config.max_subscribe_rate_hz)) {
          set_error(r, v1::Error::INVALID_ARGUMENT, "subscribe.rate_hz",
                    fmt::format("rate_hz must be in 0.1..{}, got {}", config.max_subscribe_rate_hz, rate));
          break;
        }
        s.subscribe(rate, req.subscribe().events());
        r.mutable_subscribed()->set_rate_hz(rate);
        break;
      }
      case B::kUnsubscribe:
        s.unsubscribe();
        r.mutable_ack()->set_message("unsubscribed");
        break;
      case B::kStartTrace:
        if (need_lease(s, r, "StartTrace")) co_await start_trace(s, req.start_trace(), r);
        break;
      case B::kAbort:
        if (need_lease(s, r, "Abort")) co_await simple_command(TrackerCommand::Kind::kAbort, r, "Abort");
        break;
      case B::kEstop:
        spdlog::warn("client {}: EMERGENCY STOP", s.id());
        co_await simple_command(TrackerCommand::Kind::kEStop, r, "EStop");
        break;
      case B::kResetFault:
        if (need_lease(s, r, "ResetFault")) co_await reset_fault(r);
        break;
      case B::kHome:
        if (!need_lease(s, r, "Home")) break;
        if (stopping) {
          set_error(r, v1::Error::UNAVAILABLE, "", "contourd is stopping");
          break;
        }
        co_await simple_command(TrackerCommand::Kind::kHome, r, "Home");
        break;
      case B::kAcquireControl:
        if (lease_holder != 0 && lease_holder != s.id()) {
          set_error(r, v1::Error::LEASE_HELD, "", fmt::format("client {} holds the control lease", lease_holder));
          break;
        }
        if (lease_holder != s.id()) spdlog::info("client {} ({}) acquired the control lease", s.id(), s.peer());
        lease_holder = s.id();
        r.mutable_control()->set_holder(true);
        r.mutable_control()->set_session_id(s.id());
        break;
      case B::kReleaseControl:
        if (lease_holder == s.id()) {
          lease_holder = 0;
          spdlog::info("client {} released the control lease", s.id());
        }
        r.mutable_control()->set_holder(false);
        r.mutable_control()->set_session_id(s.id());
        break;
      case B::kListContours: {
        const auto& m = req.list_contours();
        const std::uint32_t limit = m.limit() == 0 ? 100 : m.limit();
        if (limit > kMaxContoursPage) {
          set_error(r, v1::Error::INVALID_ARGUMENT, "list_contours.limit",
                    fmt::format("limit must be at most {}, got {}", kMaxContoursPage, m.limit()));
          break;
        }
        auto* out = r.mutable_contours();
        for (const auto& c : store->list(m.offset(), limit)) fill_info(c, *out->add_contours());
        out->set_total(store->count());
        break;
      }
      case B::kGetContour: {
        const auto& m = req.get_contour();
        const std::uint32_t limit = m.limit() == 0 ? 1000 : m.limit();
        if (limit > kMaxPointsPage) {
          set_error(r, v1::Error::INVALID_ARGUMENT, "get_contour.limit",
                    fmt::format("limit must be at most {}, got {}", kMaxPointsPage, m.limit()));
          break;
        }
        const auto meta = store->get(static_cast<std::int64_t>(m.id()));
        if (!meta) {
          set_error(r, v1::Error::NOT_FOUND, "get_contour.id", fmt::format("no contour {}", m.id()));
          break;
        }
        auto* out = r.mutable_contour();
        fill_info(*meta, *out->mutable_info());
        const auto pts = store->points(meta->id, m.offset(), limit + 1);
        const std::size_t n = std::min<std::size_t>(pts.size(), limit);
        for (std::size_t i = 0; i < n; ++i) fill_point(pts[i], *out->add_points());
        out->set_offset(m.offset());
        out->set_more(pts.size() > limit);
        break;
      }
      case B::kDeleteContour: {
        const auto id = static_cast<std::int64_t>(req.delete_contour().id());
        const auto meta = store->get(id);
        if (!meta) {
          set_error(r, v1::Error::NOT_FOUND, "delete_contour.id", fmt::format("no contour {}", id));
          break;
        }
        if (meta->in_progress) {
          set_error(r, v1::Error::BUSY, "delete_contour.id", fmt::format("contour {} is being recorded", id));
          break;
        }
        store->remove(id);
        spdlog::info("client {} deleted contour {}", s.id(), id);
        r.mutable_ack()->set_message(fmt::format("contour {} deleted", id));
        break;
      }
      case B::kStartReplay:
        if (need_lease(s, r, "StartReplay")) co_await start_replay(s, req.start_replay(), r);
        break;
      case B::kGetConfig:
        fill_config(*r.mutable_config());
        break;
      case B::BODY_NOT_SET:
      default:
        spdlog::warn("client {}: request {} has no body this server knows", s.id(), req.request_id());
        set_error(r, v1::Error::UNKNOWN_REQUEST, "body",
                  "the request has no body, or a request type this server does not know "
                  "(contour.v1.Request fields 10..24)");
        break;
    }
  } catch (const std::exception& e) {
    spdlog::error("client {}: request {}: {}", s.id(), req.request_id(), e.what());
    r.clear_body();
    set_error(r, v1::Error::INTERNAL, "", e.what());
  }
  s.send(msg);
}

// ---------------------------------------------------------------------------------------------

App::App(Config config) : impl_(std::make_unique<Impl>(std::move(config))) {}
App::~App() = default;

int App::run() {
  Impl& a = *impl_;
  for (const auto& w : a.tt->start()) spdlog::warn("{}", w);
  spdlog::info("tracker thread running: period {} ms{}", a.config.period_s * 1e3,
               a.backend.backend->lockstep()
                   ? (a.tt->options().sim_speed <= 0.0 ? ", lock-step, as fast as possible"
                                                       : fmt::format(", lock-step, {}x real time", a.tt->options().sim_speed))
                   : std::string());
  for (std::size_t i = 0; i < a.acceptors.size(); ++i) {
    const bool unix_socket = a.acceptors[i]->local_endpoint().protocol().family() == AF_UNIX;
    asio::co_spawn(a.io, a.accept_loop(*a.acceptors[i], unix_socket), asio::detached);
  }
  asio::co_spawn(a.io, a.pump_loop(), asio::detached);
  asio::co_spawn(a.io, a.watchdog_loop(), asio::detached);
  asio::co_spawn(a.io, a.device_monitor_loop(), asio::detached);
  asio::co_spawn(a.io, a.signal_loop(), asio::detached);
  if (const char* stall = std::getenv("CONTOURD_DEBUG_STALL_TRACKER"); stall != nullptr && *stall != '\0') {
    // Test hook: "AFTER_S:FOR_S" stalls the tracker thread once.
    double after_s = 0.0, for_s = 0.0;
    if (std::sscanf(stall, "%lf:%lf", &after_s, &for_s) == 2 && for_s > 0.0) {
      spdlog::warn("debug: the tracker thread will stall for {} s after {} s", for_s, after_s);
      a.stall_timer.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
          std::chrono::duration<double>(after_s)));
      a.stall_timer.async_wait([&a, for_s](boost::system::error_code ec) {
        if (!ec) a.tt->debug_stall(for_s);
      });
    }
  }
  std::string where;
  for (const auto& l : a.config.listen) where += (where.empty() ? "" : ", ") + l.to_string();
  a.notifier.ready(fmt::format("ready: {} backend, listening on {}", a.backend.backend->name(), where));
  spdlog::info("contourd {} ready: listening on {}", CONTOURD_VERSION, where);
  a.io.run();
  a.tt->stop();
  a.writer->stop();
  if (const auto err = a.writer->last_error(); !err.empty()) spdlog::error("store: last error: {}", err);
  spdlog::info("stopped");
  return a.exit_code;
}

}  // namespace contourd::daemon
