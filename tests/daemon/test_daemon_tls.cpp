// TLS on the daemon's TCP listeners ([tls]): contourctl and the C++ client over it, a plain
// client and a silent one on the TLS port, client certificates, non-loopback addresses, and the
// configuration errors. The certificates are made here, per run, with the openssl command.
#include <arpa/inet.h>
#include <netinet/in.h>

#include <boost/asio/ssl/context.hpp>
#include <cstdlib>

#include "contourd/clients/client.hpp"
#include "contourd/daemon/api/tls.hpp"
#include "contourd/daemon/config.hpp"
#include "harness.hpp"

namespace {

using namespace contourd::test;
namespace cc = contourd::clients;
using contourd::daemon::ConfigError;
using contourd::daemon::TlsConfig;

constexpr const char* kOperatorToken = "tls-test-operator-token-0123456789";

/// A throw-away CA, a server certificate for 127.0.0.1 and localhost, a client certificate it
/// signed and one a second ("rogue") CA signed.
struct Pki {
  fs::path dir;
  fs::path ca() const { return dir / "ca.crt"; }
  fs::path server_crt() const { return dir / "server.crt"; }
  fs::path server_key() const { return dir / "server.key"; }
  fs::path client_crt() const { return dir / "client.crt"; }
  fs::path client_key() const { return dir / "client.key"; }
  fs::path rogue_crt() const { return dir / "rogue-client.crt"; }
  fs::path rogue_key() const { return dir / "rogue-client.key"; }
};

void sh(const fs::path& dir, const std::string& cmd) {
  const std::string full = "cd '" + dir.string() + "' && " + cmd + " >>openssl.log 2>&1";
  if (std::system(full.c_str()) != 0)
    throw std::runtime_error("failed: " + cmd + "\n" + read_file(dir / "openssl.log"));
}

Pki make_pki() {
  Pki p{make_temp_dir("pki")};
  if (std::system("openssl version >/dev/null 2>&1") != 0)
    throw std::runtime_error("the openssl command is missing (Debian package openssl)");
  const std::string key = "-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes";
  for (const std::string ca : {"ca", "rogue-ca"})
    sh(p.dir, "openssl req -x509 " + key + " -keyout " + ca + ".key -out " + ca +
                  ".crt -days 2 -subj /CN=contourd-test-" + ca);
  const auto issue = [&](const std::string& name, const std::string& ca, const std::string& cn,
                         const std::string& ext) {
    sh(p.dir,
       "openssl req " + key + " -keyout " + name + ".key -out " + name + ".csr -subj /CN=" + cn);
    std::string cmd = "openssl x509 -req -in " + name + ".csr -CA " + ca + ".crt -CAkey " + ca +
                      ".key -CAcreateserial -days 2 -out " + name + ".crt";
    if (!ext.empty()) {
      std::ofstream(p.dir / (name + ".ext")) << ext << "\n";
      cmd += " -extfile " + name + ".ext";
    }
    sh(p.dir, cmd);
    fs::permissions(p.dir / (name + ".key"), fs::perms::owner_read | fs::perms::owner_write);
  };
  issue("server", "ca", "localhost", "subjectAltName=IP:127.0.0.1,DNS:localhost");
  issue("client", "ca", "contourd-test-client", "");
  issue("rogue-client", "rogue-ca", "contourd-test-rogue", "");
  return p;
}

const Pki& pki() {
  static const Pki p = make_pki();
  return p;
}

int free_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in sa{};
  sa.sin_family = AF_INET;
  sa.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t len = sizeof sa;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&sa), sizeof sa) != 0 ||
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&sa), &len) != 0)
    throw std::runtime_error("no free port");
  ::close(fd);
  return ntohs(sa.sin_port);
}

fs::path write_token(const fs::path& dir) {
  const fs::path p = dir / "operator.token";
  std::ofstream(p) << kOperatorToken << "\n";
  fs::permissions(p, fs::perms::owner_read | fs::perms::owner_write);
  return p;
}

