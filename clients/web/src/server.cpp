#include "server.hpp"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/descriptor.pb.h>
#include <google/protobuf/util/json_util.h>
#include <openssl/crypto.h>
#include <openssl/err.h>
#include <openssl/evp.h>
#include <openssl/rand.h>
#include <openssl/ssl.h>
#include <openssl/x509.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/ssl/context.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket.hpp>
#include <boost/beast/websocket/ssl.hpp>
#include <cerrno>
#include <charconv>
#include <chrono>
#include <cstring>
#include <deque>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include "assets.hpp"
#include "contourd/clients/export.hpp"
#include "foxglove/schemas.pb.h"
#include "send_queue.hpp"

namespace contourd::web {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace v1 = contour::v1;
namespace cc = contourd::clients;
using tcp = asio::ip::tcp;
using Json = nlohmann::json;
using Frame = std::shared_ptr<const std::string>;
using TlsStream = beast::ssl_stream<beast::tcp_stream>;

namespace {

// A page that lets this much pile up unsent is too slow to keep: it is dropped (it reconnects).
constexpr std::size_t kMaxQueuedBytes = 32U << 20U;
constexpr std::size_t kMaxPageMessageBytes = 1U << 20U;
constexpr auto kOutlinePeriod = std::chrono::milliseconds(250);

// Protobuf's JSON mapping with the proto field names and every field present, as the page reads.
std::string pjson(const google::protobuf::Message& m) {
  google::protobuf::util::JsonPrintOptions o;
  o.preserve_proto_field_names = true;
  o.always_print_primitive_fields = true;
  std::string out;
  (void)google::protobuf::util::MessageToJsonString(m, &out, o);
  return out;
}

// The message in a Response's body oneof as JSON ("{}" for none).
std::string body_json(const v1::Response& resp) {
  const auto* oneof = v1::Response::descriptor()->FindOneofByName("body");
  const auto* field = resp.GetReflection()->GetOneofFieldDescriptor(resp, oneof);
  if (field == nullptr || field->cpp_type() != google::protobuf::FieldDescriptor::CPPTYPE_MESSAGE)
    return "{}";
  return pjson(resp.GetReflection()->GetMessage(resp, field));
}

// 32 bytes from OpenSSL's generator as hex: the page's csrf token, the Foxglove session id.
std::string random_token() {
  std::array<unsigned char, 32> bytes{};
  if (RAND_bytes(bytes.data(), static_cast<int>(bytes.size())) != 1)
    throw std::runtime_error("contour-web: OpenSSL's random generator failed");
  static constexpr char kHex[] = "0123456789abcdef";
  std::string out;
  for (unsigned char b : bytes) {
    out.push_back(kHex[b >> 4U]);
    out.push_back(kHex[b & 0xFU]);
  }
  return out;
}

// Compares in time independent of where the texts differ, so the token cannot be guessed
// character by character from the answer's timing.
bool same_token(std::string_view a, std::string_view b) {
  return a.size() == b.size() && CRYPTO_memcmp(a.data(), b.data(), a.size()) == 0;
}

std::string base64(std::string_view in) {
  std::string out(4 * ((in.size() + 2) / 3) + 1, '\0');
  const int n = EVP_EncodeBlock(reinterpret_cast<unsigned char*>(out.data()),
                                reinterpret_cast<const unsigned char*>(in.data()),
                                static_cast<int>(in.size()));
  out.resize(static_cast<std::size_t>(n));
  return out;
}

// The FileDescriptorSet of `d`'s file and every file it imports, imports first.
std::string descriptor_set(const google::protobuf::Descriptor* d) {
  google::protobuf::FileDescriptorSet set;
  std::set<std::string> seen;
  std::function<void(const google::protobuf::FileDescriptor*)> add =
      [&](const google::protobuf::FileDescriptor* f) {
        if (!seen.insert(f->name()).second) return;
        for (int i = 0; i < f->dependency_count(); ++i) add(f->dependency(i));
        f->CopyTo(set.add_file());
      };
  add(d->file());
  return set.SerializeAsString();
}

std::string content_type(std::string_view name) {
  const auto dot = name.rfind('.');
  const std::string_view ext = dot == std::string_view::npos ? "" : name.substr(dot + 1);
  if (ext == "html") return "text/html; charset=utf-8";
  if (ext == "js" || ext == "mjs") return "text/javascript; charset=utf-8";
  if (ext == "css") return "text/css; charset=utf-8";
  if (ext == "svg") return "image/svg+xml";
  if (ext == "png") return "image/png";
  if (ext == "ico") return "image/x-icon";
  if (ext == "json" || ext == "map") return "application/json";
  if (ext == "woff2") return "font/woff2";
  return "application/octet-stream";
}

void replace_all(std::string& s, std::string_view from, std::string_view to) {
  for (std::size_t p = s.find(from); p != std::string::npos; p = s.find(from, p + to.size()))
    s.replace(p, from.size(), to);
}

// An id from JSON: a non-negative integer or its decimal text (64-bit ids arrive as strings).
std::optional<std::uint64_t> json_id(const Json& j) {
  if (j.is_number_unsigned()) return j.get<std::uint64_t>();
  if (j.is_number_integer() && j.get<std::int64_t>() >= 0) return j.get<std::uint64_t>();
  if (j.is_string()) {
    const auto& s = j.get_ref<const std::string&>();
    std::uint64_t v = 0;
    const auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
    if (ec == std::errc() && p == s.data() + s.size() && !s.empty()) return v;
  }
  return std::nullopt;
}

// A bad request from the page: reply INVALID_ARGUMENT with this message.
struct BadArgument : std::runtime_error {
  using std::runtime_error::runtime_error;
};

double arg_number(const Json& args, const char* name) {
  const auto it = args.find(name);
  if (!it->is_number()) throw BadArgument(std::string("args.") + name + " must be a number");
  return it->get<double>();
}

std::uint64_t arg_id(const Json& args, const char* name) {
  const auto it = args.find(name);
  if (it == args.end()) throw BadArgument(std::string("args.") + name + " is missing");
  const auto id = json_id(*it);
  if (!id) throw BadArgument(std::string("args.") + name + " must be a contour id (a number)");
  return *id;
}

std::string reply_json(const Json& id, bool ok, std::string_view code, std::string_view message,
                       const std::string& result_json = "{}") {
  Json j = {{"type", "reply"}, {"id", id}, {"ok", ok}, {"code", code}, {"message", message}};
  std::string s = j.dump();
  s.pop_back();
  return s + ",\"result\":" + result_json + "}";
}

std::uint64_t now_ns() {
  return static_cast<std::uint64_t>(std::chrono::duration_cast<std::chrono::nanoseconds>(
                                        std::chrono::system_clock::now().time_since_epoch())
                                        .count());
}

void set_stamp(google::protobuf::Timestamp* t, std::uint64_t ns) {
  t->set_seconds(static_cast<std::int64_t>(ns / 1000000000U));
  t->set_nanos(static_cast<std::int32_t>(ns % 1000000000U));
}

// What the server's lists hold of a session, whichever stream (plain or TLS) it runs on.
struct PageSink {
  virtual ~PageSink() = default;
  virtual void deliver(Frame data, int slot) = 0;
};
struct FoxSink {
  virtual ~FoxSink() = default;
  virtual void publish(std::uint32_t channel, const std::string& payload,
                       std::uint64_t log_time_ns) = 0;
};

// A WebSocket session's writer half, shared by both protocols; Stream is beast::tcp_stream or
// TlsStream (the HTTP session's stream, handed over at the upgrade).
template <class Derived, class Stream>
class WsBase : public std::enable_shared_from_this<Derived> {
 public:
  explicit WsBase(Stream stream) : ws_(std::move(stream)) {}

