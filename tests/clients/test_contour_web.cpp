// contour-web against the real daemon on the simulated cell: the page and its meta tags, the
// page's files, exports of a traced contour, the page's WebSocket (greeting, the csrf and
// Origin checks, roles), the lease given back after a trace, a daemon restart, and the Foxglove
// endpoint checked with the protocol's published client library (tests/web, node); serving
// over TLS (HTTPS and WSS, with a throwaway self-signed certificate) and its flags.

// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <sys/wait.h>

#include <boost/asio/co_spawn.hpp>
#include <boost/asio/connect.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/redirect_error.hpp>
#include <boost/asio/ssl.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket.hpp>
#include <boost/beast/websocket/ssl.hpp>
#include <chrono>
#include <exception>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <optional>
#include <regex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "daemon_fixture.hpp"

namespace {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace fs = std::filesystem;
using tcp = asio::ip::tcp;
using Json = nlohmann::json;
using contourd::clients::test_support::Daemon;
using contourd::test::DaemonOptions;
using contourd::test::DaemonProcess;
using contourd::test::read_file;
using contourd::test::spawn;
using contourd::test::TempDir;
using Clock = std::chrono::steady_clock;

constexpr auto kWait = std::chrono::seconds(30);

std::uint16_t free_port() {
  asio::io_context io;
  tcp::acceptor a(io, tcp::endpoint(asio::ip::make_address("127.0.0.1"), 0));
  return a.local_endpoint().port();
}

// contour-web as a child process on a free port (--listen 127.0.0.1:0 unless told).
class Web {
 public:
  Web(const std::string& daemon_address, std::vector<std::string> extra = {},
      const std::string& listen = "127.0.0.1:0") {
    std::vector<std::string> args = {CONTOUR_WEB_BIN, "--connect", daemon_address, "--listen",
                                     listen};
    for (auto& a : extra) args.push_back(std::move(a));
    log_ = dir_.path() / "web.log";
    pid_ = spawn(args, log_, log_);
    // It prints the address it serves once it listens.
    const std::regex serving(R"(serving (https?)://([^ /]+):([0-9]+)/)");
    const auto deadline = Clock::now() + kWait;
    for (;;) {
      std::smatch m;
      const std::string text = log();
      if (std::regex_search(text, m, serving)) {
        scheme_ = m[1];
        host_ = m[2];
        port_ = static_cast<std::uint16_t>(std::stoi(m[3]));
        break;
      }
      int st = 0;
      if (::waitpid(pid_, &st, WNOHANG) == pid_) {
        pid_ = -1;
        throw std::runtime_error("contour-web exited at start:\n" + text);
      }
      if (Clock::now() > deadline) throw std::runtime_error("contour-web did not start:\n" + text);
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
  }
  ~Web() {
    if (pid_ > 0) {
      ::kill(pid_, SIGTERM);
      (void)contourd::test::wait_exit(pid_, std::chrono::seconds(10));
    }
  }
  Web(const Web&) = delete;
  Web& operator=(const Web&) = delete;
  [[nodiscard]] std::uint16_t port() const { return port_; }
  [[nodiscard]] std::string log() const { return read_file(log_); }
  // The page's origin: the scheme and host:port it says it serves.
  [[nodiscard]] std::string origin() const {
    return scheme_ + "://" + host_ + ":" + std::to_string(port_);
  }
  [[nodiscard]] const std::string& scheme() const { return scheme_; }

 private:
  TempDir dir_;
  fs::path log_;
  pid_t pid_ = -1;
  std::string scheme_;
  std::string host_;
  std::uint16_t port_ = 0;
};

struct HttpResult {
  unsigned status = 0;
  std::string body;
  std::string content_type;
  std::string disposition;
};

HttpResult get(std::uint16_t port, const std::string& target) {
  asio::io_context io;
  beast::tcp_stream s(io);
  s.expires_after(kWait);
  s.connect(tcp::endpoint(asio::ip::make_address("127.0.0.1"), port));
  http::request<http::empty_body> req{http::verb::get, target, 11};
  req.set(http::field::host, "127.0.0.1:" + std::to_string(port));
  http::write(s, req);
  beast::flat_buffer buf;
  http::response_parser<http::string_body> parser;
  parser.body_limit(64U << 20U);
  http::read(s, buf, parser);
  auto res = parser.release();
  return {res.result_int(), res.body(), std::string(res[http::field::content_type]),
          std::string(res[http::field::content_disposition])};
}

// A WebSocket client with deadlines (asynchronous reads run for a bounded time).
class WsClient {
 public:
  // Connects and upgrades; `origin` empty: no Origin header; ok() says whether it was accepted.
  WsClient(std::uint16_t port, const std::string& protocol, const std::string& origin = {},
           const std::string& target = "/ws")
      : ws_(io_) {
    beast::get_lowest_layer(ws_).connect(tcp::endpoint(asio::ip::make_address("127.0.0.1"), port));
    ws_.set_option(websocket::stream_base::decorator([=](websocket::request_type& req) {
      req.set(http::field::sec_websocket_protocol, protocol);
      if (!origin.empty()) req.set(http::field::origin, origin);
    }));
    beast::error_code ec;
    ws_.handshake(response_, "127.0.0.1:" + std::to_string(port), target, ec);
    ok_ = !ec;
  }
  [[nodiscard]] bool ok() const { return ok_; }
  [[nodiscard]] std::string protocol() const {
    return std::string(response_[http::field::sec_websocket_protocol]);
  }

