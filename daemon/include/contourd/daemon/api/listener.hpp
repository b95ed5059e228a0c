#pragma once
// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
/// @file
/// The API's listeners: Unix sockets (a stale socket file is replaced, a live one refused; the
/// file gets api.socket_mode) and TCP, which speaks TLS when a TLS context is given ([tls]) and
/// is loopback-only without one; the accept loops, which start a Session for each client. Up to
/// api.max_clients sessions, at most io.max_clients_per_uid of one uid (TCP clients count as one
/// uid), get a full slot; one beyond a cap gets one of io.reserve_slots, where only EStop and
/// GetStatus are answered, closing the oldest reserve connection if they are all taken: a new
/// client can always get an e-stop through. Out of file descriptors (EMFILE/ENFILE), accepting
/// pauses, doubling from io.accept_backoff_s to 2 s, and a waiting client is told why through a
/// spare descriptor kept for it.

#include <boost/asio/awaitable.hpp>
#include <boost/asio/basic_socket_acceptor.hpp>
#include <boost/asio/generic/stream_protocol.hpp>
#include <boost/asio/io_context.hpp>
#include <deque>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "contourd/daemon/api/lease.hpp"
#include "contourd/daemon/api/session.hpp"
#include "contourd/daemon/config.hpp"

namespace contourd::daemon::api {

class Listener {
 public:
  /// Binds every address of `config.listen`. `tls`: every TCP connection speaks TLS with it
  /// (null: plain TCP, loopback only). All references must outlive this object.
  /// @throws std::runtime_error naming the address and what is wrong.
  Listener(boost::asio::io_context& io, const ApiConfig& config, const IoConfig& io_config,
           RequestSink& sink, Sessions& sessions, Lease& lease,
           boost::asio::ssl::context* tls = nullptr);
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
  /// Accepts one waiting connection through the spare descriptor and tells it we are out of
  /// descriptors.
  void refuse_one_out_of_fds(Acceptor& acceptor, bool unix_socket);
  /// The uid a connection counts against (-1: TCP); `peer` is set to who it is for the logs.
  static long peer_uid(Socket& sock, bool unix_socket, std::string& peer);

  boost::asio::io_context& io_;
  const ApiConfig& config_;
  const IoConfig& io_config_;
  RequestSink& sink_;
  Sessions& sessions_;
  Lease& lease_;
  boost::asio::ssl::context* tls_;
  LogLimiter handshake_log_;  ///< failed TLS handshakes, all connections together
  std::vector<std::unique_ptr<Acceptor>> acceptors_;
  std::vector<std::string> unix_paths_;
  std::uint64_t next_session_ = 1;
  std::map<long, std::uint32_t> per_uid_;    ///< full-slot sessions by uid
  std::map<std::uint64_t, long> full_slot_;  ///< session id -> uid, for full slots
  std::deque<std::uint64_t> reserve_;        ///< reserve-slot session ids, oldest first
  int spare_fd_ = -1;                        ///< closed to accept once when out of descriptors
  /// The error frame a client is refused with when out of descriptors, built while there are
  /// descriptors: that path then does no work that could need one (UBSan's type check probes
  /// memory through a pipe, and fails without two free descriptors).
  std::string out_of_fds_frame_;
  bool closed_ = false;
};

}  // namespace contourd::daemon::api