  void send(Frame data, bool binary = false, int slot = 0) {
    if (closed_) return;
    if (!queue_.push({std::move(data), binary, slot}, writing_, kMaxQueuedBytes)) {
      std::cerr << "contour-web: a WebSocket client reads too slowly; closing it\n";
      close();
      return;
    }
    if (!writing_) write_next();
  }

 protected:
  // Accepts the upgrade with `subprotocol`, then the derived session greets and reads.
  void accept(const http::request<http::string_body>& req, const char* subprotocol) {
    beast::get_lowest_layer(ws_).expires_never();
    ws_.set_option(websocket::stream_base::timeout::suggested(beast::role_type::server));
    ws_.read_message_max(kMaxPageMessageBytes);
    ws_.set_option(websocket::stream_base::decorator([subprotocol](websocket::response_type& res) {
      res.set(http::field::sec_websocket_protocol, subprotocol);
      res.set(http::field::server, "contour-web");
    }));
    ws_.async_accept(req, [self = this->shared_from_this()](beast::error_code ec) {
      if (ec) return;
      self->greet();
      self->read();
    });
  }

  void close() {
    if (closed_) return;
    closed_ = true;
    beast::get_lowest_layer(ws_).cancel();
  }

  void write_next() {
    if (queue_.empty() || closed_) return;
    writing_ = true;
    const auto& item = queue_.front();
    ws_.binary(item.binary);
    ws_.async_write(asio::buffer(*item.data),
                    [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
                      self->writing_ = false;
                      if (ec) {
                        self->closed_ = true;
                        return;
                      }
                      self->queue_.pop();
                      self->write_next();
                    });
  }

  websocket::stream<Stream> ws_;
  beast::flat_buffer in_;
  SendQueue queue_;
  bool writing_ = false;
  bool closed_ = false;
};

// Foxglove channel ids and their latest-value slots in the send queue.
enum Channel : std::uint32_t { kStatus = 1, kForce = 2, kTip = 3, kOutline = 4 };

// A file --tls-cert or --tls-key names: there, a regular file, readable; `secret`: not readable
// or writable by group or others either (a private key), as the daemon asks of its own.
void check_tls_file(const std::string& path, const std::string& flag, bool secret) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0)
    throw TlsFileError(flag + " " + path + ": cannot open: " + std::strerror(errno) +
                       "; give the path of a PEM file");
  if (!S_ISREG(st.st_mode)) throw TlsFileError(flag + " " + path + ": not a regular file");
  const auto mode = static_cast<unsigned>(st.st_mode & 07777U);
  if (secret && (mode & 077U) != 0) {
    std::ostringstream m;
    m << flag << " " << path << ": mode " << std::oct << mode
      << " lets group or others read or change the private key; chmod 600 " << path;
    throw TlsFileError(m.str());
  }
  if (::access(path.c_str(), R_OK) != 0)
    throw TlsFileError(flag + " " + path + ": cannot read: " + std::strerror(errno));
}

}  // namespace

// What the server knows of the daemon, and its clients. Touched on the io thread only.
struct Server::State : std::enable_shared_from_this<Server::State> {
  State(asio::io_context& io, ServerOptions o)
      : io(io), options(std::move(o)), acceptor(io), outline_timer(io) {}

  asio::io_context& io;
  ServerOptions options;
  tcp::acceptor acceptor;
  DaemonLink* link = nullptr;
  std::string csrf = random_token();
  // Foxglove's serverInfo sessionId: anyone may read it (that endpoint takes any Origin), so it
  // shares nothing with the csrf token.
  std::string fox_session_id = random_token().substr(0, 16);
  std::vector<std::string> origins;

  bool connected = false;
  std::string daemon_message = "connecting";
  std::string role;
  std::optional<std::string> config_json;
  std::optional<Frame> status_frame;
  std::string contours_frame;
  std::uint64_t points_contour_id = 0;
  std::uint32_t points_offset = 0;  // index of points[0]
  std::vector<v1::ContourPoint> points;

  std::vector<std::weak_ptr<PageSink>> pages;
  std::vector<std::weak_ptr<FoxSink>> foxes;
  std::shared_ptr<asio::ssl::context> tls;           // null: plain HTTP
  std::map<std::uint32_t, std::string> fox_schemas;  // channel -> advertise JSON object
  std::optional<Frame> fox_outline;                  // the latest SceneUpdate
  asio::steady_timer outline_timer;
  bool outline_due = false;
  std::chrono::steady_clock::time_point outline_sent_at{};

  void accept();
  void broadcast(const Frame& f, int slot = 0);
  void fox_publish(std::uint32_t channel, const std::string& payload);
  void publish_outline();
  void schedule_outline();

