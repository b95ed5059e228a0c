// Blocking API client over Boost.Asio (contourd/clients/client.hpp). The only client TU that
// includes Asio.

#include "contourd/clients/client.hpp"

#include <poll.h>
#include <unistd.h>

#include <array>
#include <boost/asio/connect.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/local/stream_protocol.hpp>
#include <boost/asio/ssl/context.hpp>
#include <boost/asio/ssl/host_name_verification.hpp>
#include <boost/asio/ssl/stream.hpp>
#include <boost/asio/write.hpp>
#include <cerrno>
#include <charconv>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <optional>
#include <string>
#include <vector>

#include "contour/v1/framing.hpp"

namespace contourd::clients {

namespace asio = boost::asio;
namespace v1 = contour::v1;

// ---------------------------------------------------------------------------------------------
// Addresses

std::string Address::to_string() const {
  if (kind == Kind::kUnix) return "unix:" + path;
  const bool v6 = host.find(':') != std::string::npos;
  return "tcp:" + (v6 ? "[" + host + "]" : host) + ":" + std::to_string(port);
}

Address parse_address(std::string_view text) {
  const auto bad = [&](const std::string& why) {
    return std::invalid_argument("bad address '" + std::string(text) + "': " + why +
                                 " (expected unix:PATH or tcp:HOST:PORT)");
  };
  Address a;
  if (text.rfind("unix:", 0) == 0) {
    a.kind = Address::Kind::kUnix;
    a.path = std::string(text.substr(5));
    if (a.path.empty()) throw bad("empty socket path");
    return a;
  }
  if (text.rfind("tcp:", 0) == 0) {
    a.kind = Address::Kind::kTcp;
    std::string_view rest = text.substr(4);
    std::string_view port;
    if (!rest.empty() && rest.front() == '[') {
      const auto close = rest.find(']');
      if (close == std::string_view::npos || close + 1 >= rest.size() || rest[close + 1] != ':')
        throw bad("an IPv6 host needs the form [HOST]:PORT");
      a.host = std::string(rest.substr(1, close - 1));
      port = rest.substr(close + 2);
    } else {
      const auto colon = rest.rfind(':');
      if (colon == std::string_view::npos) throw bad("missing port");
      a.host = std::string(rest.substr(0, colon));
      port = rest.substr(colon + 1);
    }
    if (a.host.empty()) throw bad("empty host");
    unsigned value = 0;
    const auto r = std::from_chars(port.data(), port.data() + port.size(), value);
    if (r.ec != std::errc{} || r.ptr != port.data() + port.size() || value == 0 || value > 65535)
      throw bad("port must be 1..65535");
    a.port = static_cast<std::uint16_t>(value);
    return a;
  }
  throw bad("unknown scheme");
}

std::string default_address() {
  if (const char* env = std::getenv("CONTOURD_ADDR"); env != nullptr && *env != '\0') return env;
  std::vector<std::filesystem::path> candidates;
  if (const char* rd = std::getenv("RUNTIME_DIRECTORY"); rd != nullptr && *rd != '\0') {
    std::string first(rd);
    first = first.substr(0, first.find(':'));
    candidates.emplace_back(std::filesystem::path(first) / "api.sock");
  }
  candidates.emplace_back("/run/contourd/api.sock");
  if (const char* xdg = std::getenv("XDG_RUNTIME_DIR"); xdg != nullptr && *xdg != '\0') {
    candidates.emplace_back(std::filesystem::path(xdg) / "contourd" / "api.sock");
  }
  candidates.emplace_back("/tmp/contourd-" + std::to_string(::getuid()) + "/api.sock");
  for (const auto& c : candidates) {
    std::error_code ec;
    if (std::filesystem::is_socket(c, ec)) return "unix:" + c.string();
  }
  return "unix:/run/contourd/api.sock";
}

// ---------------------------------------------------------------------------------------------
// Errors

namespace {
std::string describe(const v1::Error& e) {
  std::string s = v1::Error_Code_Name(e.code());
  if (s.empty()) s = "ERROR_" + std::to_string(static_cast<int>(e.code()));
  s += ": " + e.message();
  if (!e.field().empty() && e.message().find(e.field()) == std::string::npos) {
    s += " (field " + e.field() + ")";
  }
  return s;
}
}  // namespace

ApiError::ApiError(v1::Error error)
    : std::runtime_error(describe(error)), error_(std::move(error)) {}

std::string ApiError::code_name() const {
  std::string s = v1::Error_Code_Name(error_.code());
  return s.empty() ? std::to_string(static_cast<int>(error_.code())) : s;
}

// ---------------------------------------------------------------------------------------------
// Connection

namespace {

constexpr std::uint32_t kMaxFrameBytes = 64U << 20;

}  // namespace

struct Client::Impl {
  asio::io_context io;
  std::optional<asio::local::stream_protocol::socket> unix_socket;
  std::optional<asio::ip::tcp::socket> tcp_socket;
  std::unique_ptr<asio::ssl::context> tls_context;
  std::optional<asio::ssl::stream<asio::ip::tcp::socket>> tls;
  wire::FrameDecoder in{kMaxFrameBytes};  // bytes read but not yet parsed
  std::string first_bytes;                // the first bytes the daemon sent (a TLS hint)

