#pragma once
// contour-web's HTTP and WebSocket server (Boost.Beast on one io_context thread): the page and
// its files, exports, the page's WebSocket (contour-web.v1) and the Foxglove WebSocket
// protocol (foxglove.websocket.v1). Everything it knows of the daemon comes from a DaemonLink.

#include <boost/asio/io_context.hpp>
#include <boost/asio/ssl/context.hpp>
#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>

#include "daemon_link.hpp"

namespace contourd::web {

struct ServerOptions {
  std::string host = "127.0.0.1";  ///< as given to --listen
  std::uint16_t port = 8080;       ///< 0: any free port (the bound one is reported)
  std::string version;
  std::string daemon_address;  ///< for the page's "daemon" messages
  /// Set: every connection is HTTPS/WSS with this context (make_tls_context); null: plain.
  std::shared_ptr<boost::asio::ssl::context> tls;
};

/// A --tls-cert or --tls-key file that cannot serve; the message names the flag and the file.
struct TlsFileError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// The server's TLS context from a PEM certificate chain and its unencrypted PEM key, with the
/// daemon's choices (TLS 1.2 at least, no renegotiation). @throws TlsFileError
std::shared_ptr<boost::asio::ssl::context> make_tls_context(const std::string& cert_file,
                                                            const std::string& key_file);

class Server {
 public:
  /// Binds the listening socket. @throws std::runtime_error naming the address.
  Server(boost::asio::io_context& io, ServerOptions options);
  ~Server();
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  /// The link's callbacks, which post onto the server's io_context.
  LinkCallbacks link_callbacks();
  /// Starts accepting; jobs go to `link`, which must outlive the io_context's run.
  void start(DaemonLink& link);
  /// The port bound (the one asked for, or the one chosen for port 0).
  [[nodiscard]] std::uint16_t port() const;

  struct State;

 private:
  std::shared_ptr<State> state_;
};

}  // namespace contourd::web