  [[nodiscard]] Frame daemon_frame() const {
    return std::make_shared<const std::string>(Json{
        {"type", "daemon"},
        {"connected", connected},
        {"address", options.daemon_address},
        {"message", daemon_message}}.dump());
  }
  template <class Points>
  [[nodiscard]] static Frame points_frame(std::uint64_t contour_id, std::uint32_t offset,
                                          const Points& points) {
    std::string s = "{\"type\":\"points\",\"contour_id\":\"" + std::to_string(contour_id) +
                    "\",\"offset\":" + std::to_string(offset) + ",\"points\":[";
    bool first = true;
    for (const v1::ContourPoint& p : points) {
      if (!first) s += ',';
      first = false;
      s += pjson(p);
    }
    s += "]}";
    return std::make_shared<const std::string>(std::move(s));
  }

  void on_connection(bool up, const std::string& message) {
    connected = up;
    daemon_message = message;
    if (!up) role.clear();
    std::cerr << "contour-web: daemon " << (up ? "connected" : "not connected") << ": " << message
              << "\n";
    broadcast(daemon_frame());
  }
  void on_config(const v1::Config& c) {
    config_json = pjson(c);
    broadcast(std::make_shared<const std::string>(
        "{\"type\":\"config\",\"config\":" + *config_json + "}"));
  }
  void on_status(const v1::Status& s) {
    role = s.role();
    const std::string j = pjson(s);
    status_frame =
        std::make_shared<const std::string>("{\"type\":\"status\",\"status\":" + j + "}");
    broadcast(*status_frame, 1);
    const std::uint64_t t = now_ns();
    fox_publish(kStatus, s.SerializeAsString());
    foxglove::Vector3 force;
    force.set_x(s.force_x_n());
    force.set_y(s.force_y_n());
    fox_publish(kForce, force.SerializeAsString());
    foxglove::PoseInFrame tip;
    set_stamp(tip.mutable_timestamp(), t);
    tip.set_frame_id("table");
    auto* p = tip.mutable_pose();
    p->mutable_position()->set_x(s.tip_x_mm() / 1000.0);
    p->mutable_position()->set_y(s.tip_y_mm() / 1000.0);
    p->mutable_position()->set_z(s.tip_z_mm() / 1000.0);
    p->mutable_orientation()->set_w(1.0);
    fox_publish(kTip, tip.SerializeAsString());
  }
  void on_event(const v1::Event& e) {
    broadcast(
        std::make_shared<const std::string>("{\"type\":\"event\",\"event\":" + pjson(e) + "}"));
  }
  void on_points(const v1::PointsUpdate& u) {
    if (u.contour_id() != points_contour_id) {
      points_contour_id = u.contour_id();
      points.clear();
      points_offset = u.offset();
    }
    const std::size_t end = std::size_t(points_offset) + points.size();
    if (u.offset() < points_offset || u.offset() > end) {
      std::cerr << "contour-web: points of contour " << u.contour_id() << " from " << u.offset()
                << " do not follow the " << end << " held; starting again from there\n";
      points.clear();
      points_offset = u.offset();
    } else {
      points.resize(u.offset() - points_offset);
    }
    points.insert(points.end(), u.points().begin(), u.points().end());
    broadcast(points_frame(u.contour_id(), u.offset(), u.points()));
    schedule_outline();
  }
  void on_contours(const v1::ContourList& list) {
    std::string s = "{\"type\":\"contours\",\"contours\":[";
    for (int i = 0; i < list.contours_size(); ++i) {
      if (i != 0) s += ',';
      s += pjson(list.contours(i));
    }
    s += "],\"total\":" + std::to_string(list.total()) + "}";
    contours_frame = s;
    broadcast(std::make_shared<const std::string>(std::move(s)));
  }
};

namespace {

using State = Server::State;

// ---------------------------------------------------------------------------------------------
// The page's WebSocket: contour-web.v1.

template <class Stream>
class PageSession : public WsBase<PageSession<Stream>, Stream>, public PageSink {
  using Base = WsBase<PageSession, Stream>;
  friend Base;  // accept() calls greet() and read()
  using Base::closed_;
  using Base::in_;
  using Base::send;
  using Base::ws_;

 public:
  PageSession(Stream stream, std::shared_ptr<State> state)
      : Base(std::move(stream)), state_(std::move(state)) {}

  void start(http::request<http::string_body> req) { this->accept(req, "contour-web.v1"); }
  void deliver(Frame data, int slot) override { send(std::move(data), false, slot); }

 private:
  void text(std::string s) { send(std::make_shared<const std::string>(std::move(s))); }

  void greet() {
    auto& st = *state_;
    st.pages.push_back(this->weak_from_this());
    text(Json{{"type", "hello"}, {"role", st.role}, {"version", st.options.version}}.dump());
    send(st.daemon_frame());
    if (st.config_json) text("{\"type\":\"config\",\"config\":" + *st.config_json + "}");
    if (st.status_frame) send(*st.status_frame, false, 1);
    if (!st.points.empty())
      send(State::points_frame(st.points_contour_id, st.points_offset, st.points));
    if (!st.contours_frame.empty()) text(st.contours_frame);
  }

  void read() {
    ws_.async_read(in_, [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
      if (ec) {
        self->closed_ = true;
        return;
      }
      std::string msg = beast::buffers_to_string(self->in_.data());
      self->in_.consume(self->in_.size());
      self->handle(msg);
      self->read();
    });
  }

  void handle(const std::string& text_in) {
    Json id = 0;
    Json j;
    try {
      j = Json::parse(text_in);
    } catch (const Json::exception& e) {
      text(reply_json(id, false, "INVALID_ARGUMENT",
                      std::string("the message is not JSON: ") + e.what()));
      return;
    }
    if (!j.is_object()) {
      text(reply_json(id, false, "INVALID_ARGUMENT", "the message is not a JSON object"));
      return;
    }
    if (j.contains("id")) id = j["id"];
    const std::string type = j.value("type", std::string());
    try {
      if (type == "get_contour") {
        get_contour(id, j);
      } else if (type == "action") {
        action(id, j);
      } else {
        text(reply_json(id, false, "INVALID_ARGUMENT",
                        "unknown message type '" + type + "' (expected get_contour or action)"));
      }
    } catch (const BadArgument& e) {
      text(reply_json(id, false, "INVALID_ARGUMENT", e.what()));
    } catch (const Json::exception& e) {
      text(reply_json(id, false, "INVALID_ARGUMENT", e.what()));
    }
  }