  int fd() {
    if (tls) return tls->lowest_layer().native_handle();
    return unix_socket ? unix_socket->native_handle() : tcp_socket->native_handle();
  }
  /// TLS: one read, waiting until `deadline`; `timed_out` when nothing came. Decrypted bytes
  /// may wait inside the TLS stream where poll() cannot see them, so the wait is Asio's.
  std::size_t read_tls(char* data, std::size_t size, std::chrono::steady_clock::time_point deadline,
                       boost::system::error_code& ec, bool& timed_out) {
    std::size_t got = 0;
    bool done = false;
    tls->async_read_some(asio::buffer(data, size),
                         [&](const boost::system::error_code& e, std::size_t n) {
                           ec = e;
                           got = n;
                           done = true;
                         });
    io.restart();
    io.run_until(deadline);
    if (!done) {
      boost::system::error_code ignored;
      tls->lowest_layer().cancel(ignored);
      io.restart();
      io.run();
      timed_out = ec == asio::error::operation_aborted;
      if (timed_out) ec.clear();
    }
    return got;
  }
  std::size_t read_some(char* data, std::size_t size, boost::system::error_code& ec) {
    const std::size_t n = unix_socket ? unix_socket->read_some(asio::buffer(data, size), ec)
                                      : tcp_socket->read_some(asio::buffer(data, size), ec);
    return n;
  }
  void write(std::string_view bytes, boost::system::error_code& ec) {
    if (tls) {
      asio::write(*tls, asio::buffer(bytes.data(), bytes.size()), ec);
    } else if (unix_socket) {
      asio::write(*unix_socket, asio::buffer(bytes.data(), bytes.size()), ec);
    } else {
      asio::write(*tcp_socket, asio::buffer(bytes.data(), bytes.size()), ec);
    }
  }
  /// TLS over a new TCP connection: the daemon's certificate checked, the handshake done.
  /// @throws ConnectError.
  void connect_tls(const Address& address, const TlsOptions& o, const std::string& text);
  /// The daemon answered a plain client with a TLS record (alert or handshake).
  [[nodiscard]] bool looks_like_tls() const {
    return !tls && first_bytes.size() >= 2 && (first_bytes[0] == 0x15 || first_bytes[0] == 0x16) &&
           first_bytes[1] == 0x03;
  }
};

void Client::Impl::connect_tls(const Address& address, const TlsOptions& o,
                               const std::string& text) {
  namespace ssl = asio::ssl;
  tls_context = std::make_unique<ssl::context>(ssl::context::tls_client);
  ssl::context& ctx = *tls_context;
  ctx.set_options(ssl::context::default_workarounds | ssl::context::no_sslv2 |
                  ssl::context::no_sslv3 | ssl::context::no_tlsv1 | ssl::context::no_tlsv1_1 |
                  ssl::context::no_compression);
  SSL_CTX_set_min_proto_version(ctx.native_handle(), TLS1_2_VERSION);
  boost::system::error_code ec;
  if (o.ca_file.empty())
    ctx.set_default_verify_paths(ec);
  else
    ctx.load_verify_file(o.ca_file, ec);
  if (ec)
    throw ConnectError("CA file " +
                       (o.ca_file.empty() ? std::string("(the system's)") : o.ca_file) + ": " +
                       ec.message());
  if (o.cert_file.empty() != o.key_file.empty())
    throw ConnectError("a client certificate needs both its certificate and its key file");
  if (!o.cert_file.empty()) {
    ctx.use_certificate_chain_file(o.cert_file, ec);
    if (ec) throw ConnectError("client certificate " + o.cert_file + ": " + ec.message());
    ctx.use_private_key_file(o.key_file, ssl::context::pem, ec);
    if (ec) throw ConnectError("client key " + o.key_file + ": " + ec.message());
  }
  ctx.set_verify_mode(ssl::verify_peer);
  // The certificate must name the host connected to (a DNS name or an IP address).
  ctx.set_verify_callback(ssl::host_name_verification(address.host));
  tls.emplace(io, ctx);
  asio::ip::tcp::resolver resolver(io);
  const auto endpoints = resolver.resolve(address.host, std::to_string(address.port), ec);
  if (!ec) asio::connect(tls->lowest_layer(), endpoints, ec);
  if (ec) throw ConnectError("cannot connect to " + text + ": " + ec.message());
  tls->lowest_layer().set_option(asio::ip::tcp::no_delay(true), ec);
  boost::system::error_code addr_ec;
  (void)asio::ip::make_address(address.host, addr_ec);
  if (addr_ec)  // a name, not an address: sent for the server's certificate choice (SNI)
    SSL_set_tlsext_host_name(tls->native_handle(), address.host.c_str());
  tls->handshake(ssl::stream_base::client, ec);
  if (ec)
    throw ConnectError("cannot connect to " + text + ": TLS handshake failed: " + ec.message() +
                       " (is the CA file the one that signed the daemon's certificate, and is " +
                       address.host + " in it? does the daemon listen with [tls] here?)");
}

Client::Client(const Address& address, const TlsOptions& tls)
    : impl_(std::make_unique<Impl>()), address_text_(address.to_string()) {
  boost::system::error_code ec;
  if (tls.enabled && address.kind == Address::Kind::kUnix)
    throw std::invalid_argument("TLS is for tcp: addresses; " + address_text_ +
                                " is a Unix socket, which never uses it");
  if (tls.enabled) {
    impl_->connect_tls(address, tls, address_text_);
  } else if (address.kind == Address::Kind::kUnix) {
    impl_->unix_socket.emplace(impl_->io);
    impl_->unix_socket->connect(asio::local::stream_protocol::endpoint(address.path), ec);
  } else {
    asio::ip::tcp::resolver resolver(impl_->io);
    const auto endpoints = resolver.resolve(address.host, std::to_string(address.port), ec);
    if (!ec) {
      impl_->tcp_socket.emplace(impl_->io);
      asio::connect(*impl_->tcp_socket, endpoints, ec);
      if (!ec) impl_->tcp_socket->set_option(asio::ip::tcp::no_delay(true), ec);
    }
  }
  if (ec) {
    throw ConnectError("cannot connect to " + address_text_ + ": " + ec.message());
  }
}

Client::~Client() = default;

std::string Client::authenticate(std::string_view token) {
  v1::Request r;
  r.mutable_authenticate()->set_token(std::string(token));
  return call(std::move(r)).authenticated().role();
}

std::string read_token_file(const std::string& path) {
  std::ifstream in(path);
  std::string line;
  if (!in || !std::getline(in, line))
    throw std::runtime_error("token file " + path + ": cannot read it");
  const auto b = line.find_first_not_of(" \t\r");
  const auto e = line.find_last_not_of(" \t\r");
  if (b == std::string::npos)
    throw std::runtime_error("token file " + path + ": the first line is empty");
  return line.substr(b, e - b + 1);
}

void Client::send_bytes(std::string_view bytes) {
  boost::system::error_code ec;
  impl_->write(bytes, ec);
  if (ec) throw ProtocolError("sending to " + address_text_ + " failed: " + ec.message());
}

std::optional<v1::ServerMessage> Client::read_message(
    std::chrono::steady_clock::time_point deadline) {
  for (;;) {
    const auto decoded = impl_->in.next();
    if (decoded == wire::FrameDecoder::Result::kFrame) {
      v1::ServerMessage msg;
      const auto f = impl_->in.frame();
      if (!msg.ParseFromArray(f.data(), static_cast<int>(f.size()))) {
        throw ProtocolError("unparsable frame from the daemon at " + address_text_);
      }
      return msg;
    }
    if (decoded == wire::FrameDecoder::Result::kTooLarge) {
      throw ProtocolError("frame of " + std::to_string(impl_->in.declared_size()) +
                          " bytes from the daemon exceeds the limit");
    }
    if (decoded == wire::FrameDecoder::Result::kBadPrefix) {
      throw ProtocolError("bad frame length prefix from the daemon");
    }
    const auto now = std::chrono::steady_clock::now();
    if (now >= deadline) return std::nullopt;
    std::array<char, 65536> buf{};
    boost::system::error_code ec;
    std::size_t n = 0;
    if (impl_->tls) {
      bool timed_out = false;
      n = impl_->read_tls(buf.data(), buf.size(), deadline, ec, timed_out);
      if (timed_out) continue;
    } else {
      const auto wait_ms =
          std::chrono::duration_cast<std::chrono::milliseconds>(deadline - now).count() + 1;
      pollfd p{impl_->fd(), POLLIN, 0};
      const int r = ::poll(&p, 1, static_cast<int>(std::min<long long>(wait_ms, 60'000)));
      if (r < 0) {
        if (errno == EINTR) continue;
        throw ProtocolError(std::string("poll failed: ") + std::strerror(errno));
      }
      if (r == 0) continue;
      n = impl_->read_some(buf.data(), buf.size(), ec);
    }
    if (impl_->first_bytes.size() < 2)
      impl_->first_bytes.append(buf.data(),
                                std::min<std::size_t>(n, 2 - impl_->first_bytes.size()));
    if (impl_->looks_like_tls())
      throw ProtocolError("the daemon at " + address_text_ +
                          " speaks TLS there: connect with TLS (contourctl --tls, --ca-file F)");
    if (ec == asio::error::eof || ec == asio::ssl::error::stream_truncated)
      throw ProtocolError(
          "the daemon at " + address_text_ + " closed the connection" +
          (impl_->tcp_socket && impl_->first_bytes.empty()
               ? std::string(" without a word (a daemon with [tls] closes plain TCP clients: "
                             "connect with TLS, contourctl --tls --ca-file F)")
               : std::string()));
    if (ec) throw ProtocolError("reading from " + address_text_ + " failed: " + ec.message());
    impl_->in.append(buf.data(), n);
  }
}

v1::Response Client::call_raw(v1::Request request, std::chrono::milliseconds timeout) {
  const std::uint64_t id = next_request_id_++;
  request.set_request_id(id);
  send_bytes(wire::encode_frame(request));
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  for (;;) {
    auto msg = read_message(deadline);
    if (!msg) {
      throw ProtocolError("no response from " + address_text_ + " within " +
                          std::to_string(timeout.count()) + " ms");
    }
    if (msg->has_response()) {
      // Frame-level errors carry request id 0; anything else must be ours (one in flight).
      if (msg->response().request_id() == id || msg->response().request_id() == 0) {
        return std::move(*msg->mutable_response());
      }
      continue;  // a stale response: ignore
    }
    pushed_.push_back(std::move(*msg));
  }
}

v1::Response Client::call(v1::Request request, std::chrono::milliseconds timeout) {
  v1::Response r = call_raw(std::move(request), timeout);
  if (r.has_error()) throw ApiError(r.error());
  return r;
}

std::optional<v1::ServerMessage> Client::next_push(std::chrono::milliseconds timeout) {
  if (!pushed_.empty()) {
    v1::ServerMessage m = std::move(pushed_.front());
    pushed_.pop_front();
    return m;
  }
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  for (;;) {
    auto msg = read_message(deadline);
    if (!msg) return std::nullopt;
    if (!msg->has_response()) return msg;
    // An unsolicited response (e.g. a frame-level error): not a push; ignore it.
  }
}

}  // namespace contourd::clients