  void send(const Json& j) { ws_.write(asio::buffer(j.dump())); }

  // The next text message, or nullopt when none arrives in time.
  std::optional<Json> next(std::chrono::milliseconds timeout) {
    std::optional<Json> out;
    bool done = false;
    beast::error_code error;
    buf_.clear();
    ws_.async_read(buf_, [&](beast::error_code ec, std::size_t) {
      done = true;
      error = ec;
    });
    io_.restart();
    io_.run_for(timeout);
    if (!done) {
      beast::get_lowest_layer(ws_).cancel();
      io_.restart();
      io_.run();
      throw std::runtime_error("no WebSocket message within the deadline");
    }
    if (error) throw std::runtime_error("WebSocket read failed: " + error.message());
    return Json::parse(beast::buffers_to_string(buf_.data()));
  }

  // Reads until `pred` holds for a message (returned); fails after kWait.
  Json wait_for(const std::function<bool(const Json&)>& pred, const std::string& what) {
    const auto deadline = Clock::now() + kWait;
    while (Clock::now() < deadline) {
      const auto left =
          std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
      Json j;
      try {
        j = *next(left);
      } catch (const std::runtime_error& e) {
        std::string last;
        for (std::size_t i = seen_.size() > 5 ? seen_.size() - 5 : 0; i < seen_.size(); ++i)
          last += seen_[i].dump().substr(0, 200) + "\n";
        throw std::runtime_error(std::string(e.what()) + " waiting for a message " + what +
                                 "; the last ones:\n" + last);
      }
      seen_.push_back(j);
      if (pred(j)) return j;
    }
    throw std::runtime_error("no message " + what + " within 30 s");
  }
  Json wait_type(const std::string& type) {
    return wait_for([&](const Json& j) { return j.value("type", "") == type; }, "of type " + type);
  }
  [[nodiscard]] const std::vector<Json>& seen() const { return seen_; }

 private:
  asio::io_context io_;
  websocket::stream<beast::tcp_stream> ws_;
  websocket::response_type response_;
  beast::flat_buffer buf_;
  bool ok_ = false;
  std::vector<Json> seen_;
};

std::string meta(const std::string& html, const std::string& name) {
  const std::regex re("<meta name=\"" + name + "\" content=\"([^\"]*)\">");
  std::smatch m;
  return std::regex_search(html, m, re) ? std::string(m[1]) : std::string("<missing>");
}

// One daemon and one contour-web for the suite: a trace is the costly part.
class ContourWeb : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    daemon = new Daemon();
    web = new Web(daemon->address());
  }
  static void TearDownTestSuite() {
    trace_page.reset();
    delete web;
    delete daemon;
  }
  // A page's connection, read up to its first status.
  static std::unique_ptr<WsClient> page() {
    auto c = std::make_unique<WsClient>(web->port(), "contour-web.v1", web->origin());
    EXPECT_TRUE(c->ok()) << "upgrade refused\n" << web->log();
    return c;
  }
  static std::string csrf() { return meta(get(web->port(), "/").body, "contour-csrf"); }

  // Traces once for the suite through the page's start_trace; returns the contour's id.
  static std::string traced_contour() {
    static std::string id;
    if (!id.empty()) return id;
    trace_page = page();
    auto& c = trace_page;
    c->wait_for([](const Json& j) { return j["type"] == "daemon" && j["connected"] == true; },
                "daemon connected");
    c->send({{"type", "action"},
             {"id", 7},
             {"csrf", csrf()},
             {"action", "start_trace"},
             {"args", {{"mode", "continuous"}}}});
    const Json reply =
        c->wait_for([](const Json& j) { return j["type"] == "reply" && j["id"] == 7; }, "reply 7");
    EXPECT_TRUE(reply["ok"].get<bool>()) << reply.dump();
    const std::string contour_id = reply["result"]["contour_id"].get<std::string>();
    // Done when the list shows it stored, no longer in progress.
    c->wait_for(
        [&](const Json& j) {
          if (j["type"] != "contours") return false;
          for (const auto& info : j["contours"]) {
            if (info["id"] == contour_id && !info["in_progress"].get<bool>()) {
              traced_points = info["point_count"].get<std::size_t>();
              return true;
            }
          }
          return false;
        },
        "with contour " + contour_id + " stored");
    id = contour_id;
    return id;
  }