  // Runs `run` on the link's thread; its result (a frame) comes back to this page.
  void submit(const Json& id, std::function<std::string(LinkSession&)> run, bool urgent = false) {
    std::weak_ptr<PageSession> weak = this->weak_from_this();
    asio::io_context& io = state_->io;
    auto deliver = [weak, &io](std::string frame) {
      asio::post(io, [weak, frame = std::move(frame)]() mutable {
        if (auto self = weak.lock()) self->text(std::move(frame));
      });
    };
    state_->link->submit(LinkJob{[run = std::move(run), deliver, id](LinkSession& s) {
                                   std::string frame;
                                   try {
                                     frame = run(s);
                                   } catch (const cc::ApiError& e) {
                                     frame =
                                         reply_json(id, false, e.code_name(), e.error().message());
                                   } catch (const BadArgument& e) {
                                     frame = reply_json(id, false, "INVALID_ARGUMENT", e.what());
                                   }
                                   deliver(std::move(frame));
                                 },
                                 [deliver, id](const std::string& reason) {
                                   deliver(reply_json(id, false, "UNAVAILABLE", reason));
                                 },
                                 urgent});
  }

  void get_contour(const Json& id, const Json& j) {
    const auto it = j.find("contour_id");
    const auto contour_id = it == j.end() ? std::nullopt : json_id(*it);
    if (!contour_id) throw BadArgument("contour_id must be a contour id (a number or its text)");
    submit(id, [id, cid = *contour_id](LinkSession& s) {
      v1::ContourInfo info;
      std::string points = "[";
      std::uint32_t offset = 0;
      for (bool first = true;;) {
        v1::Request r;
        r.mutable_get_contour()->set_id(cid);
        r.mutable_get_contour()->set_offset(offset);
        r.mutable_get_contour()->set_limit(5000);
        const v1::Response resp = s.client().call(std::move(r));
        const auto& page = resp.contour();
        info = page.info();
        for (const auto& p : page.points()) {
          if (!first) points += ',';
          first = false;
          points += pjson(p);
        }
        offset += static_cast<std::uint32_t>(page.points_size());
        if (!page.more() || page.points_size() == 0) break;
      }
      points += "]";
      std::string comparison = "null";
      if (info.parent_id() != 0) {
        v1::Request r;
        auto* c = r.mutable_compare_contours();
        c->set_reference_id(info.parent_id());
        c->set_other_id(cid);
        c->set_location_id(info.location_id());
        const v1::Response resp = s.client().call_raw(std::move(r));
        if (resp.has_comparison()) comparison = pjson(resp.comparison());
      }
      Json head = {{"type", "contour"}, {"id", id}};
      std::string out = head.dump();
      out.pop_back();
      return out + ",\"info\":" + pjson(info) + ",\"points\":" + points +
             ",\"comparison\":" + comparison + "}";
    });
  }

  void action(const Json& id, const Json& j) {
    const std::string name = j.value("action", std::string());
    const auto csrf = j.find("csrf");
    if (csrf == j.end() || !csrf->is_string() ||
        !same_token(csrf->get_ref<const std::string&>(), state_->csrf)) {
      text(reply_json(id, false, "FORBIDDEN",
                      "the request's csrf token is missing or wrong (reload the page)"));
      return;
    }
    const Json args = j.contains("args") && j["args"].is_object() ? j["args"] : Json::object();
    v1::Request r;
    bool motion = true;
    bool contours_change = false;
    if (name == "estop") {
      r.mutable_estop();
      motion = false;
    } else if (name == "start_trace") {
      auto* t = r.mutable_start_trace();
      contours_change = true;
      if (args.contains("mode")) {
        const std::string m = args["mode"].is_string() ? args["mode"].get<std::string>() : "";
        if (m == "continuous")
          t->set_mode(v1::TRACE_MODE_CONTINUOUS);
        else if (m == "stepwise")
          t->set_mode(v1::TRACE_MODE_STEPWISE);
        else
          throw BadArgument("args.mode must be \"continuous\" or \"stepwise\"");
      }
      if (args.contains("start_x_mm") != args.contains("start_y_mm"))
        throw BadArgument("args.start_x_mm and args.start_y_mm go together");
      if (args.contains("start_x_mm")) {
        t->set_start_x_mm(arg_number(args, "start_x_mm"));
        t->set_start_y_mm(arg_number(args, "start_y_mm"));
      }
      if (args.contains("heading_deg")) t->set_heading_deg(arg_number(args, "heading_deg"));
      if (args.contains("search")) {
        if (!args["search"].is_boolean()) throw BadArgument("args.search must be true or false");
        t->set_search(args["search"].get<bool>());
      }
      if (args.contains("name")) {
        if (!args["name"].is_string()) throw BadArgument("args.name must be text");
        t->set_name(args["name"].get<std::string>());
      }
    } else if (name == "abort") {
      r.mutable_abort();
    } else if (name == "home") {
      r.mutable_home();
    } else if (name == "reset_fault") {
      r.mutable_reset_fault();
    } else if (name == "replay") {
      auto* p = r.mutable_start_replay();
      contours_change = true;
      p->set_contour_id(arg_id(args, "contour_id"));
      const std::string m = args.contains("mode") && args["mode"].is_string()
                                ? args["mode"].get<std::string>()
                                : (args.contains("mode") ? "?" : "path");
      if (m == "path")
        p->set_mode(v1::REPLAY_MODE_PATH);
      else if (m == "contact")
        p->set_mode(v1::REPLAY_MODE_CONTACT);
      else if (m == "joints")
        p->set_mode(v1::REPLAY_MODE_JOINTS);
      else
        throw BadArgument("args.mode must be \"path\", \"contact\" or \"joints\"");
      if (args.contains("location_id")) p->set_location_id(arg_id(args, "location_id"));
    } else if (name == "locate") {
      auto* l = r.mutable_locate_part();
      l->set_reference_id(arg_id(args, "reference_id"));
      if (args.contains("touches")) {
        const double n = arg_number(args, "touches");
        if (n < 1 || n > 1000 || n != static_cast<double>(static_cast<int>(n)))
          throw BadArgument("args.touches must be a whole number from 1 to 1000");
        l->set_touches_max(static_cast<std::uint32_t>(n));
      }
    } else if (name == "calibrate") {
      // The artefact's part file as text (the page reads it from the operator's own disk):
      // contour-web reads no file of its host on a page's behalf.
      const auto a = args.find("artefact_json");
      if (a == args.end() || !a->is_string() || a->get_ref<const std::string&>().empty())
        throw BadArgument("args.artefact_json must hold the artefact's part file (JSON text)");
      auto* c = r.mutable_calibrate();
      c->set_artefact_json(a->get_ref<const std::string&>());
      std::string name = "artefact";
      if (args.contains("artefact_name")) {
        if (!args["artefact_name"].is_string())
          throw BadArgument("args.artefact_name must be text");
        name = args["artefact_name"].get<std::string>();
      }
      c->set_artefact_name(name);
    } else {
      throw BadArgument("unknown action '" + name +
                        "' (start_trace, abort, home, reset_fault, replay, locate, calibrate, "
                        "estop)");
    }
    if (motion && state_->connected && state_->role != "operator") {
      text(reply_json(id, false, "PERMISSION_DENIED",
                      "contour-web's daemon connection has the role '" + state_->role +
                          "': only e-stop is allowed (start contour-web with an operator token)"));
      return;
    }
    submit(
        id,
        [id, motion, contours_change, r = std::move(r)](LinkSession& s) mutable {
          if (motion) s.acquire_lease();
          const v1::Response resp = s.client().call(std::move(r));
          if (contours_change) s.refresh_contours();
          return reply_json(id, true, "", resp.has_ack() ? resp.ack().message() : "",
                            body_json(resp));
        },
        /*urgent=*/name == "estop");
  }

