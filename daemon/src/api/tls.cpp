// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include "contourd/daemon/api/tls.hpp"

#include <fmt/format.h>
#include <openssl/err.h>
#include <openssl/ssl.h>
#include <openssl/x509.h>
#include <sys/stat.h>
#include <unistd.h>

#include <array>
#include <boost/asio/redirect_error.hpp>
#include <boost/asio/ssl/context.hpp>
#include <boost/asio/ssl/stream.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <boost/asio/write.hpp>
#include <cerrno>
#include <cstring>

#include "contourd/daemon/config.hpp"

namespace contourd::daemon::api {

namespace asio = boost::asio;
namespace ssl = boost::asio::ssl;
using asio::awaitable;
using asio::use_awaitable;

namespace {

class PlainTransport final : public Transport {
 public:
  explicit PlainTransport(Socket s) : socket_(std::move(s)) {}
  [[nodiscard]] bool is_tls() const noexcept override { return false; }
  awaitable<void> handshake() override { co_return; }
  awaitable<std::size_t> read_some(asio::mutable_buffer b) override {
    co_return co_await socket_.async_read_some(b, use_awaitable);
  }
  awaitable<void> write(asio::const_buffer b) override {
    co_await asio::async_write(socket_, b, use_awaitable);
  }
  awaitable<void> end_sending(bool /*peer_done*/) override {
    boost::system::error_code ec;
    socket_.shutdown(Socket::shutdown_send, ec);
    co_return;
  }
  void close() noexcept override {
    boost::system::error_code ec;
    socket_.close(ec);
  }
  [[nodiscard]] std::string describe() const override { return {}; }

 private:
  Socket socket_;
};

class TlsTransport final : public Transport {
 public:
  TlsTransport(Socket s, ssl::context& context) : stream_(std::move(s), context) {}
  [[nodiscard]] bool is_tls() const noexcept override { return true; }
  awaitable<void> handshake() override {
    co_await stream_.async_handshake(ssl::stream_base::server, use_awaitable);
  }
  awaitable<std::size_t> read_some(asio::mutable_buffer b) override {
    co_return co_await stream_.async_read_some(b, use_awaitable);
  }
  awaitable<void> write(asio::const_buffer b) override {
    co_await asio::async_write(stream_, b, use_awaitable);
  }
  awaitable<void> end_sending(bool peer_done) override {
    boost::system::error_code ec;
    // The close_notify exchange reads from the socket: only once the session's reader is done.
    if (peer_done) co_await stream_.async_shutdown(asio::redirect_error(use_awaitable, ec));
    stream_.lowest_layer().shutdown(Socket::shutdown_send, ec);
  }
  void close() noexcept override {
    boost::system::error_code ec;
    stream_.lowest_layer().close(ec);
  }
  [[nodiscard]] std::string describe() const override {
    SSL* s = const_cast<ssl::stream<Socket>&>(stream_).native_handle();
    std::string d = fmt::format("{} {}", SSL_get_version(s), SSL_get_cipher_name(s));
    if (X509* cert = SSL_get1_peer_certificate(s)) {
      std::array<char, 256> name{};
      X509_NAME_oneline(X509_get_subject_name(cert), name.data(), static_cast<int>(name.size()));
      d += fmt::format(", client certificate {}", name.data());
      X509_free(cert);
    }
    return d;
  }

 private:
  ssl::stream<Socket> stream_;
};

/// A file [tls] names: there, a regular file, readable; `secret`: not readable or writable by
/// group or others either (a private key).
void check_file(const std::string& path, const std::string& key, bool secret) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0)
    throw ConfigError(fmt::format("{} {}: cannot open: {}; give the path of a PEM file", key, path,
                                  std::strerror(errno)));
  if (!S_ISREG(st.st_mode)) throw ConfigError(fmt::format("{} {}: not a regular file", key, path));
  const auto mode = static_cast<unsigned>(st.st_mode & 07777);
  if (secret && (mode & 077) != 0)
    throw ConfigError(
        fmt::format("{} {}: mode {:04o} lets group or others read or change the private key; "
                    "chmod 600 {} (owned by the daemon's user)",
                    key, path, mode, path));
  if (::access(path.c_str(), R_OK) != 0)
    throw ConfigError(fmt::format("{} {}: cannot read: {}; the daemon's user must be able to", key,
                                  path, std::strerror(errno)));
}

}  // namespace