  static Daemon* daemon;
  static Web* web;
  static std::unique_ptr<WsClient> trace_page;  // the page that started the trace
  static std::size_t traced_points;
};
Daemon* ContourWeb::daemon = nullptr;
Web* ContourWeb::web = nullptr;
std::unique_ptr<WsClient> ContourWeb::trace_page;
std::size_t ContourWeb::traced_points = 0;

TEST_F(ContourWeb, GreetsAPageWithHelloDaemonConfigAndStatus) {
  auto c = page();
  EXPECT_EQ(c->protocol(), "contour-web.v1");
  const Json hello = *c->next(kWait);
  EXPECT_EQ(hello["type"], "hello") << hello.dump();
  EXPECT_FALSE(hello["version"].get<std::string>().empty());
  c->wait_for([](const Json& j) { return j["type"] == "daemon" && j["connected"] == true; },
              "daemon connected");
  const Json config = c->wait_type("config");
  EXPECT_EQ(config["config"]["backend"], "sim");
  const Json status = c->wait_type("status");
  EXPECT_EQ(status["status"]["backend"], "sim");
  EXPECT_TRUE(status["status"].contains("force_x_n"));
  EXPECT_EQ(status["status"]["role"], "operator");
  c->wait_type("contours");
}

TEST_F(ContourWeb, ServesThePageWithRoleAndCsrfFilledIn) {
  // The role is the daemon connection's, known once a status arrived.
  page()->wait_type("status");
  const HttpResult r = get(web->port(), "/");
  EXPECT_EQ(r.status, 200U);
  EXPECT_NE(r.content_type.find("text/html"), std::string::npos);
  EXPECT_EQ(meta(r.body, "contour-role"), "operator");
  EXPECT_TRUE(std::regex_match(meta(r.body, "contour-csrf"), std::regex("[0-9a-f]{64}")))
      << meta(r.body, "contour-csrf");
  EXPECT_EQ(r.body.find("{{"), std::string::npos);
  EXPECT_EQ(get(web->port(), "/healthz").body, "ok");
}

TEST_F(ContourWeb, ServesThePageFilesCompiledIn) {
  int served = 0;
  for (const auto& e : fs::directory_iterator(CONTOUR_WEB_PAGE_DIR)) {
    const std::string name = e.path().filename().string();
    if (name == "index.html") continue;
    const HttpResult r = get(web->port(), "/static/" + name);
    EXPECT_EQ(r.status, 200U) << name;
    EXPECT_EQ(r.body, read_file(e.path())) << name;
    ++served;
  }
  EXPECT_GT(served, 0) << "no page files beside index.html in " << CONTOUR_WEB_PAGE_DIR;
  EXPECT_EQ(get(web->port(), "/static/no-such-file.js").status, 404U);
  EXPECT_EQ(get(web->port(), "/static/../CMakeLists.txt").status, 404U);
  EXPECT_EQ(get(web->port(), "/nowhere").status, 404U);
}

// The HTTP status of a WebSocket upgrade request to /ws from `origin`.
unsigned upgrade_status(std::uint16_t port, const std::string& origin) {
  asio::io_context io;
  beast::tcp_stream s(io);
  s.connect(tcp::endpoint(asio::ip::make_address("127.0.0.1"), port));
  http::request<http::empty_body> req{http::verb::get, "/ws", 11};
  req.set(http::field::host, "127.0.0.1:" + std::to_string(port));
  req.set(http::field::connection, "Upgrade");
  req.set(http::field::upgrade, "websocket");
  req.set(http::field::sec_websocket_version, "13");
  req.set(http::field::sec_websocket_key, "dGhlIHNhbXBsZSBub25jZQ==");
  req.set(http::field::sec_websocket_protocol, "contour-web.v1");
  req.set(http::field::origin, origin);
  http::write(s, req);
  beast::flat_buffer buf;
  http::response<http::string_body> res;
  http::read(s, buf, res);
  return res.result_int();
}