  std::shared_ptr<State> state_;
};

// ---------------------------------------------------------------------------------------------
// Foxglove WebSocket protocol v1.

template <class Stream>
class FoxgloveSession : public WsBase<FoxgloveSession<Stream>, Stream>, public FoxSink {
  using Base = WsBase<FoxgloveSession, Stream>;
  friend Base;  // accept() calls greet() and read()
  using Base::closed_;
  using Base::in_;
  using Base::send;
  using Base::ws_;

 public:
  FoxgloveSession(Stream stream, std::shared_ptr<State> state)
      : Base(std::move(stream)), state_(std::move(state)) {}

  void start(http::request<http::string_body> req) { this->accept(req, "foxglove.websocket.v1"); }

  // A channel's message, to this client if it subscribed to the channel.
  void publish(std::uint32_t channel, const std::string& payload,
               std::uint64_t log_time_ns) override {
    const auto it = std::find_if(subs_.begin(), subs_.end(),
                                 [&](const auto& kv) { return kv.second == channel; });
    if (it == subs_.end()) return;
    std::string frame;
    frame.reserve(13 + payload.size());
    frame.push_back(char(0x01));
    for (int i = 0; i < 4; ++i) frame.push_back(char((it->first >> (8 * i)) & 0xFFU));
    for (int i = 0; i < 8; ++i) frame.push_back(char((log_time_ns >> (8 * i)) & 0xFFU));
    frame += payload;
    send(std::make_shared<const std::string>(std::move(frame)), true, static_cast<int>(channel));
  }

 private:
  void greet() {
    state_->foxes.push_back(this->weak_from_this());
    Json info = {{"op", "serverInfo"},
                 {"name", "contour-web " + state_->options.version},
                 {"capabilities", Json::array()},
                 {"supportedEncodings", Json::array()},
                 {"metadata", Json::object()},
                 {"sessionId", state_->fox_session_id}};
    send(std::make_shared<const std::string>(info.dump()));
    std::string adv = "{\"op\":\"advertise\",\"channels\":[";
    bool first = true;
    for (const auto& [id, channel] : state_->fox_schemas) {
      if (!first) adv += ',';
      first = false;
      adv += channel;
    }
    adv += "]}";
    send(std::make_shared<const std::string>(std::move(adv)));
  }

  void status(int level, const std::string& message) {
    send(std::make_shared<const std::string>(
        Json{{"op", "status"}, {"level", level}, {"message", message}}.dump()));
  }

  void read() {
    ws_.async_read(in_, [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
      if (ec) {
        self->closed_ = true;
        return;
      }
      if (self->ws_.got_text()) self->handle(beast::buffers_to_string(self->in_.data()));
      self->in_.consume(self->in_.size());
      self->read();
    });
  }

  void handle(const std::string& text_in) {
    try {
      const Json j = Json::parse(text_in);
      const std::string op = j.value("op", std::string());
      if (op == "subscribe") {
        for (const auto& s : j.at("subscriptions")) {
          const auto sub_id = s.at("id").get<std::uint32_t>();
          const auto channel = s.at("channelId").get<std::uint32_t>();
          if (!state_->fox_schemas.contains(channel)) {
            status(2, "no channel " + std::to_string(channel));
            continue;
          }
          subs_[sub_id] = channel;
          if (channel == kOutline && state_->fox_outline)
            publish(kOutline, **state_->fox_outline, now_ns());
        }
      } else if (op == "unsubscribe") {
        for (const auto& s : j.at("subscriptionIds")) subs_.erase(s.get<std::uint32_t>());
      } else {
        status(1, "contour-web does not handle op '" + op + "'");
      }
    } catch (const Json::exception& e) {
      status(2, std::string("bad message: ") + e.what());
    }
  }

  std::shared_ptr<State> state_;
  std::map<std::uint32_t, std::uint32_t> subs_;  // subscription id -> channel id
};

// ---------------------------------------------------------------------------------------------
// HTTP.

// Stream: beast::tcp_stream (plain HTTP) or TlsStream (HTTPS; the handshake comes first).
template <class Stream>
class HttpSession : public std::enable_shared_from_this<HttpSession<Stream>> {
  using std::enable_shared_from_this<HttpSession>::shared_from_this;

