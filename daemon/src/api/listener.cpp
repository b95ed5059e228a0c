// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include "contourd/daemon/api/listener.hpp"

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <boost/asio/co_spawn.hpp>
#include <boost/asio/detached.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/local/stream_protocol.hpp>
#include <boost/asio/redirect_error.hpp>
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

Listener::Listener(asio::io_context& io, const ApiConfig& config, RequestSink& sink,
                   Sessions& sessions, Lease& lease)
    : io_(io), config_(config), sink_(sink), sessions_(sessions), lease_(lease) {
  for (const auto& a : config_.listen) {
    if (a.kind == ListenAddress::Kind::kUnix)
      listen_unix(a);
    else
      listen_tcp(a);
  }
}

Listener::~Listener() {
  for (const auto& p : unix_paths_) ::unlink(p.c_str());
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
    if (!addr.is_loopback())
      throw std::runtime_error(
          fmt::format("listen {}: not a loopback address; remote access needs TLS, which "
                      "this contourd does not have",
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
    spdlog::info("listening on {}", a.to_string());
  }
}

awaitable<void> Listener::accept_loop(Acceptor& acceptor, bool unix_socket) {
  for (;;) {
    boost::system::error_code ec;
    Socket sock = co_await acceptor.async_accept(asio::redirect_error(use_awaitable, ec));
    if (ec) {
      if (ec == asio::error::operation_aborted || closed_) co_return;
      spdlog::warn("accept: {}", ec.message());
      continue;
    }
    if (closed_) continue;
    std::string peer = unix_socket ? "unix" : "tcp";
    if (unix_socket) {
      ucred cred{};
      socklen_t len = sizeof cred;
      if (::getsockopt(sock.native_handle(), SOL_SOCKET, SO_PEERCRED, &cred, &len) == 0)
        peer = fmt::format("unix pid {} uid {}", cred.pid, cred.uid);
    } else {
      sock.set_option(asio::ip::tcp::no_delay(true), ec);
    }
    if (sessions_.size() >= config_.max_clients) {
      spdlog::warn("refusing a client ({}): {} clients connected (api.max_clients)", peer,
                   sessions_.size());
      v1::ServerMessage m;
      set_error(*m.mutable_response(), v1::Error::UNAVAILABLE, "",
                fmt::format("too many clients ({}); try again later", config_.max_clients));
      const std::string f = wire::encode_frame(m);
      (void)::send(sock.native_handle(), f.data(), f.size(), MSG_DONTWAIT | MSG_NOSIGNAL);
      sock.close(ec);
      continue;
    }
    ConnectionAuth who = capture_peer(sock.native_handle(), unix_socket);
    const std::uint64_t id = next_session_++;
    auto s =
        std::make_shared<Session>(io_, sink_, std::move(sock), id, peer, config_.max_frame_bytes,
                                  [this](Session& done) { finished(done); });
    s->auth() = std::move(who);
    sessions_.add(s);
    spdlog::info("client {} connected ({}); {} connected", id, peer, sessions_.size());
    s->start();
  }
}

void Listener::finished(Session& s) {
  if (lease_.disconnected(s.id()))
    spdlog::info(
        "client {} disconnected holding the control lease: {}", s.id(),
        lease_.orphaned() ? "kept for its session token while its motion runs" : "lease released");
  sessions_.remove(s.id());
  spdlog::info("client {} disconnected; {} connected", s.id(), sessions_.size());
}

}  // namespace contourd::daemon::api