TEST_F(ContourWeb, RefusesAWebSocketFromAForeignOrigin) {
  EXPECT_EQ(upgrade_status(web->port(), "http://evil.example:8080"), 403U);
  EXPECT_EQ(upgrade_status(web->port(), "http://127.0.0.1:1"), 403U);  // another port
  WsClient foreign(web->port(), "contour-web.v1", "http://evil.example:8080");
  EXPECT_FALSE(foreign.ok());
  EXPECT_EQ(upgrade_status(web->port(), web->origin()), 101U);
  WsClient localhost(web->port(), "contour-web.v1",
                     "http://localhost:" + std::to_string(web->port()));
  EXPECT_TRUE(localhost.ok());
  WsClient no_origin(web->port(), "contour-web.v1");
  EXPECT_TRUE(no_origin.ok());
}

TEST_F(ContourWeb, RefusesAnActionWithABadCsrfToken) {
  auto c = page();
  c->send({{"type", "action"}, {"id", 3}, {"csrf", "not-the-token"}, {"action", "home"}});
  const Json r =
      c->wait_for([](const Json& j) { return j["type"] == "reply" && j["id"] == 3; }, "reply 3");
  EXPECT_FALSE(r["ok"].get<bool>());
  EXPECT_EQ(r["code"], "FORBIDDEN");
  c->send({{"type", "action"}, {"id", 4}, {"action", "estop"}});
  const Json r4 =
      c->wait_for([](const Json& j) { return j["type"] == "reply" && j["id"] == 4; }, "reply 4");
  EXPECT_EQ(r4["code"], "FORBIDDEN");
  c->send({{"type", "action"},
           {"id", 5},
           {"csrf", csrf()},
           {"action", "start_trace"},
           {"args", {{"mode", "sideways"}}}});
  const Json r5 =
      c->wait_for([](const Json& j) { return j["type"] == "reply" && j["id"] == 5; }, "reply 5");
  EXPECT_EQ(r5["code"], "INVALID_ARGUMENT");
  EXPECT_NE(r5["message"].get<std::string>().find("args.mode"), std::string::npos) << r5.dump();
  // A page sends the artefact's text; a path is not read on contour-web's host for it.
  c->send({{"type", "action"},
           {"id", 6},
           {"csrf", csrf()},
           {"action", "calibrate"},
           {"args", {{"artefact", "/etc/passwd"}}}});
  const Json r6 =
      c->wait_for([](const Json& j) { return j["type"] == "reply" && j["id"] == 6; }, "reply 6");
  EXPECT_EQ(r6["code"], "INVALID_ARGUMENT");
  EXPECT_NE(r6["message"].get<std::string>().find("args.artefact_json"), std::string::npos)
      << r6.dump();
}

TEST_F(ContourWeb, ExportsATracedContourInEveryFormat) {
  const std::string id = traced_contour();
  const HttpResult csv = get(web->port(), "/export/" + id + ".csv");
  ASSERT_EQ(csv.status, 200U) << csv.body;
  EXPECT_EQ(csv.disposition, "attachment; filename=\"contour-" + id + ".csv\"");
  std::istringstream lines(csv.body);
  std::string header;
  std::getline(lines, header);
  EXPECT_EQ(header.rfind("seq,t_s,x_mm,y_mm", 0), 0U) << header;
  int rows = 0;
  for (std::string line; std::getline(lines, line);) {
    const std::size_t commas = static_cast<std::size_t>(std::count(line.begin(), line.end(), ','));
    EXPECT_EQ(commas, static_cast<std::size_t>(std::count(header.begin(), header.end(), ',')));
    ++rows;
  }
  const HttpResult json = get(web->port(), "/export/" + id + ".json");
  ASSERT_EQ(json.status, 200U);
  const Json doc = Json::parse(json.body);
  EXPECT_EQ(doc["format"], "contourd.contour");
  EXPECT_GT(doc["point_count"].get<int>(), 10);
  EXPECT_EQ(doc["point_count"].get<int>(), rows);
  const HttpResult svg = get(web->port(), "/export/" + id + ".svg");
  ASSERT_EQ(svg.status, 200U);
  EXPECT_EQ(svg.content_type, "image/svg+xml");
  EXPECT_NE(svg.body.find("<polyline id=\"contour\""), std::string::npos);
  const HttpResult dxf = get(web->port(), "/export/" + id + ".dxf");
  ASSERT_EQ(dxf.status, 200U);
  EXPECT_NE(dxf.body.find("LWPOLYLINE"), std::string::npos);

  const HttpResult missing = get(web->port(), "/export/987654.csv");
  EXPECT_EQ(missing.status, 404U);
  EXPECT_NE(missing.body.find("987654"), std::string::npos) << missing.body;
  EXPECT_EQ(get(web->port(), "/export/abc.csv").status, 400U);
  EXPECT_EQ(get(web->port(), "/export/" + id + ".pdf").status, 400U);
}

