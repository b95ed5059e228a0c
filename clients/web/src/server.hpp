#pragma once
// contour-web's HTTP and WebSocket server (Boost.Beast on one io_context thread): the page and
// its files, exports, the page's WebSocket (contour-web.v1) and the Foxglove WebSocket
// protocol (foxglove.websocket.v1). Everything it knows of the daemon comes from a DaemonLink.

#include <boost/asio/io_context.hpp>
#include <cstdint>
#include <memory>
#include <string>

#include "daemon_link.hpp"

namespace contourd::web {

struct ServerOptions {
  std::string host = "127.0.0.1";  ///< as given to --listen
  std::uint16_t port = 8080;       ///< 0: any free port (the bound one is reported)
  std::string version;
  std::string daemon_address;  ///< for the page's "daemon" messages
};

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