std::unique_ptr<Transport> Transport::plain(Socket socket) {
  return std::make_unique<PlainTransport>(std::move(socket));
}

std::unique_ptr<Transport> Transport::tls(Socket socket, ssl::context& context) {
  return std::make_unique<TlsTransport>(std::move(socket), context);
}

std::unique_ptr<ssl::context> make_tls_context(const TlsConfig& config) {
  check_file(config.cert_file, "tls.cert_file", false);
  check_file(config.key_file, "tls.key_file", true);
  if (!config.client_ca_file.empty())
    check_file(config.client_ca_file, "tls.client_ca_file", false);
  auto ctx = std::make_unique<ssl::context>(ssl::context::tls_server);
  SSL_CTX* native = ctx->native_handle();
  ctx->set_options(ssl::context::default_workarounds | ssl::context::no_sslv2 |
                   ssl::context::no_sslv3 | ssl::context::no_tlsv1 | ssl::context::no_tlsv1_1 |
                   ssl::context::no_compression | ssl::context::single_dh_use);
  // Renegotiation would need both directions of a full-duplex session: refused.
  SSL_CTX_set_options(native, SSL_OP_NO_RENEGOTIATION);
  if (SSL_CTX_set_min_proto_version(native, TLS1_2_VERSION) != 1)
    throw ConfigError("tls: this OpenSSL cannot set TLS 1.2 as the lowest version");
  boost::system::error_code ec;
  ctx->use_certificate_chain_file(config.cert_file, ec);
  if (ec)
    throw ConfigError(fmt::format(
        "tls.cert_file {}: not a PEM certificate chain ({}); give the server's certificate "
        "(then any intermediate CAs) in PEM",
        config.cert_file, ec.message()));
  const auto not_its_key = [&] {
    return ConfigError(fmt::format(
        "tls.key_file {} is not the private key of the certificate in tls.cert_file {}; give "
        "the key the certificate was made for",
        config.key_file, config.cert_file));
  };
  ctx->use_private_key_file(config.key_file, ssl::context::pem, ec);
  if (ec && ERR_GET_REASON(static_cast<unsigned long>(ec.value())) == X509_R_KEY_VALUES_MISMATCH)
    throw not_its_key();
  if (ec)
    throw ConfigError(
        fmt::format("tls.key_file {}: not a PEM private key ({}); give the key "
                    "of tls.cert_file in PEM, unencrypted",
                    config.key_file, ec.message()));
  if (SSL_CTX_check_private_key(native) != 1) throw not_its_key();
  if (!config.client_ca_file.empty()) {
    ctx->load_verify_file(config.client_ca_file, ec);
    STACK_OF(X509_NAME)* names = SSL_load_client_CA_file(config.client_ca_file.c_str());
    if (ec || names == nullptr)
      throw ConfigError(fmt::format(
          "tls.client_ca_file {}: no PEM CA certificate in it ({}); give the CAs that sign the "
          "clients' certificates in PEM",
          config.client_ca_file, ec ? ec.message() : std::string("no certificate read")));
    // The CAs are named to the client so it can pick its certificate.
    SSL_CTX_set_client_CA_list(native, names);
    ctx->set_verify_mode(ssl::verify_peer | ssl::verify_fail_if_no_peer_cert);
  } else {
    ctx->set_verify_mode(ssl::verify_none);
  }
  return ctx;
}

}  // namespace contourd::daemon::api
