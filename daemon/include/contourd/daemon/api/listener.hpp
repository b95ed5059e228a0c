#pragma once
// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
/// @file
/// The API's listeners: Unix sockets (a stale socket file is replaced, a live one refused; the
/// file gets api.socket_mode) and loopback-only TCP; the accept loops, which refuse clients
/// beyond api.max_clients with an UNAVAILABLE error and start a Session for each other one.

#include <boost/asio/awaitable.hpp>
#include <boost/asio/basic_socket_acceptor.hpp>
#include <boost/asio/generic/stream_protocol.hpp>
#include <boost/asio/io_context.hpp>
#include <memory>
#include <string>
#include <vector>

#include "contourd/daemon/api/lease.hpp"
#include "contourd/daemon/api/session.hpp"
#include "contourd/daemon/config.hpp"

namespace contourd::daemon::api {

class Listener {
 public:
  /// Binds every address of `config.listen`. All references must outlive this object.
  /// @throws std::runtime_error naming the address and what is wrong.
  Listener(boost::asio::io_context& io, const ApiConfig& config, RequestSink& sink,
           Sessions& sessions, Lease& lease);
  /// Removes the Unix socket files.
  ~Listener();
  Listener(const Listener&) = delete;
  Listener& operator=(const Listener&) = delete;

  /// Starts accepting.
  void start();
  /// Stops accepting (the sessions stay).
  void close();

 private:
  using Acceptor = boost::asio::basic_socket_acceptor<boost::asio::generic::stream_protocol>;
  void listen_unix(const ListenAddress& a);
  void listen_tcp(const ListenAddress& a);
  boost::asio::awaitable<void> accept_loop(Acceptor& acceptor, bool unix_socket);
  void finished(Session& s);

  boost::asio::io_context& io_;
  const ApiConfig& config_;
  RequestSink& sink_;
  Sessions& sessions_;
  Lease& lease_;
  std::vector<std::unique_ptr<Acceptor>> acceptors_;
  std::vector<std::string> unix_paths_;
  std::uint64_t next_session_ = 1;
  bool closed_ = false;
};

}  // namespace contourd::daemon::api