TEST_F(ContourWeb, GivesTheLeaseBackOnceTheTraceIsOverAndAnswersGetContour) {
  const std::string id = traced_contour();
  auto c = page();
  const Json free = c->wait_for(
      [](const Json& j) {
        return j["type"] == "status" && j["status"]["activity"] == "ACTIVITY_IDLE" &&
               j["status"]["lease_held"] == false;
      },
      "status with the lease free");
  EXPECT_EQ(free["status"]["you_hold_control"], false);
  c->send({{"type", "get_contour"}, {"id", 11}, {"contour_id", id}});
  const Json got = c->wait_for(
      [](const Json& j) {
        return (j["type"] == "contour" || j["type"] == "reply") && j["id"] == 11;
      },
      "the contour");
  ASSERT_EQ(got["type"], "contour") << got.dump();
  EXPECT_EQ(got["info"]["id"], id);
  EXPECT_EQ(got["points"].size(), got["info"]["point_count"].get<std::size_t>());
  EXPECT_TRUE(got["comparison"].is_null());  // a trace has no parent
  c->send({{"type", "get_contour"}, {"id", 12}, {"contour_id", "987654"}});
  const Json none =
      c->wait_for([](const Json& j) { return j["type"] == "reply" && j["id"] == 12; }, "reply 12");
  EXPECT_EQ(none["code"], "NOT_FOUND");
}

TEST_F(ContourWeb, StreamsATracesPointsOnceInOrderAndNamesItselfAsTheLeaseHolder) {
  const std::string id = traced_contour();
  ASSERT_GT(traced_points, 10U);
  // Every point of the trace reaches the page that watched it, each once, in order (the last
  // increments may follow the list that shows the contour stored).
  std::size_t received = 0;
  bool named = false;
  const std::string name = "contour-web 127.0.0.1:" + std::to_string(web->port());
  auto count = [&](const Json& j) {
    if (j["type"] == "status" && j["status"]["lease_holder"].get<std::string>().find(name) == 0)
      named = true;
    if (j["type"] != "points" || j["contour_id"] != id) return;
    EXPECT_EQ(j["offset"].get<std::size_t>(), received) << "points out of order or repeated";
    received = j["offset"].get<std::size_t>() + j["points"].size();
  };
  for (const Json& j : trace_page->seen()) count(j);
  if (received < traced_points) {
    trace_page->wait_for(
        [&](const Json& j) {
          count(j);
          return received >= traced_points;
        },
        "with the trace's last points");
  }
  EXPECT_EQ(received, traced_points);
  EXPECT_TRUE(named) << "no status named " << name << " as the lease holder during the trace";
  // A page that connects later is sent the contour's points so far in one message.
  auto late = page();
  const Json points = late->wait_type("points");
  EXPECT_EQ(points["contour_id"], id);
  EXPECT_EQ(points["offset"], 0);
  EXPECT_EQ(points["points"].size(), traced_points);
  EXPECT_TRUE(points["points"][0].contains("raw_x_mm"));
}

// A token file of mode 0600.
fs::path write_token(const fs::path& dir, const std::string& name, const std::string& token) {
  const fs::path p = dir / name;
  std::ofstream(p) << token << "\n";
  fs::permissions(p, fs::perms::owner_read | fs::perms::owner_write);
  return p;
}

TEST(ContourWebRoles, AViewerTokenGivesAViewerPageThatMayOnlyEStop) {
  TempDir tokens;
  const auto op = write_token(tokens.path(), "op.token", "web-test-operator-token-0123");
  const auto view = write_token(tokens.path(), "view.token", "web-test-viewer-token-0123");
  const std::uint16_t port = free_port();
  Daemon daemon({"--listen", "tcp:127.0.0.1:" + std::to_string(port), "--operator-token-file",
                 op.string(), "--viewer-token-file", view.string()});
  Web web("tcp:127.0.0.1:" + std::to_string(port), {"--token-file", view.string()});
  WsClient c(web.port(), "contour-web.v1", web.origin());
  ASSERT_TRUE(c.ok());
  const Json status = c.wait_type("status");
  EXPECT_EQ(status["status"]["role"], "viewer");
  const HttpResult page = get(web.port(), "/");
  EXPECT_EQ(meta(page.body, "contour-role"), "viewer");
  const std::string token = meta(page.body, "contour-csrf");
  c.send({{"type", "action"}, {"id", 1}, {"csrf", token}, {"action", "start_trace"}});
  const Json denied =
      c.wait_for([](const Json& j) { return j["type"] == "reply" && j["id"] == 1; }, "reply 1");
  EXPECT_FALSE(denied["ok"].get<bool>());
  EXPECT_EQ(denied["code"], "PERMISSION_DENIED");
  c.send({{"type", "action"}, {"id", 2}, {"csrf", token}, {"action", "estop"}});
  const Json stopped =
      c.wait_for([](const Json& j) { return j["type"] == "reply" && j["id"] == 2; }, "reply 2");
  EXPECT_TRUE(stopped["ok"].get<bool>()) << stopped.dump();
  c.wait_for(
      [](const Json& j) { return j["type"] == "status" && j["status"]["fault"] == "FAULT_ESTOP"; },
      "status with the e-stop fault");
}