 public:
  HttpSession(tcp::socket socket,
              std::shared_ptr<State> state) requires std::is_same_v<Stream, beast::tcp_stream>
      : stream_(std::move(socket)), state_(std::move(state)) {}
  HttpSession(tcp::socket socket,
              std::shared_ptr<State> state) requires std::is_same_v<Stream, TlsStream>
      : stream_(std::move(socket), *state->tls), state_(std::move(state)) {}

  void start() {
    if constexpr (std::is_same_v<Stream, TlsStream>) {
      beast::get_lowest_layer(stream_).expires_after(std::chrono::seconds(30));
      stream_.async_handshake(asio::ssl::stream_base::server,
                              [self = shared_from_this()](beast::error_code ec) {
                                if (!ec) self->read();
                              });
    } else {
      read();
    }
  }

  void read() {
    parser_.emplace();
    parser_->body_limit(64 * 1024);
    beast::get_lowest_layer(stream_).expires_after(std::chrono::seconds(30));
    http::async_read(stream_, buffer_, *parser_,
                     [self = shared_from_this()](beast::error_code ec, std::size_t) {
                       if (ec) return;
                       self->handle(self->parser_->release());
                     });
  }

 private:
  using Response = http::response<http::string_body>;

  void handle(http::request<http::string_body> req) {
    if (websocket::is_upgrade(req)) {
      upgrade(std::move(req));
      return;
    }
    const bool keep = req.keep_alive();
    const unsigned version = req.version();
    auto respond = [&](http::status status, std::string type, std::string body) {
      Response res{status, version};
      res.set(http::field::server, "contour-web");
      res.set(http::field::content_type, type);
      res.set("X-Content-Type-Options", "nosniff");
      res.keep_alive(keep);
      res.body() = std::move(body);
      res.prepare_payload();
      return res;
    };
    if (req.method() != http::verb::get) {
      write(respond(http::status::method_not_allowed, "text/plain; charset=utf-8",
                    "only GET is served here\n"));
      return;
    }
    std::string target(req.target());
    if (const auto q = target.find('?'); q != std::string::npos) target.resize(q);
    if (target == "/" || target == "/index.html") {
      const Asset* page = find_asset("index.html");
      if (page == nullptr) {
        write(respond(http::status::internal_server_error, "text/plain; charset=utf-8",
                      "index.html was not built into contour-web\n"));
        return;
      }
      std::string html(page->data);
      replace_all(html, "{{ROLE}}", cc::xml_escape(state_->role));
      replace_all(html, "{{CSRF}}", state_->csrf);
      Response res = respond(http::status::ok, content_type("index.html"), std::move(html));
      res.set(http::field::cache_control, "no-store");
      write(std::move(res));
      return;
    }
    if (target == "/healthz") {
      write(respond(http::status::ok, "text/plain; charset=utf-8", "ok"));
      return;
    }
    if (target.rfind("/static/", 0) == 0) {
      const std::string name = target.substr(8);
      const Asset* a =
          name.find('/') == std::string::npos && name != "index.html" ? find_asset(name) : nullptr;
      if (a == nullptr) {
        write(respond(http::status::not_found, "text/plain; charset=utf-8",
                      "no file " + name + " in contour-web's page\n"));
        return;
      }
      write(respond(http::status::ok, content_type(name), std::string(a->data)));
      return;
    }
    if (target.rfind("/export/", 0) == 0) {
      export_contour(target.substr(8), keep, version);
      return;
    }
    write(respond(http::status::not_found, "text/plain; charset=utf-8",
                  "not found: " + target + "\n"));
  }

  void export_contour(const std::string& name, bool keep, unsigned version) {
    const auto dot = name.find('.');
    std::uint64_t id = 0;
    const auto [p, ec] = std::from_chars(name.data(), name.data() + std::min(dot, name.size()), id);
    const std::string ext = dot == std::string::npos ? "" : name.substr(dot + 1);
    std::optional<cc::ExportFormat> format;
    if (dot != std::string::npos && dot != 0 && ec == std::errc() && p == name.data() + dot) {
      try {
        format = cc::parse_export_format(ext);
      } catch (const std::invalid_argument&) {
      }
    }
    auto make = [keep, version](http::status status, std::string type, std::string body) {
      auto res = std::make_shared<Response>(status, version);
      res->set(http::field::server, "contour-web");
      res->set(http::field::content_type, type);
      res->set("X-Content-Type-Options", "nosniff");
      res->keep_alive(keep);
      res->body() = std::move(body);
      res->prepare_payload();
      return res;
    };
    if (!format) {
      write(std::move(
          *make(http::status::bad_request, "text/plain; charset=utf-8",
                "bad export name '" + name + "': expected /export/ID.csv, .json, .svg or .dxf\n")));
      return;
    }
    // The job keeps this session alive until it answers; the answer hands the session back to
    // the io thread, so that it is never released on the link's thread.
    auto holder = std::make_shared<std::shared_ptr<HttpSession>>(shared_from_this());
    asio::io_context& io = state_->io;
    auto deliver = [holder, &io](std::shared_ptr<Response> res) {
      asio::post(io, [self = std::move(*holder), res] { self->write(std::move(*res)); });
    };
    state_->link->submit(LinkJob{
        [=, fmt = *format](LinkSession& s) {
          std::shared_ptr<Response> res;
          try {
            const cc::ExportContour contour = cc::fetch_contour(s.client(), id);
            std::ostringstream out;
            cc::write_export(out, contour, fmt);
            const std::map<cc::ExportFormat, std::string> types = {
                {cc::ExportFormat::kCsv, "text/csv; charset=utf-8"},
                {cc::ExportFormat::kJson, "application/json"},
                {cc::ExportFormat::kSvg, "image/svg+xml"},
                {cc::ExportFormat::kDxf, "application/dxf"}};
            res = make(http::status::ok, types.at(fmt), out.str());
            res->set(http::field::content_disposition,
                     "attachment; filename=\"contour-" + std::to_string(id) + "." + ext + "\"");
          } catch (const cc::ApiError& e) {
            const bool missing = e.error().code() == v1::Error::NOT_FOUND;
            res = make(missing ? http::status::not_found : http::status::bad_gateway,
                       "text/plain; charset=utf-8",
                       (missing ? "no contour " + std::to_string(id) + ": "
                                : std::string("the daemon refused: ")) +
                           e.what() + "\n");
          } catch (const std::invalid_argument& e) {
            res = make(http::status::unprocessable_entity, "text/plain; charset=utf-8",
                       "contour " + std::to_string(id) + " cannot be exported as " + ext + ": " +
                           e.what() + "\n");
          }
          deliver(res);
        },
        [=](const std::string& reason) {
          deliver(
              make(http::status::service_unavailable, "text/plain; charset=utf-8", reason + "\n"));
        }});
  }

