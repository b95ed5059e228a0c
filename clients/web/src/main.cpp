// contour-web: the web view of contourd. A client of the daemon's API (one connection, on a
// thread of its own) and an HTTP/WebSocket server for browsers and Foxglove (one io_context
// thread). main() reads the flags and wires the two together.

#include <unistd.h>

#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/address.hpp>
#include <boost/asio/signal_set.hpp>
#include <cerrno>
#include <charconv>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "contourd/clients/client.hpp"
#include "contourd/version.hpp"
#include "daemon_link.hpp"
#include "server.hpp"

namespace {

namespace cc = contourd::clients;
namespace web = contourd::web;

constexpr const char* kUsage =
    R"(usage: contour-web [--connect unix:PATH|tcp:HOST:PORT] [--token-file F]
                   [--tls] [--ca-file F] [--cert-file F --key-file F]
                   [--listen HOST:PORT] [--tls-cert FILE --tls-key FILE]

Serves the web view of contourd (a page, its WebSocket at /ws and the Foxglove WebSocket
protocol) on --listen (default 127.0.0.1:8080; port 0 picks a free port). With --tls-cert
(the server's PEM certificate chain) and --tls-key (its unencrypted PEM key, mode 600) every
connection is HTTPS/WSS (TLS 1.2 at least) and any address may be listened on; without them
only loopback addresses are served.

The daemon's address defaults to $CONTOURD_ADDR, else the daemon's default socket, as for
contourctl. --token-file F (else $CONTOURD_TOKEN_FILE) sends the token in F after each connect:
the page's users act with its role (a viewer token gives a viewer page; e-stop works for all).
--tls, --ca-file, --cert-file and --key-file are contourctl's: TLS to a tcp: address.
)";

struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

struct Listen {
  std::string host;
  std::uint16_t port = 0;
};

Listen parse_listen(const std::string& text, bool tls) {
  Listen l;
  std::string port;
  if (!text.empty() && text.front() == '[') {
    const auto close = text.find(']');
    if (close == std::string::npos || close + 1 >= text.size() || text[close + 1] != ':')
      throw UsageError("--listen " + text + ": expected HOST:PORT ([ADDR]:PORT for IPv6)");
    l.host = text.substr(1, close - 1);
    port = text.substr(close + 2);
  } else {
    const auto colon = text.rfind(':');
    if (colon == std::string::npos || colon == 0)
      throw UsageError("--listen " + text + ": expected HOST:PORT, e.g. 127.0.0.1:8080");
    l.host = text.substr(0, colon);
    port = text.substr(colon + 1);
  }
  unsigned value = 0;
  const auto [p, ec] = std::from_chars(port.data(), port.data() + port.size(), value);
  if (port.empty() || ec != std::errc() || p != port.data() + port.size() || value > 65535)
    throw UsageError("--listen " + text + ": the port '" + port + "' is not a number 0..65535");
  l.port = static_cast<std::uint16_t>(value);
  if (l.host == "localhost") return l;
  boost::system::error_code bad;
  const auto address = boost::asio::ip::make_address(l.host, bad);
  if (bad)
    throw UsageError("--listen " + text + ": '" + l.host + "' is not an IP address (or localhost)");
  if (!address.is_loopback() && !tls)
    throw UsageError("--listen " + text + ": " + l.host +
                     " is not a loopback address, and serving beyond loopback needs TLS: give "
                     "--tls-cert FILE --tls-key FILE, or listen on 127.0.0.1 or ::1");
  return l;
}

int run(const std::vector<std::string>& argv) {
  std::optional<std::string> connect;
  std::optional<std::string> token_file;
  std::optional<std::string> ca_file;
  cc::TlsOptions tls;
  bool tls_asked = false;
  std::string listen_text = "127.0.0.1:8080";
  std::optional<std::string> serve_cert;
  std::optional<std::string> serve_key;
  for (std::size_t i = 0; i < argv.size(); ++i) {
    std::string a = argv[i];
    std::optional<std::string> inline_value;
    if (a.rfind("--", 0) == 0) {
      if (const auto eq = a.find('='); eq != std::string::npos) {
        inline_value = a.substr(eq + 1);
        a.resize(eq);
      }
    }
    auto value = [&]() -> std::string {
      if (inline_value) return *inline_value;
      if (i + 1 >= argv.size()) throw UsageError(a + " needs a value");
      return argv[++i];
    };
    if (a == "-h" || a == "--help") {
      std::cout << kUsage;
      return 0;
    }
    if (a == "--version") {
      std::cout << "contour-web " << CONTOURD_VERSION << "\n";
      return 0;
    }
    if (a == "--connect") {
      connect = value();
    } else if (a == "--token-file") {
      token_file = value();
    } else if (a == "--listen") {
      listen_text = value();
    } else if (a == "--tls-cert") {
      serve_cert = value();
    } else if (a == "--tls-key") {
      serve_key = value();
    } else if (a == "--tls" && !inline_value) {
      tls.enabled = true;
      tls_asked = true;
    } else if (a == "--ca-file" || a == "--cert-file" || a == "--key-file") {
      const std::string v = value();
      if (::access(v.c_str(), R_OK) != 0)
        throw UsageError(a + " " + v + ": " + std::strerror(errno));
      if (a == "--ca-file") ca_file = v;
      if (a == "--cert-file") tls.cert_file = v;
      if (a == "--key-file") tls.key_file = v;
      if (a != "--key-file") tls_asked = true;
    } else {
      throw UsageError("unknown argument '" + argv[i] + "' (see --help)");
    }
  }
  if (!token_file) {
    if (const char* env = std::getenv("CONTOURD_TOKEN_FILE"); env != nullptr && *env != '\0')
      token_file = env;
  }
  if (serve_cert.has_value() != serve_key.has_value())
    throw UsageError(serve_cert ? "--tls-cert needs --tls-key (the certificate's private key)"
                                : "--tls-key needs --tls-cert (the certificate it is the key of)");
  std::shared_ptr<boost::asio::ssl::context> serve_tls;
  if (serve_cert) {
    try {
      serve_tls = web::make_tls_context(*serve_cert, *serve_key);
    } catch (const web::TlsFileError& e) {
      throw UsageError(e.what());
    }
  }
  const Listen listen = parse_listen(listen_text, serve_tls != nullptr);
  web::LinkOptions link_options;
  const std::string address_text = connect ? *connect : cc::default_address();
  try {
    link_options.address = cc::parse_address(address_text);
  } catch (const std::invalid_argument& e) {
    throw UsageError(std::string("--connect: ") + e.what());
  }
  if (tls.cert_file.empty() != tls.key_file.empty())
    throw UsageError("--cert-file and --key-file go together (a client certificate and its key)");
  const bool tcp = link_options.address.kind == cc::Address::Kind::kTcp;
  if (tls_asked && !tcp)
    throw UsageError("--tls, --ca-file and --cert-file are for tcp: addresses; " + address_text +
                     " is a Unix socket, which never uses TLS");
  if (ca_file) {
    tls.ca_file = *ca_file;
    tls.enabled = true;
  }
  if (!tls.cert_file.empty()) tls.enabled = true;
  link_options.tls = tls;
  if (token_file) {
    try {
      link_options.token = cc::read_token_file(*token_file);
    } catch (const std::exception& e) {
      throw UsageError(std::string("--token-file: ") + e.what());
    }
  }

  boost::asio::io_context io;
  web::ServerOptions server_options;
  server_options.host = listen.host;
  server_options.port = listen.port;
  server_options.version = CONTOURD_VERSION;
  server_options.daemon_address = link_options.address.to_string();
  server_options.tls = serve_tls;
  web::Server server(io, server_options);
  const std::string host =
      listen.host.find(':') != std::string::npos ? "[" + listen.host + "]" : listen.host;
  const std::string here = host + ":" + std::to_string(server.port());
  link_options.client_name = "contour-web " + here;
  web::DaemonLink link(link_options, server.link_callbacks());
  server.start(link);
  link.start();

  boost::asio::signal_set signals(io, SIGINT, SIGTERM);
  signals.async_wait([&](const boost::system::error_code&, int) { io.stop(); });
  std::cout << "contour-web: serving " << (serve_tls ? "https://" : "http://") << here
            << "/ for the daemon at " << server_options.daemon_address << std::endl;
  io.run();
  link.stop();
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    return run(std::vector<std::string>(argv + 1, argv + argc));
  } catch (const UsageError& e) {
    std::cerr << "contour-web: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "contour-web: " << e.what() << "\n";
    return 1;
  }
}