TEST(ContourWebDaemonRestart, TellsPagesWhenTheDaemonGoesAndComesBack) {
  TempDir dir;
  DaemonOptions o;
  DaemonProcess daemon(dir.path(), o);
  Web web("unix:" + daemon.socket_path());
  WsClient c(web.port(), "contour-web.v1", web.origin());
  ASSERT_TRUE(c.ok());
  c.wait_for([](const Json& j) { return j["type"] == "daemon" && j["connected"] == true; },
             "daemon connected");
  c.wait_type("status");
  ASSERT_EQ(daemon.stop(SIGKILL, 10.0), 128 + SIGKILL);
  const Json gone =
      c.wait_for([](const Json& j) { return j["type"] == "daemon" && j["connected"] == false; },
                 "daemon not connected");
  EXPECT_FALSE(gone["message"].get<std::string>().empty());
  EXPECT_EQ(gone["address"], "unix:" + daemon.socket_path());
  // An action while it is away is answered, not left waiting.
  c.send({{"type", "action"},
          {"id", 9},
          {"csrf", meta(get(web.port(), "/").body, "contour-csrf")},
          {"action", "estop"}});
  const Json r9 =
      c.wait_for([](const Json& j) { return j["type"] == "reply" && j["id"] == 9; }, "reply 9");
  EXPECT_EQ(r9["code"], "UNAVAILABLE");
  daemon.start();
  c.wait_for([](const Json& j) { return j["type"] == "daemon" && j["connected"] == true; },
             "daemon connected again");
  c.wait_type("config");
  c.wait_type("status");
}

TEST(ContourWebFoxglove, ThePublishedClientSeesChannelsSubscribesAndDecodes) {
  const fs::path tests_web = fs::path(CONTOUR_WEB_TESTS_DIR);
  if (!fs::exists(CONTOUR_WEB_NODE)) GTEST_SKIP() << "node is not installed";
  if (!fs::exists(tests_web / "node_modules" / "@foxglove" / "ws-protocol"))
    GTEST_SKIP() << "tests/web/node_modules is not installed (npm ci in tests/web)";
  Daemon daemon;
  Web web(daemon.address());
  TempDir out;
  // A recorded contour, so that the contour channel has a line to send.
  const auto traced =
      contourd::test::run({CONTOURCTL_BIN, "--connect", daemon.address(), "trace", "--wait"},
                          out.path(), {}, std::chrono::seconds(60));
  ASSERT_EQ(traced.exit_code, 0) << traced.out << traced.err;
  const auto r =
      contourd::test::run({CONTOUR_WEB_NODE, (tests_web / "foxglove_client.mjs").string(),
                           "ws://127.0.0.1:" + std::to_string(web.port()), "--expect-contour"},
                          out.path(), {}, std::chrono::seconds(60));
  EXPECT_EQ(r.exit_code, 0) << r.out << r.err << web.log();
  EXPECT_NE(r.out.find("decoded contour.v1.Status"), std::string::npos) << r.out << r.err;
  EXPECT_NE(r.out.find("decoded foxglove.SceneUpdate"), std::string::npos) << r.out << r.err;
}

// A throwaway self-signed certificate for 127.0.0.1 and localhost, made with the openssl
// command; its key is private to the owner (contour-web refuses a key others may read).
struct SelfSigned {
  TempDir dir;
  fs::path cert = dir.path() / "web.crt";
  fs::path key = dir.path() / "web.key";
  SelfSigned() {
    const fs::path log = dir.path() / "openssl.log";
    const std::string cmd =
        "openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days 2 "
        "-subj /CN=contour-web-test -addext subjectAltName=IP:127.0.0.1,DNS:localhost -keyout '" +
        key.string() + "' -out '" + cert.string() + "' >'" + log.string() + "' 2>&1";
    if (std::system(cmd.c_str()) != 0)
      throw std::runtime_error("openssl req failed (Debian package openssl):\n" + read_file(log));
    fs::permissions(key, fs::perms::owner_read | fs::perms::owner_write);
  }
};