  void upgrade(http::request<http::string_body> req) {
    std::vector<std::string> protocols;
    {
      const std::string list(req[http::field::sec_websocket_protocol]);
      std::size_t start = 0;
      while (start <= list.size()) {
        std::size_t end = list.find(',', start);
        if (end == std::string::npos) end = list.size();
        std::string p = list.substr(start, end - start);
        p.erase(0, p.find_first_not_of(" \t"));
        p.erase(p.find_last_not_of(" \t") + 1);
        if (!p.empty()) protocols.push_back(p);
        start = end + 1;
      }
    }
    auto has = [&](std::string_view p) {
      return std::find(protocols.begin(), protocols.end(), p) != protocols.end();
    };
    std::string target(req.target());
    if (const auto q = target.find('?'); q != std::string::npos) target.resize(q);
    auto refuse = [&](http::status status, std::string body) {
      Response res{status, req.version()};
      res.set(http::field::server, "contour-web");
      res.set(http::field::content_type, "text/plain; charset=utf-8");
      res.keep_alive(false);
      res.body() = std::move(body);
      res.prepare_payload();
      write(std::move(res));
    };
    if (target == "/ws" && has("contour-web.v1")) {
      // Only the page this server serves may use its socket: a browser sends the Origin of
      // the page that opens the socket, and a page from elsewhere must not act here.
      const auto origin = req.find(http::field::origin);
      if (origin != req.end()) {
        const std::string o(origin->value());
        if (std::find(state_->origins.begin(), state_->origins.end(), o) == state_->origins.end()) {
          refuse(http::status::forbidden,
                 "WebSocket refused: Origin " + o + " is not this server's\n");
          return;
        }
      }
      std::make_shared<PageSession<Stream>>(std::move(stream_), state_)->start(std::move(req));
      return;
    }
    if (has("foxglove.websocket.v1")) {
      std::make_shared<FoxgloveSession<Stream>>(std::move(stream_), state_)->start(std::move(req));
      return;
    }
    refuse(
        http::status::bad_request,
        "WebSocket upgrade needs subprotocol contour-web.v1 (at /ws) or foxglove.websocket.v1\n");
  }

  void write(Response res) {
    auto msg = std::make_shared<Response>(std::move(res));
    http::async_write(stream_, *msg,
                      [self = shared_from_this(), msg](beast::error_code ec, std::size_t) {
                        if (ec || !msg->keep_alive()) {
                          self->end(!ec);
                          return;
                        }
                        self->read();
                      });
  }

  // The last answer is written: no more from this side (over TLS the close_notify first,
  // when the connection is still sound).
  void end(bool sound) {
    if constexpr (std::is_same_v<Stream, TlsStream>) {
      if (sound) {
        beast::get_lowest_layer(stream_).expires_after(std::chrono::seconds(30));
        stream_.async_shutdown([self = shared_from_this()](beast::error_code) {
          beast::error_code ignored;
          beast::get_lowest_layer(self->stream_)
              .socket()
              .shutdown(tcp::socket::shutdown_send, ignored);
        });
        return;
      }
    }
    beast::error_code ignored;
    beast::get_lowest_layer(stream_).socket().shutdown(tcp::socket::shutdown_send, ignored);
  }

  Stream stream_;
  beast::flat_buffer buffer_;
  std::optional<http::request_parser<http::string_body>> parser_;
  std::shared_ptr<State> state_;
};

}  // namespace

void Server::State::accept() {
  acceptor.async_accept([self = shared_from_this()](beast::error_code ec, tcp::socket socket) {
    if (!ec && self->tls)
      std::make_shared<HttpSession<TlsStream>>(std::move(socket), self)->start();
    else if (!ec)
      std::make_shared<HttpSession<beast::tcp_stream>>(std::move(socket), self)->start();
    if (ec == asio::error::operation_aborted) return;
    self->accept();
  });
}

void Server::State::broadcast(const Frame& f, int slot) {
  std::erase_if(pages, [](const auto& w) { return w.expired(); });
  for (const auto& w : pages) {
    if (auto p = w.lock()) p->deliver(f, slot);
  }
}

void Server::State::fox_publish(std::uint32_t channel, const std::string& payload) {
  std::erase_if(foxes, [](const auto& w) { return w.expired(); });
  const std::uint64_t t = now_ns();
  for (const auto& w : foxes) {
    if (auto f = w.lock()) f->publish(channel, payload, t);
  }
}

void Server::State::schedule_outline() {
  if (outline_due) return;
  outline_due = true;
  const auto at = outline_sent_at + kOutlinePeriod;
  outline_timer.expires_at(std::max(at, std::chrono::steady_clock::now()));
  outline_timer.async_wait([self = shared_from_this()](beast::error_code ec) {
    if (ec) return;
    self->outline_due = false;
    self->outline_sent_at = std::chrono::steady_clock::now();
    self->publish_outline();
  });
}

void Server::State::publish_outline() {
  foxglove::SceneUpdate update;
  auto* e = update.add_entities();
  set_stamp(e->mutable_timestamp(), now_ns());
  e->set_frame_id("table");
  e->set_id("contour");
  auto* line = e->add_lines();
  line->set_type(foxglove::LinePrimitive::LINE_STRIP);
  line->mutable_pose()->mutable_orientation()->set_w(1.0);
  line->set_thickness(2.0);
  line->set_scale_invariant(true);
  line->mutable_color()->set_r(0.1);
  line->mutable_color()->set_g(0.5);
  line->mutable_color()->set_b(1.0);
  line->mutable_color()->set_a(1.0);
  for (const auto& p : points) {
    auto* q = line->add_points();
    q->set_x(p.x_mm() / 1000.0);
    q->set_y(p.y_mm() / 1000.0);
  }
  auto payload = std::make_shared<const std::string>(update.SerializeAsString());
  fox_outline = payload;
  fox_publish(kOutline, *payload);
}