cc::TlsOptions tls_options(bool with_cert = false) {
  cc::TlsOptions o;
  o.enabled = true;
  o.ca_file = pki().ca().string();
  if (with_cert) {
    o.cert_file = pki().client_crt().string();
    o.key_file = pki().client_key().string();
  }
  return o;
}

/// What a client gets for GetStatus after `token`: "role ROLE", or the exception's text.
std::string status_as(const std::string& address, const cc::TlsOptions& tls,
                      const std::string& token = kOperatorToken) {
  try {
    cc::Client c(cc::parse_address(address), tls);
    if (!token.empty()) (void)c.authenticate(token);
    v1::Request r;
    r.mutable_get_status();
    return "role " + c.call(r).status().role();
  } catch (const std::exception& e) {
    return e.what();
  }
}

/// The daemon's log once it holds `text`: a line written after the client saw its answer (an
/// alert goes out before the line is logged) is waited for, 20 s at most.
std::string log_with(Daemon& d, const std::string& text) {
  const auto deadline = Clock::now() + std::chrono::seconds(20);
  std::string log = d.log_text();
  while (log.find(text) == std::string::npos && Clock::now() < deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
    log = d.log_text();
  }
  return log;
}

class TlsTest : public DaemonTest {
 protected:
  /// A daemon with the Unix socket, TCP at `host`:port with [tls] (plus `extra` flags).
  void start(std::vector<std::string> extra = {}, const std::string& host = "127.0.0.1") {
    dir_ = make_temp_dir("tls");
    port_ = free_port();
    Daemon::Options o;
    o.extra_args = {"--listen",
                    "tcp:" + host + ":" + std::to_string(port_),
                    "--operator-token-file",
                    write_token(dir_).string(),
                    "--tls-cert-file",
                    pki().server_crt().string(),
                    "--tls-key-file",
                    pki().server_key().string()};
    for (auto& a : extra) o.extra_args.push_back(std::move(a));
    daemon_ = std::make_unique<Daemon>(dir_, o);
    // The TCP listener is bound just after the Unix socket the harness waited for.
    for (int i = 0; i < 500; ++i) {
      const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
      sockaddr_in sa{};
      sa.sin_family = AF_INET;
      sa.sin_port = htons(static_cast<std::uint16_t>(port_));
      sa.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
      const bool ok = ::connect(fd, reinterpret_cast<sockaddr*>(&sa), sizeof sa) == 0;
      ::close(fd);
      if (ok) return;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    FAIL() << "TCP port " << port_ << " never accepted\n" << daemon_->log_text();
  }
  [[nodiscard]] std::string address() const { return "tcp:127.0.0.1:" + std::to_string(port_); }
  fs::path dir_;
  int port_ = 0;
};

TEST_F(TlsTest, ContourctlAndTheClientGetStatusOverTlsAndAuthenticateStillApplies) {
  start();
  const auto r = run({CONTOURCTL_BIN, "--connect", address(), "--ca-file", pki().ca().string(),
                      "--token-file", (dir_ / "operator.token").string(), "status", "--json"},
                     dir_);
  EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
  EXPECT_NE(r.out.find("\"role\": \"operator\""), std::string::npos) << r.out;
  // $CONTOURD_CA_FILE alone means TLS on a TCP address.
  const auto env = run({CONTOURCTL_BIN, "--connect", address(), "--token-file",
                        (dir_ / "operator.token").string(), "status"},
                       dir_, {"CONTOURD_CA_FILE=" + pki().ca().string()});
  EXPECT_EQ(env.exit_code, 0) << env.out << env.err;
  // Over TLS a client still has no role until it authenticates.
  const std::string none = status_as(address(), tls_options(), "");
  EXPECT_NE(none.find("UNAUTHENTICATED"), std::string::npos) << none;
  EXPECT_EQ(status_as(address(), tls_options()), "role operator");
  const std::string wrong = status_as(address(), tls_options(), "not-the-operator-token-xyz");
  EXPECT_NE(wrong.find("UNAUTHENTICATED"), std::string::npos) << wrong;
  const std::string log = daemon_->log_text();
  EXPECT_NE(log.find("listening on " + address() + " (TLS)"), std::string::npos) << log;
  EXPECT_NE(log.find("TLS established, TLSv1.3"), std::string::npos) << log;
}

TEST_F(TlsTest, TlsBelowOnePointTwoIsRefusedByTheDaemon) {
  start();
  const std::string base = "openssl s_client -connect 127.0.0.1:" + std::to_string(port_) +
                           " -CAfile '" + pki().ca().string() + "' </dev/null";
  // SECLEVEL=0 lets this OpenSSL's client offer TLS 1.1 at all: the refusal is the daemon's.
  EXPECT_NE(std::system((base + " -tls1_1 -cipher 'DEFAULT@SECLEVEL=0' >/dev/null 2>&1").c_str()),
            0);
  EXPECT_EQ(std::system((base + " -tls1_2 -verify_return_error >/dev/null 2>&1").c_str()), 0);
  std::string log = log_with(*daemon_, "TLS handshake failed: unsupported protocol");
  EXPECT_NE(log.find("TLS handshake failed: unsupported protocol"), std::string::npos) << log;
  log = log_with(*daemon_, "TLS established, TLSv1.2");
  EXPECT_NE(log.find("TLS established, TLSv1.2"), std::string::npos) << log;
}

TEST_F(TlsTest, APlainClientOnTheTlsPortFailsCleanlyAndOthersAreStillServed) {
  start();
  cc::Client before(cc::parse_address(address()), tls_options());
  EXPECT_EQ(before.authenticate(kOperatorToken), "operator");
  const std::string plain = status_as(address(), cc::TlsOptions{});
  EXPECT_NE(plain.find("closed the connection"), std::string::npos) << plain;
  EXPECT_NE(plain.find("--tls"), std::string::npos) << plain;
  const auto r = run({CONTOURCTL_BIN, "--connect", address(), "--token-file",
                      (dir_ / "operator.token").string(), "status"},
                     dir_);
  EXPECT_EQ(r.exit_code, 6) << r.out << r.err;  // the connection lost, not a crash or a hang
  // The client that was there all along and a new one are served.
  v1::Request st;
  st.mutable_get_status();
  EXPECT_EQ(before.call(st).status().role(), "operator");
  EXPECT_EQ(status_as(address(), tls_options()), "role operator");
  EXPECT_TRUE(daemon_->running());
  const std::string log = log_with(*daemon_, "TLS handshake failed: wrong version number");
  EXPECT_NE(log.find("TLS handshake failed: wrong version number"), std::string::npos) << log;
}

TEST_F(TlsTest, AClientThatNeverHandshakesIsClosedAfterTheHandshakeTimeout) {
  const fs::path conf = make_temp_dir("tls-conf") / "c.toml";
  std::ofstream(conf) << "[io]\nhandshake_timeout_s = 0.2\n";
  start({"--config", conf.string()});
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in sa{};
  sa.sin_family = AF_INET;
  sa.sin_port = htons(static_cast<std::uint16_t>(port_));
  sa.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(::connect(fd, reinterpret_cast<sockaddr*>(&sa), sizeof sa), 0);
  // Others are served while it says nothing.
  EXPECT_EQ(status_as(address(), tls_options()), "role operator");
  // The daemon closes it: EOF (or a reset). 60 s only guards against a hang; the idle timeout
  // (300 s) cannot be what closes it within that.
  pollfd p{fd, POLLIN, 0};
  ASSERT_EQ(::poll(&p, 1, 60'000), 1) << daemon_->log_text();
  char b = 0;
  EXPECT_LE(::recv(fd, &b, 1, 0), 0);
  ::close(fd);
  const std::string log = daemon_->log_text();
  EXPECT_NE(log.find("no TLS handshake within 0.2 s (io.handshake_timeout_s): closed"),
            std::string::npos)
      << log;
  EXPECT_EQ(status_as(address(), tls_options()), "role operator");
}

TEST_F(TlsTest, WithAClientCaOnlyAClientWithACertificateItSignedIsServed) {
  start({"--tls-client-ca-file", pki().ca().string()});
  const std::string no_cert = status_as(address(), tls_options());
  EXPECT_NE(no_cert.rfind("role", 0), 0U) << no_cert;
  EXPECT_NE(no_cert.find("certificate required"), std::string::npos) << no_cert;
  cc::TlsOptions rogue = tls_options();
  rogue.cert_file = pki().rogue_crt().string();
  rogue.key_file = pki().rogue_key().string();
  const std::string rogue_result = status_as(address(), rogue);
  EXPECT_EQ(rogue_result.rfind("role", 0), std::string::npos) << rogue_result;
  EXPECT_EQ(status_as(address(), tls_options(true)), "role operator");
  const auto r =
      run({CONTOURCTL_BIN, "--connect", address(), "--ca-file", pki().ca().string(), "--cert-file",
           pki().client_crt().string(), "--key-file", pki().client_key().string(), "--token-file",
           (dir_ / "operator.token").string(), "status"},
          dir_);
  EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
  const std::string log = log_with(*daemon_, "peer did not return a certificate");
  EXPECT_NE(log.find("client certificate /CN=contourd-test-client"), std::string::npos) << log;
  EXPECT_NE(log.find("TLS handshake failed: peer did not return a certificate"), std::string::npos)
      << log;
  EXPECT_EQ(log.find("/CN=contourd-test-rogue"), std::string::npos) << log;
}

TEST_F(TlsTest, ANonLoopbackAddressIsAcceptedWithTlsAndRefusedWithout) {
  start({}, "0.0.0.0");
  EXPECT_EQ(status_as(address(), tls_options()), "role operator");
  const auto dir = make_temp_dir("tls-nonloop");
  Daemon::Options o;
  o.wait_ready = false;
  o.extra_args = {"--listen", "tcp:0.0.0.0:" + std::to_string(free_port()), "--operator-token-file",
                  write_token(dir).string()};
  Daemon without(dir, o);
  EXPECT_EQ(without.wait_exit(20.0), 2);
  EXPECT_NE(without.log_text().find("remote access needs the authenticated transport (TLS): set "
                                    "[tls] cert_file and key_file"),
            std::string::npos)
      << without.log_text();
}

TEST(TlsConfigErrors, AMissingOrLooseFileStopsTheStartNamingTheFileAndTheFix) {
  const fs::path dir = make_temp_dir("tls-bad");
  const auto fails = [](const TlsConfig& c) {
    try {
      (void)contourd::daemon::api::make_tls_context(c);
    } catch (const ConfigError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  TlsConfig c{pki().server_crt().string(), pki().server_key().string(), ""};
  EXPECT_EQ(fails(c), "no error");
  TlsConfig missing = c;
  missing.cert_file = (dir / "nope.crt").string();
  EXPECT_NE(fails(missing).find("tls.cert_file " + missing.cert_file + ": cannot open"),
            std::string::npos)
      << fails(missing);
  // A key others can read.
  const fs::path loose = dir / "loose.key";
  fs::copy_file(pki().server_key(), loose);
  fs::permissions(loose, fs::perms::owner_read | fs::perms::owner_write | fs::perms::group_read |
                             fs::perms::others_read);
  TlsConfig world = c;
  world.key_file = loose.string();
  EXPECT_NE(fails(world).find("tls.key_file " + loose.string() +
                              ": mode 0644 lets group or others read or change the private key; "
                              "chmod 600 " +
                              loose.string()),
            std::string::npos)
      << fails(world);
  // A key that is not the certificate's, a certificate that is not PEM, a CA file without CAs.
  TlsConfig other = c;
  other.key_file = pki().client_key().string();
  EXPECT_NE(fails(other).find("is not the private key of the certificate in tls.cert_file"),
            std::string::npos)
      << fails(other);
  const fs::path junk = dir / "junk.pem";
  std::ofstream(junk) << "not a certificate\n";
  TlsConfig bad_cert = c;
  bad_cert.cert_file = junk.string();
  EXPECT_NE(fails(bad_cert).find("tls.cert_file " + junk.string() + ": not a PEM certificate"),
            std::string::npos)
      << fails(bad_cert);
  TlsConfig bad_ca = c;
  bad_ca.client_ca_file = junk.string();
  EXPECT_NE(fails(bad_ca).find("tls.client_ca_file " + junk.string()), std::string::npos)
      << fails(bad_ca);
  // The daemon stops at start with the same message (exit 2: a configuration error).
  const auto d = make_temp_dir("tls-bad-start");
  Daemon::Options o;
  o.wait_ready = false;
  o.extra_args = {"--listen",
                  "tcp:127.0.0.1:" + std::to_string(free_port()),
                  "--operator-token-file",
                  write_token(d).string(),
                  "--tls-cert-file",
                  pki().server_crt().string(),
                  "--tls-key-file",
                  loose.string()};
  Daemon daemon(d, o);
  EXPECT_EQ(daemon.wait_exit(20.0), 2);
  EXPECT_NE(daemon.log_text().find("tls.key_file " + loose.string() + ": mode 0644"),
            std::string::npos)
      << daemon.log_text();
}

TEST(TlsConfigErrors, TheTlsKeysAreReadFromTheFileAndTheFlagsAndMustComeTogether) {
  const fs::path dir = make_temp_dir("tls-keys");
  const fs::path f = dir / "c.toml";
  std::ofstream(f) << "[api]\nlisten = [\"tcp:0.0.0.0:7450\"]\n[tls]\ncert_file = \"/x/s.crt\"\n"
                      "key_file = \"/x/s.key\"\nclient_ca_file = \"/x/ca.crt\"\n"
                      "[io]\nhandshake_timeout_s = 2.5\n";
  const auto c = contourd::daemon::load_config_file(f.string());
  EXPECT_EQ(c.tls.cert_file, "/x/s.crt");
  EXPECT_EQ(c.tls.key_file, "/x/s.key");
  EXPECT_EQ(c.tls.client_ca_file, "/x/ca.crt");
  EXPECT_EQ(c.io.handshake_timeout_s, 2.5);
  // The effective configuration reads back.
  const fs::path back = dir / "back.toml";
  std::ofstream(back) << c.to_toml();
  EXPECT_EQ(contourd::daemon::load_config_file(back.string()).tls.client_ca_file, "/x/ca.crt");
  const auto args = [](std::vector<const char*> a) {
    a.insert(a.begin(), "contourd");
    contourd::daemon::CommandLine cmd;
    return contourd::daemon::parse_command_line(static_cast<int>(a.size()), a.data(), cmd);
  };
  // The file's non-loopback address with the TLS keys given as flags.
  const fs::path nf = dir / "no-tls.toml";
  std::ofstream(nf) << "[api]\nlisten = [\"tcp:0.0.0.0:7450\"]\n";
  EXPECT_THROW((void)contourd::daemon::load_config_file(nf.string()), ConfigError);
  EXPECT_EQ(
      args({"--config", nf.c_str(), "--tls-cert-file", "/x/s.crt", "--tls-key-file", "/x/s.key"})
          .tls.cert_file,
      "/x/s.crt");
  try {
    (void)args({"--tls-key-file", "/x/s.key"});
    FAIL();
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("[tls] needs both cert_file and key_file"),
              std::string::npos)
        << e.what();
  }
  EXPECT_THROW((void)args({"--tls-client-ca-file", "/x/ca.crt"}), ConfigError);
  const fs::path unknown = dir / "unknown.toml";
  std::ofstream(unknown) << "[tls]\ncert = \"/x\"\n";
  try {
    (void)contourd::daemon::load_config_file(unknown.string());
    FAIL();
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("tls.cert"), std::string::npos) << e.what();
  }
}

}  // namespace