// A client context that trusts only `ca` and checks the server's name is 127.0.0.1.
asio::ssl::context trusting(const fs::path& ca) {
  asio::ssl::context ctx(asio::ssl::context::tls_client);
  ctx.load_verify_file(ca.string());
  ctx.set_verify_mode(asio::ssl::verify_peer);
  ctx.set_verify_callback(asio::ssl::host_name_verification("127.0.0.1"));
  return ctx;
}

template <class T>
T run_coroutine(asio::awaitable<T> a) {
  asio::io_context io;
  std::optional<T> out;
  std::exception_ptr error;
  asio::co_spawn(io, std::move(a), [&](std::exception_ptr e, T v) {
    error = e;
    if (!e) out = std::move(v);
  });
  io.run();
  if (error) std::rethrow_exception(error);
  return std::move(*out);
}

using TlsStream = beast::ssl_stream<beast::tcp_stream>;

asio::awaitable<HttpResult> https_get_on(asio::ssl::context& ctx, std::uint16_t port,
                                         std::string target) {
  TlsStream s(co_await asio::this_coro::executor, ctx);
  beast::get_lowest_layer(s).expires_after(kWait);
  co_await beast::get_lowest_layer(s).async_connect(
      tcp::endpoint(asio::ip::make_address("127.0.0.1"), port), asio::use_awaitable);
  co_await s.async_handshake(asio::ssl::stream_base::client, asio::use_awaitable);
  http::request<http::empty_body> req{http::verb::get, target, 11};
  req.set(http::field::host, "127.0.0.1:" + std::to_string(port));
  co_await http::async_write(s, req, asio::use_awaitable);
  beast::flat_buffer buf;
  http::response_parser<http::string_body> parser;
  co_await http::async_read(s, buf, parser, asio::use_awaitable);
  auto res = parser.release();
  co_return HttpResult{res.result_int(), res.body(), std::string(res[http::field::content_type]),
                       std::string(res[http::field::content_disposition])};
}

HttpResult https_get(asio::ssl::context& ctx, std::uint16_t port, const std::string& target) {
  return run_coroutine(https_get_on(ctx, port, target));
}

// A WSS upgrade to /ws (contour-web.v1) with `origin`: the first message, or
// {"refused": HTTP status} when the upgrade is declined.
asio::awaitable<Json> wss_first_on(asio::ssl::context& ctx, std::uint16_t port,
                                   std::string origin) {
  websocket::stream<TlsStream> ws(co_await asio::this_coro::executor, ctx);
  beast::get_lowest_layer(ws).expires_after(kWait);
  co_await beast::get_lowest_layer(ws).async_connect(
      tcp::endpoint(asio::ip::make_address("127.0.0.1"), port), asio::use_awaitable);
  co_await ws.next_layer().async_handshake(asio::ssl::stream_base::client, asio::use_awaitable);
  ws.set_option(websocket::stream_base::decorator([origin](websocket::request_type& req) {
    req.set(http::field::sec_websocket_protocol, "contour-web.v1");
    req.set(http::field::origin, origin);
  }));
  websocket::response_type res;
  beast::error_code ec;
  co_await ws.async_handshake(res, "127.0.0.1:" + std::to_string(port), "/ws",
                              asio::redirect_error(asio::use_awaitable, ec));
  if (ec == websocket::error::upgrade_declined) co_return Json{{"refused", res.result_int()}};
  if (ec) throw beast::system_error(ec);
  beast::flat_buffer buf;
  co_await ws.async_read(buf, asio::use_awaitable);
  co_return Json::parse(beast::buffers_to_string(buf.data()));
}

Json wss_first(asio::ssl::context& ctx, std::uint16_t port, const std::string& origin) {
  return run_coroutine(wss_first_on(ctx, port, origin));
}