Server::Server(asio::io_context& io, ServerOptions options)
    : state_(std::make_shared<State>(io, std::move(options))) {
  auto& st = *state_;
  beast::error_code ec;
  const auto address =
      asio::ip::make_address(st.options.host == "localhost" ? "127.0.0.1" : st.options.host, ec);
  const std::string where = st.options.host + ":" + std::to_string(st.options.port);
  if (ec) throw std::runtime_error("--listen " + where + ": not an IP address: " + ec.message());
  const tcp::endpoint endpoint(address, st.options.port);
  st.acceptor.open(endpoint.protocol(), ec);
  if (!ec) st.acceptor.set_option(asio::socket_base::reuse_address(true), ec);
  if (!ec) st.acceptor.bind(endpoint, ec);
  if (!ec) st.acceptor.listen(asio::socket_base::max_listen_connections, ec);
  if (ec) throw std::runtime_error("cannot listen on " + where + ": " + ec.message());

  const std::string port = std::to_string(this->port());
  const bool v6 = address.is_v6();
  const std::string host_text = v6 ? "[" + address.to_string() + "]" : st.options.host;
  // Under TLS the page is served over https, and a browser names that scheme in its Origin.
  st.tls = st.options.tls;
  const std::string scheme = st.tls ? "https://" : "http://";
  st.origins.push_back(scheme + host_text + ":" + port);
  if (st.options.host != address.to_string() && !v6)
    st.origins.push_back(scheme + address.to_string() + ":" + port);
  if (address.is_loopback()) st.origins.push_back(scheme + "localhost:" + port);

  auto channel = [&](std::uint32_t id, const char* topic, const google::protobuf::Descriptor* d) {
    st.fox_schemas[id] = Json{
        {"id", id},
        {"topic", topic},
        {"encoding", "protobuf"},
        {"schemaName", d->full_name()},
        {"schema", base64(descriptor_set(d))},
        {"schemaEncoding",
         "protobuf"}}.dump();
  };
  channel(kStatus, "/contourd/status", v1::Status::descriptor());
  channel(kForce, "/contourd/force", foxglove::Vector3::descriptor());
  channel(kTip, "/contourd/tip", foxglove::PoseInFrame::descriptor());
  channel(kOutline, "/contourd/contour", foxglove::SceneUpdate::descriptor());
}

Server::~Server() = default;

std::shared_ptr<asio::ssl::context> make_tls_context(const std::string& cert_file,
                                                     const std::string& key_file) {
  check_tls_file(cert_file, "--tls-cert", false);
  check_tls_file(key_file, "--tls-key", true);
  // The daemon's choices: TLS 1.2 at least, no compression, no renegotiation.
  auto ctx = std::make_shared<asio::ssl::context>(asio::ssl::context::tls_server);
  SSL_CTX* native = ctx->native_handle();
  ctx->set_options(asio::ssl::context::default_workarounds | asio::ssl::context::no_sslv2 |
                   asio::ssl::context::no_sslv3 | asio::ssl::context::no_tlsv1 |
                   asio::ssl::context::no_tlsv1_1 | asio::ssl::context::no_compression |
                   asio::ssl::context::single_dh_use);
  SSL_CTX_set_options(native, SSL_OP_NO_RENEGOTIATION);
  if (SSL_CTX_set_min_proto_version(native, TLS1_2_VERSION) != 1)
    throw TlsFileError("this OpenSSL cannot set TLS 1.2 as the lowest version");
  beast::error_code ec;
  ctx->use_certificate_chain_file(cert_file, ec);
  if (ec)
    throw TlsFileError("--tls-cert " + cert_file + ": not a PEM certificate chain (" +
                       ec.message() +
                       "); give the server's certificate (then any intermediate CAs) in PEM");
  const std::string not_its_key = "--tls-key " + key_file +
                                  " is not the private key of the certificate in --tls-cert " +
                                  cert_file + "; give the key the certificate was made for";
  ctx->use_private_key_file(key_file, asio::ssl::context::pem, ec);
  if (ec && ERR_GET_REASON(static_cast<unsigned long>(ec.value())) == X509_R_KEY_VALUES_MISMATCH)
    throw TlsFileError(not_its_key);
  if (ec)
    throw TlsFileError("--tls-key " + key_file + ": not a PEM private key (" + ec.message() +
                       "); give the key of --tls-cert in PEM, unencrypted");
  if (SSL_CTX_check_private_key(native) != 1) throw TlsFileError(not_its_key);
  ctx->set_verify_mode(asio::ssl::verify_none);
  return ctx;
}

std::uint16_t Server::port() const { return state_->acceptor.local_endpoint().port(); }

LinkCallbacks Server::link_callbacks() {
  std::weak_ptr<State> weak = state_;
  asio::io_context& io = state_->io;
  auto on = [weak, &io](auto f) {
    asio::post(io, [weak, f = std::move(f)]() mutable {
      if (auto st = weak.lock()) f(*st);
    });
  };
  LinkCallbacks c;
  c.on_connection = [on](bool up, const std::string& m) {
    on([up, m](State& s) { s.on_connection(up, m); });
  };
  c.on_config = [on](const v1::Config& x) { on([x](State& s) { s.on_config(x); }); };
  c.on_status = [on](const v1::Status& x) { on([x](State& s) { s.on_status(x); }); };
  c.on_event = [on](const v1::Event& x) { on([x](State& s) { s.on_event(x); }); };
  c.on_points = [on](const v1::PointsUpdate& x) { on([x](State& s) { s.on_points(x); }); };
  c.on_contours = [on](const v1::ContourList& x) { on([x](State& s) { s.on_contours(x); }); };
  return c;
}

void Server::start(DaemonLink& link) {
  state_->link = &link;
  state_->accept();
}

}  // namespace contourd::web
