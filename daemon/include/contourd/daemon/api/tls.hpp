#pragma once
// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
/// @file
/// The byte stream under a Session: a plain socket (Unix, or TCP without [tls]) or TLS over a
/// TCP socket (Boost.Asio SSL over OpenSSL, TLS 1.2 at least), and the server's TLS context
/// read from [tls]. The session's framing, back-pressure and timeouts are the same over both.
/// Thread: the I/O thread.

#include <boost/asio/awaitable.hpp>
#include <boost/asio/buffer.hpp>
#include <boost/asio/generic/stream_protocol.hpp>
#include <cstddef>
#include <memory>
#include <string>

namespace boost::asio::ssl {
class context;
}  // namespace boost::asio::ssl

namespace contourd::daemon {
struct TlsConfig;
}  // namespace contourd::daemon

namespace contourd::daemon::api {

using Socket = boost::asio::generic::stream_protocol::socket;

/// One connection's byte stream. Reads and writes may be in flight at once (one of each).
class Transport {
 public:
  virtual ~Transport() = default;

  /// A plain stream over `socket`.
  static std::unique_ptr<Transport> plain(Socket socket);
  /// TLS, the server's side, over `socket`; handshake() must succeed before anything else.
  /// `context` must outlive the transport.
  static std::unique_ptr<Transport> tls(Socket socket, boost::asio::ssl::context& context);

  [[nodiscard]] virtual bool is_tls() const noexcept = 0;
  /// TLS: the server's handshake (the client's certificate checked when the context asks for
  /// one). Plain: nothing. @throws boost::system::system_error.
  virtual boost::asio::awaitable<void> handshake() = 0;
  /// @throws boost::system::system_error (eof when the peer closed).
  virtual boost::asio::awaitable<std::size_t> read_some(boost::asio::mutable_buffer b) = 0;
  /// Writes all of `b`. @throws boost::system::system_error.
  virtual boost::asio::awaitable<void> write(boost::asio::const_buffer b) = 0;
  /// Ends the sending side once everything is written. `peer_done`: the peer has closed its
  /// side and nothing reads any more, so TLS may exchange its close_notify alerts; otherwise
  /// only the TCP side is shut. Never throws.
  virtual boost::asio::awaitable<void> end_sending(bool peer_done) = 0;
  /// Closes the socket: pending operations end with operation_aborted.
  virtual void close() noexcept = 0;
  /// "TLSv1.3 TLS_AES_256_GCM_SHA384, client certificate CN=..." after the handshake; "" plain.
  [[nodiscard]] virtual std::string describe() const = 0;
};

/// The server's TLS context from [tls]: the certificate chain and its key (checked to belong
/// together), TLS 1.2 at least, and with client_ca_file, a client certificate signed by those
/// CAs required. @throws ConfigError naming the key (tls.cert_file...), the file and the fix: a
/// file that cannot be read, a key file group or others may read or change, a file that is not
/// PEM of the right kind, a key that is not the certificate's.
std::unique_ptr<boost::asio::ssl::context> make_tls_context(const TlsConfig& config);

}  // namespace contourd::daemon::api