TEST(ContourWebTls, ServesThePageAndItsWebSocketOverTlsAndNothingInClear) {
  const SelfSigned tls;
  Daemon daemon;
  Web web(daemon.address(), {"--tls-cert", tls.cert.string(), "--tls-key", tls.key.string()});
  ASSERT_EQ(web.scheme(), "https") << web.log();
  auto ctx = trusting(tls.cert);

  const HttpResult page = https_get(ctx, web.port(), "/");
  EXPECT_EQ(page.status, 200U);
  EXPECT_EQ(meta(page.body, "contour-csrf").size(), 64U) << page.body.substr(0, 400);
  EXPECT_NE(meta(page.body, "contour-role"), "<missing>");

  const Json hello = wss_first(ctx, web.port(), web.origin());
  EXPECT_EQ(hello.value("type", ""), "hello") << hello.dump();
  EXPECT_FALSE(hello.value("version", "").empty()) << hello.dump();
  // The page's origin is https now: the same host and port over http is another origin.
  const Json plain_origin =
      wss_first(ctx, web.port(), "http://127.0.0.1:" + std::to_string(web.port()));
  EXPECT_EQ(plain_origin.value("refused", 0U), 403U) << plain_origin.dump();

  bool answered_in_clear = false;
  try {
    const HttpResult clear = get(web.port(), "/");
    answered_in_clear = true;
    ADD_FAILURE() << "a plain HTTP request got status " << clear.status;
  } catch (const boost::system::system_error&) {
  }
  EXPECT_FALSE(answered_in_clear);
  // It still serves over TLS after the clear attempt.
  EXPECT_EQ(https_get(ctx, web.port(), "/healthz").body, "ok");
}

TEST(ContourWebTls, ListensBeyondLoopbackWithTls) {
  const SelfSigned tls;
  Web web("unix:" + (tls.dir.path() / "no-daemon.sock").string(),
          {"--tls-cert", tls.cert.string(), "--tls-key", tls.key.string()}, "0.0.0.0:0");
  EXPECT_EQ(web.origin(), "https://0.0.0.0:" + std::to_string(web.port()));
  auto ctx = trusting(tls.cert);
  const HttpResult health = https_get(ctx, web.port(), "/healthz");
  EXPECT_EQ(health.status, 200U);
  EXPECT_EQ(health.body, "ok");
}

TEST(ContourWebFlags, RefusesBadFlagsAndNonLoopbackAddressesWithAClearError) {
  TempDir dir;
  const SelfSigned tls;
  const SelfSigned other;
  const std::string cert = tls.cert.string();
  const std::string key = tls.key.string();
  const std::string missing_key = (dir.path() / "none.key").string();
  const std::string not_pem = (dir.path() / "not-pem.crt").string();
  std::ofstream(not_pem) << "not a certificate\n";
  const std::string open_key = (dir.path() / "open.key").string();
  fs::copy_file(tls.key, open_key);
  fs::permissions(open_key, fs::perms::owner_read | fs::perms::owner_write | fs::perms::group_read |
                                fs::perms::others_read);
  struct Case {
    std::vector<std::string> args;
    std::string says;
  };
  const std::vector<Case> cases = {
      {{"--listen", "0.0.0.0:0"}, "give --tls-cert FILE --tls-key FILE"},
      {{"--tls-cert", cert}, "--tls-cert needs --tls-key"},
      {{"--tls-key", key}, "--tls-key needs --tls-cert"},
      {{"--tls-cert", cert, "--tls-key", missing_key},
       "--tls-key " + missing_key + ": cannot open"},
      {{"--tls-cert", not_pem, "--tls-key", key}, "--tls-cert " + not_pem + ": not a PEM"},
      {{"--tls-cert", cert, "--tls-key", open_key}, "chmod 600 " + open_key},
      {{"--tls-cert", cert, "--tls-key", other.key.string()}, "is not the private key of"},
      {{"--listen", "192.0.2.1:8080"}, "not a loopback address"},
      {{"--listen", "127.0.0.1"}, "expected HOST:PORT"},
      {{"--listen", "127.0.0.1:99999"}, "not a number 0..65535"},
      {{"--listen", "example.org:80"}, "not an IP address"},
      {{"--connect", "ftp:x"}, "--connect"},
      {{"--tls", "--connect", "unix:/tmp/x.sock"}, "Unix socket"},
      {{"--token-file", (dir.path() / "none").string()}, "--token-file"},
      {{"--frobnicate"}, "unknown argument '--frobnicate'"},
      {{"--listen"}, "--listen needs a value"},
  };
  for (const Case& c : cases) {
    std::vector<std::string> argv = {CONTOUR_WEB_BIN};
    argv.insert(argv.end(), c.args.begin(), c.args.end());
    const auto r = contourd::test::run(argv, dir.path(), {}, std::chrono::seconds(10));
    EXPECT_EQ(r.exit_code, 2) << c.args[0] << "\n" << r.err;
    EXPECT_NE(r.err.find(c.says), std::string::npos) << r.err;
  }
}

}  // namespace
