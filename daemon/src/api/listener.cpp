// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include "contourd/daemon/api/listener.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <fmt/format.h>
#include <netinet/in.h>
#include <spdlog/spdlog.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <boost/asio/co_spawn.hpp>
#include <boost/asio/detached.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/local/stream_protocol.hpp>
#include <boost/asio/redirect_error.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <stdexcept>

#include "contour/v1/framing.hpp"
#include "contourd/daemon/api_convert.hpp"

namespace contourd::daemon::api {

namespace asio = boost::asio;
namespace v1 = contour::v1;
using asio::awaitable;
using asio::use_awaitable;
using Proto = asio::generic::stream_protocol;

namespace {

std::string out_of_fds_frame() {
  v1::ServerMessage m;
  set_error(*m.mutable_response(), v1::Error::UNAVAILABLE, "",
            "contourd is out of file descriptors (EMFILE/ENFILE); try again later, or raise "
            "LimitNOFILE");
  return wire::encode_frame(m);
}

}  // namespace

Listener::Listener(asio::io_context& io, const ApiConfig& config, const IoConfig& io_config,
                   RequestSink& sink, Sessions& sessions, Lease& lease, asio::ssl::context* tls)
    : io_(io),
      config_(config),
      io_config_(io_config),
      sink_(sink),
      sessions_(sessions),
      lease_(lease),
      tls_(tls),
      handshake_log_(io_config.log_interval_s),
      spare_fd_(::open("/dev/null", O_RDONLY | O_CLOEXEC)),
      out_of_fds_frame_(out_of_fds_frame()) {
  for (const auto& a : config_.listen) {
    if (a.kind == ListenAddress::Kind::kUnix)
      listen_unix(a);
    else
      listen_tcp(a);
  }
}

Listener::~Listener() {
  for (const auto& p : unix_paths_) ::unlink(p.c_str());
  if (spare_fd_ >= 0) ::close(spare_fd_);
}

void Listener::start() {
  for (auto& acceptor : acceptors_) {
    const bool unix_socket = acceptor->local_endpoint().protocol().family() == AF_UNIX;
    asio::co_spawn(io_, accept_loop(*acceptor, unix_socket), asio::detached);
  }
}

void Listener::close() {
  closed_ = true;
  for (auto& a : acceptors_) {
    boost::system::error_code ec;
    a->close(ec);
  }
}

void Listener::listen_unix(const ListenAddress& a) {
  namespace fs = std::filesystem;
  const fs::path path(a.path);
  std::error_code fs_ec;
  if (path.has_parent_path()) fs::create_directories(path.parent_path(), fs_ec);
  boost::system::error_code ec;
  struct stat st {};
  if (::lstat(a.path.c_str(), &st) == 0) {
    if (!S_ISSOCK(st.st_mode))
      throw std::runtime_error(fmt::format(
          "listen {}: {} exists and is not a socket; not replacing it", a.to_string(), a.path));
    // A socket file: is anybody listening on it?
    const int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_un sa{};
    sa.sun_family = AF_UNIX;
    std::strncpy(sa.sun_path, a.path.c_str(), sizeof sa.sun_path - 1);
    const int r = ::connect(fd, reinterpret_cast<sockaddr*>(&sa), sizeof sa);
    const int err = errno;
    ::close(fd);
    if (r == 0)
      throw std::runtime_error(
          fmt::format("listen {}: another process is listening on {} (is contourd "
                      "already running?)",
                      a.to_string(), a.path));
    if (err != ECONNREFUSED && err != ENOENT)
      throw std::runtime_error(fmt::format("listen {}: cannot check the existing socket {}: {}",
                                           a.to_string(), a.path, std::strerror(err)));
    spdlog::info("removing stale socket {} (nobody listens on it)", a.path);
    ::unlink(a.path.c_str());
  }
  auto acc = std::make_unique<Acceptor>(io_);
  const Proto::endpoint ep{asio::local::stream_protocol::endpoint(a.path)};
  acc->open(ep.protocol());
  const mode_t old_mask = ::umask(static_cast<mode_t>(0777 & ~config_.socket_mode));
  acc->bind(ep, ec);
  ::umask(old_mask);
  if (ec) throw std::runtime_error(fmt::format("listen {}: bind: {}", a.to_string(), ec.message()));
  ::chmod(a.path.c_str(), static_cast<mode_t>(config_.socket_mode));
  acc->listen(asio::socket_base::max_listen_connections);
  unix_paths_.push_back(a.path);
  acceptors_.push_back(std::move(acc));
  spdlog::info("listening on {} (mode {:04o})", a.to_string(), config_.socket_mode);
}

void Listener::listen_tcp(const ListenAddress& a) {
  std::vector<asio::ip::address> addrs;
  if (a.host == "localhost")
    addrs = {asio::ip::make_address("127.0.0.1")};
  else
    addrs = {asio::ip::make_address(a.host)};
  for (const auto& addr : addrs) {
    if (!addr.is_loopback() && tls_ == nullptr)
      throw std::runtime_error(
          fmt::format("listen {}: not a loopback address; remote access needs TLS: set [tls] "
                      "cert_file and key_file (--tls-cert-file, --tls-key-file)",
                      a.to_string()));
    auto acc = std::make_unique<Acceptor>(io_);
    const Proto::endpoint ep{asio::ip::tcp::endpoint(addr, a.port)};
    acc->open(ep.protocol());
    acc->set_option(asio::socket_base::reuse_address(true));
    boost::system::error_code ec;
    acc->bind(ep, ec);
    if (ec)
      throw std::runtime_error(fmt::format("listen {}: bind: {}", a.to_string(), ec.message()));
    acc->listen(asio::socket_base::max_listen_connections);
    acceptors_.push_back(std::move(acc));
    spdlog::info("listening on {}{}", a.to_string(), tls_ == nullptr ? "" : " (TLS)");
  }
}

long Listener::peer_uid(Socket& sock, bool unix_socket, std::string& peer) {
  peer = unix_socket ? "unix" : "tcp";
  if (!unix_socket) {
    boost::system::error_code ec;
    sock.set_option(asio::ip::tcp::no_delay(true), ec);
    sockaddr_storage sa{};
    socklen_t len = sizeof sa;
    std::array<char, INET6_ADDRSTRLEN> host{};
    if (::getpeername(sock.native_handle(), reinterpret_cast<sockaddr*>(&sa), &len) == 0) {
      if (sa.ss_family == AF_INET) {
        const auto* in = reinterpret_cast<const sockaddr_in*>(&sa);
        if (::inet_ntop(AF_INET, &in->sin_addr, host.data(), host.size()) != nullptr)
          peer = fmt::format("tcp {}:{}", host.data(), ntohs(in->sin_port));
      } else if (sa.ss_family == AF_INET6) {
        const auto* in6 = reinterpret_cast<const sockaddr_in6*>(&sa);
        if (::inet_ntop(AF_INET6, &in6->sin6_addr, host.data(), host.size()) != nullptr)
          peer = fmt::format("tcp [{}]:{}", host.data(), ntohs(in6->sin6_port));
      }
    }
    return -1;
  }
  ucred cred{};
  socklen_t len = sizeof cred;
  if (::getsockopt(sock.native_handle(), SOL_SOCKET, SO_PEERCRED, &cred, &len) != 0) return -2;
  peer = fmt::format("unix pid {} uid {}", cred.pid, cred.uid);
  return static_cast<long>(cred.uid);
}

void Listener::refuse_one_out_of_fds(Acceptor& acceptor, bool unix_socket) {
  if (spare_fd_ < 0) return;
  ::close(spare_fd_);
  spare_fd_ = -1;
  const int fd =
      ::accept4(acceptor.native_handle(), nullptr, nullptr, SOCK_CLOEXEC | SOCK_NONBLOCK);
  // A TLS client would read a plain frame as garbage: it is only closed.
  if (fd >= 0 && (unix_socket || tls_ == nullptr))
    (void)::send(fd, out_of_fds_frame_.data(), out_of_fds_frame_.size(),
                 MSG_DONTWAIT | MSG_NOSIGNAL);
  if (fd >= 0) ::close(fd);
  spare_fd_ = ::open("/dev/null", O_RDONLY | O_CLOEXEC);
}

awaitable<void> Listener::accept_loop(Acceptor& acceptor, bool unix_socket) {
  using namespace std::chrono_literals;
  asio::steady_timer backoff_timer(io_);
  double backoff_s = 0.0;
  std::uint64_t fd_failures = 0;
  for (;;) {
    boost::system::error_code ec;
    Socket sock = co_await acceptor.async_accept(asio::redirect_error(use_awaitable, ec));
    if (ec) {
      if (ec == asio::error::operation_aborted || closed_) co_return;
      const bool out_of_fds = ec == asio::error::no_descriptors ||
                              ec == boost::system::errc::too_many_files_open_in_system;
      if (!out_of_fds) {
        spdlog::warn("accept: {}", ec.message());
        continue;
      }
      // No spinning on a listen queue we cannot take from: pause, longer each time.
      backoff_s = backoff_s == 0.0 ? io_config_.accept_backoff_s : std::min(2.0, 2.0 * backoff_s);
      if (fd_failures++ == 0)
        spdlog::error("accept: {} ({} clients connected): pausing accepts, {} s at first",
                      ec.message(), sessions_.size(), backoff_s);
      refuse_one_out_of_fds(acceptor, unix_socket);
      backoff_timer.expires_after(std::chrono::duration_cast<asio::steady_timer::duration>(
          std::chrono::duration<double>(backoff_s)));
      co_await backoff_timer.async_wait(asio::redirect_error(use_awaitable, ec));
      if (closed_) co_return;
      continue;
    }
    if (fd_failures > 0) {
      spdlog::info("accept: descriptors available again after {} failed accepts", fd_failures);
      fd_failures = 0;
      backoff_s = 0.0;
    }
    if (closed_) continue;
    std::string peer;
    const long uid = peer_uid(sock, unix_socket, peer);
    const std::uint32_t of_uid = per_uid_.count(uid) ? per_uid_[uid] : 0;
    std::string reserve_why;
    if (full_slot_.size() >= config_.max_clients)
      reserve_why = fmt::format("{} clients connected, api.max_clients {}", full_slot_.size(),
                                config_.max_clients);
    else if (of_uid >= io_config_.max_clients_per_uid)
      reserve_why = fmt::format("{} clients of {} connected, io.max_clients_per_uid {}", of_uid,
                                uid >= 0 ? fmt::format("uid {}", uid) : std::string("TCP"),
                                io_config_.max_clients_per_uid);
    if (!reserve_why.empty() && reserve_.size() >= io_config_.reserve_slots) {
      // The newest connection is the one most likely to carry an e-stop: the oldest reserve
      // connection makes room.
      const std::uint64_t oldest = reserve_.front();
      reserve_.pop_front();
      if (auto s = sessions_.find(oldest)) {
        spdlog::info("client {}: reserve slot taken over by a new connection: closing", oldest);
        s->close();
      }
    }
    ConnectionAuth who = capture_peer(sock.native_handle(), unix_socket);
    const std::uint64_t id = next_session_++;
    const bool tls = !unix_socket && tls_ != nullptr;
    auto transport =
        tls ? Transport::tls(std::move(sock), *tls_) : Transport::plain(std::move(sock));
    auto s = std::make_shared<Session>(io_, sink_, std::move(transport), id, peer,
                                       config_.max_frame_bytes, io_config_,
                                       [this](Session& done) { finished(done); });
    s->auth() = std::move(who);
    s->set_handshake_log(handshake_log_);
    if (reserve_why.empty()) {
      ++per_uid_[uid];
      full_slot_[id] = uid;
      // A TLS client is logged once its handshake succeeded: a flood of failed ones is
      // counted at a rate limit instead.
      if (tls)
        spdlog::debug("client {} connected ({}); {} connected", id, peer, sessions_.size() + 1);
      else
        spdlog::info("client {} connected ({}); {} connected", id, peer, sessions_.size() + 1);
    } else {
      s->set_reserve(reserve_why);
      reserve_.push_back(id);
      spdlog::warn("client {} ({}) given a reserve slot ({}): EStop and GetStatus only", id, peer,
                   reserve_why);
    }
    sessions_.add(s);
    s->start();
  }
}

void Listener::finished(Session& s) {
  if (const auto it = full_slot_.find(s.id()); it != full_slot_.end()) {
    if (--per_uid_[it->second] == 0) per_uid_.erase(it->second);
    full_slot_.erase(it);
  }
  std::erase(reserve_, s.id());
  if (lease_.disconnected(s.id()))
    spdlog::info(
        "client {} disconnected holding the control lease: {}", s.id(),
        lease_.orphaned() ? "kept for its session token while its motion runs" : "lease released");
  sessions_.remove(s.id());
  if (s.established())
    spdlog::info("client {} disconnected; {} connected", s.id(), sessions_.size());
  else
    spdlog::debug("client {} disconnected; {} connected", s.id(), sessions_.size());
}

}  // namespace contourd::daemon::api
