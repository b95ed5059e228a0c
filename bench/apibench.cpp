// contourd-apibench: load on contourd's API, and the floor it is compared with.
//
//   contourd-apibench status --connect ADDR [--clients N] [--subscribers M --rate HZ]
//                            [--request-rate HZ] [--seconds S] [--json]
//       N clients (one thread and one connection each) send GetStatus back to back (or each at
//       --request-rate) and time
//       each round trip; M more connections subscribe to status at HZ and count the pushes
//       (status-stream throughput). Prints p50/p99/max of the round trips, requests/s, pushes/s.
//   contourd-apibench echo --listen unix:PATH|tcp:127.0.0.1:PORT [--clients N]
//                          [--reply-bytes B] [--seconds S] [--json]
//       The floor: a minimal server (one Asio I/O thread, like the daemon's) that answers every
//       length-prefixed frame with a B-byte frame, no parsing; N blocking clients send a
//       GetStatus-sized request and time the round trip, over the same socket type.
//
// Both client sides use the same blocking pattern as contourd::client (write, poll, read).

#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/local/stream_protocol.hpp>
#include <boost/asio/read.hpp>
#include <boost/asio/write.hpp>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <functional>
#include <memory>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "contour/v1/api.pb.h"
#include "contour/v1/framing.hpp"
#include "contourd/clients/client.hpp"

namespace asio = boost::asio;
using Clock = std::chrono::steady_clock;

namespace {

struct Options {
  std::string mode;
  std::string address;
  int clients = 1;
  int subscribers = 0;
  double rate_hz = 100.0;
  double request_rate_hz = 0.0;  // per client; 0: back to back
  double seconds = 3.0;
  std::size_t reply_bytes = 400;
  bool json = false;
};

[[noreturn]] void usage(const std::string& why) {
  std::fprintf(
      stderr,
      "contourd-apibench: %s\n"
      "usage: contourd-apibench status --connect ADDR [--clients N] [--subscribers M --rate HZ] "
      "[--request-rate HZ] [--seconds S] [--json]\n"
      "       contourd-apibench echo --listen ADDR [--clients N] [--reply-bytes B] [--seconds S] "
      "[--json]\n",
      why.c_str());
  std::exit(2);
}

Options parse(int argc, char** argv) {
  if (argc < 2) usage("a command is needed");
  Options o;
  o.mode = argv[1];
  if (o.mode != "status" && o.mode != "echo") usage("unknown command " + o.mode);
  for (int i = 2; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) usage(a + " needs a value");
      return argv[++i];
    };
    try {
      if (a == "--connect" || a == "--listen")
        o.address = value();
      else if (a == "--clients")
        o.clients = std::stoi(value());
      else if (a == "--subscribers")
        o.subscribers = std::stoi(value());
      else if (a == "--rate")
        o.rate_hz = std::stod(value());
      else if (a == "--request-rate")
        o.request_rate_hz = std::stod(value());
      else if (a == "--seconds")
        o.seconds = std::stod(value());
      else if (a == "--reply-bytes")
        o.reply_bytes = static_cast<std::size_t>(std::stoul(value()));
      else if (a == "--json")
        o.json = true;
      else
        usage("unknown option " + a);
    } catch (const std::logic_error&) {
      usage("bad value for " + a);
    }
  }
  if (o.address.empty()) usage("--connect/--listen is needed");
  if (o.clients < 0 || o.subscribers < 0 || o.seconds <= 0)
    usage("counts must be >= 0, seconds > 0");
  return o;
}

struct Percentiles {
  std::size_t n = 0;
  double p50_us = 0, p99_us = 0, max_us = 0, mean_us = 0;
};

Percentiles percentiles(std::vector<double> v_us) {
  Percentiles p;
  p.n = v_us.size();
  if (v_us.empty()) return p;
  std::sort(v_us.begin(), v_us.end());
  auto at = [&](double q) {
    return v_us[std::min(v_us.size() - 1, static_cast<std::size_t>(q * v_us.size()))];
  };
  p.p50_us = at(0.50);
  p.p99_us = at(0.99);
  p.max_us = v_us.back();
  double sum = 0;
  for (double x : v_us) sum += x;
  p.mean_us = sum / v_us.size();
  return p;
}

// ------------------------------------------------------------------------------------------
// status: the real API through contourd::client.

int run_status(const Options& o) {
  const auto address = contourd::clients::parse_address(o.address);
  std::atomic<bool> go{false}, stop{false};
  std::atomic<int> failures{0};
  std::vector<std::vector<double>> rtts(o.clients);
  std::vector<std::uint64_t> pushes(o.subscribers, 0);
  std::atomic<std::size_t> status_bytes{0};
  std::vector<std::thread> threads;
  // Connect everyone first, so the timed window has every connection open.
  std::vector<std::unique_ptr<contourd::clients::Client>> conns;
  for (int i = 0; i < o.clients + o.subscribers; ++i)
    conns.push_back(std::make_unique<contourd::clients::Client>(address));
  for (int i = 0; i < o.subscribers; ++i) {
    threads.emplace_back([&, i] {
      auto& c = *conns[o.clients + i];
      try {
        contour::v1::Request r;
        r.mutable_subscribe()->set_rate_hz(o.rate_hz);
        (void)c.call(r);
        while (!go.load()) std::this_thread::yield();
        while (!stop.load()) {
          auto m = c.next_push(std::chrono::milliseconds(200));
          if (m && m->has_status_update()) ++pushes[i];
        }
      } catch (const std::exception& e) {
        std::fprintf(stderr, "subscriber %d: %s\n", i, e.what());
        ++failures;
      }
    });
  }
  for (int i = 0; i < o.clients; ++i) {
    threads.emplace_back([&, i] {
      auto& c = *conns[i];
      auto& v = rtts[i];
      v.reserve(1 << 16);
      try {
        while (!go.load()) std::this_thread::yield();
        auto next = Clock::now();
        const auto period = o.request_rate_hz > 0
                                ? std::chrono::duration_cast<Clock::duration>(
                                      std::chrono::duration<double>(1.0 / o.request_rate_hz))
                                : Clock::duration::zero();
        while (!stop.load()) {
          if (o.request_rate_hz > 0) {
            next += period;
            std::this_thread::sleep_until(next);
          }
          contour::v1::Request r;
          r.mutable_get_status();
          const auto t0 = Clock::now();
          const auto resp = c.call(r);
          v.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
          if (i == 0 && v.size() == 1) status_bytes = resp.ByteSizeLong();
        }
      } catch (const std::exception& e) {
        std::fprintf(stderr, "client %d: %s\n", i, e.what());
        ++failures;
      }
    });
  }
  const auto t0 = Clock::now();
  go = true;
  std::this_thread::sleep_for(std::chrono::duration<double>(o.seconds));
  stop = true;
  for (auto& t : threads) t.join();
  const double elapsed_s = std::chrono::duration<double>(Clock::now() - t0).count();
  std::vector<double> all;
  for (auto& v : rtts) all.insert(all.end(), v.begin(), v.end());
  const auto p = percentiles(std::move(all));
  std::uint64_t push_total = 0;
  for (auto n : pushes) push_total += n;
  const double push_rate = push_total / elapsed_s;
  const double per_sub = o.subscribers ? push_rate / o.subscribers : 0.0;
  if (o.json) {
    std::printf(
        "{\"mode\": \"status\", \"address\": \"%s\", \"clients\": %d, \"subscribers\": %d, "
        "\"rate_hz\": %.1f, \"seconds\": %.3f, \"requests\": %zu, \"requests_per_s\": %.1f, "
        "\"p50_us\": %.2f, \"p99_us\": %.2f, \"max_us\": %.2f, \"mean_us\": %.2f, "
        "\"status_response_bytes\": %zu, \"pushes\": %llu, \"pushes_per_s\": %.1f, "
        "\"pushes_per_s_per_subscriber\": %.2f, \"failures\": %d}\n",
        o.address.c_str(), o.clients, o.subscribers, o.rate_hz, elapsed_s, p.n, p.n / elapsed_s,
        p.p50_us, p.p99_us, p.max_us, p.mean_us, status_bytes.load(),
        static_cast<unsigned long long>(push_total), push_rate, per_sub, failures.load());
  } else {
    std::printf(
        "GetStatus over %s, %d clients: %zu round trips in %.2f s (%.0f/s), p50 %.1f us, p99 %.1f "
        "us, "
        "max %.1f us (response %zu bytes)\n",
        o.address.c_str(), o.clients, p.n, elapsed_s, p.n / elapsed_s, p.p50_us, p.p99_us, p.max_us,
        status_bytes.load());
    if (o.subscribers)
      std::printf("status stream: %d subscribers at %.0f Hz: %.0f pushes/s (%.1f per subscriber)\n",
                  o.subscribers, o.rate_hz, push_rate, per_sub);
  }
  return failures.load() ? 1 : 0;
}

// ------------------------------------------------------------------------------------------
// echo: the floor.

// Frames of any size the echo may be asked for.
constexpr std::size_t kMaxEchoFrameBytes = 1U << 30;

template <class Socket>
class EchoSession : public std::enable_shared_from_this<EchoSession<Socket>> {
 public:
  EchoSession(Socket socket, const std::string& reply)
      : socket_(std::move(socket)), reply_(reply) {}
  void start() { read(); }

 private:
  void read() {
    auto self = this->shared_from_this();
    socket_.async_read_some(asio::buffer(buf_),
                            [self](boost::system::error_code ec, std::size_t n) {
                              if (ec) return;
                              self->decoder_.append(self->buf_.data(), n);
                              self->consume();
                            });
  }
  void consume() {
    std::size_t frames = 0;
    while (decoder_.next() == contourd::wire::FrameDecoder::Result::kFrame) ++frames;
    if (frames == 0) return read();
    out_.clear();
    for (std::size_t i = 0; i < frames; ++i) out_ += reply_;
    auto self = this->shared_from_this();
    asio::async_write(socket_, asio::buffer(out_),
                      [self](boost::system::error_code ec, std::size_t) {
                        if (!ec) self->read();
                      });
  }
  Socket socket_;
  const std::string& reply_;
  std::array<char, 65536> buf_{};
  contourd::wire::FrameDecoder decoder_{kMaxEchoFrameBytes};
  std::string out_;
};

template <class Acceptor, class Socket>
void accept_loop(Acceptor& acceptor, const std::string& reply) {
  acceptor.async_accept([&acceptor, &reply](boost::system::error_code ec, Socket s) {
    if (ec) return;
    if constexpr (std::is_same_v<Socket, asio::ip::tcp::socket>)
      s.set_option(asio::ip::tcp::no_delay(true));
    std::make_shared<EchoSession<Socket>>(std::move(s), reply)->start();
    accept_loop<Acceptor, Socket>(acceptor, reply);
  });
}

int connect_fd(const contourd::clients::Address& a) {
  if (a.kind == contourd::clients::Address::Kind::kUnix) {
    const int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_un sa{};
    sa.sun_family = AF_UNIX;
    std::snprintf(sa.sun_path, sizeof sa.sun_path, "%s", a.path.c_str());
    if (::connect(fd, reinterpret_cast<sockaddr*>(&sa), sizeof sa) != 0)
      throw std::runtime_error("cannot connect to " + a.to_string() + ": " + std::strerror(errno));
    return fd;
  }
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_in sa{};
  sa.sin_family = AF_INET;
  sa.sin_port = htons(a.port);
  if (::inet_pton(AF_INET, a.host.c_str(), &sa.sin_addr) != 1)
    throw std::runtime_error("bad IPv4 host " + a.host);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&sa), sizeof sa) != 0)
    throw std::runtime_error("cannot connect to " + a.to_string() + ": " + std::strerror(errno));
  int one = 1;
  ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
  return fd;
}

int run_echo(const Options& o) {
  // tcp:HOST:0 picks a free port (parse_address wants 1..65535).
  const bool any_port = o.address.starts_with("tcp:") && o.address.ends_with(":0");
  auto address = contourd::clients::parse_address(
      any_port ? o.address.substr(0, o.address.size() - 1) + "1" : o.address);
  if (any_port) address.port = 0;
  std::string reply;
  contourd::wire::append_varint32(reply, static_cast<std::uint32_t>(o.reply_bytes));
  reply.append(o.reply_bytes, 'x');
  asio::io_context io;
  std::unique_ptr<asio::local::stream_protocol::acceptor> unix_acceptor;
  std::unique_ptr<asio::ip::tcp::acceptor> tcp_acceptor;
  if (address.kind == contourd::clients::Address::Kind::kUnix) {
    ::unlink(address.path.c_str());
    unix_acceptor = std::make_unique<asio::local::stream_protocol::acceptor>(
        io, asio::local::stream_protocol::endpoint(address.path));
    accept_loop<asio::local::stream_protocol::acceptor, asio::local::stream_protocol::socket>(
        *unix_acceptor, reply);
  } else {
    tcp_acceptor = std::make_unique<asio::ip::tcp::acceptor>(
        io, asio::ip::tcp::endpoint(asio::ip::make_address(address.host), address.port));
    accept_loop<asio::ip::tcp::acceptor, asio::ip::tcp::socket>(*tcp_acceptor, reply);
  }
  contourd::clients::Address target = address;
  if (tcp_acceptor) target.port = tcp_acceptor->local_endpoint().port();
  std::thread server([&] { io.run(); });

  // A GetStatus request frame, as contourd::client sends it.
  contour::v1::Request req;
  req.set_request_id(12345);
  req.mutable_get_status();
  const std::string frame = contourd::wire::encode_frame(req);

  std::atomic<bool> go{false}, stop{false};
  std::atomic<int> failures{0};
  std::vector<std::vector<double>> rtts(o.clients);
  std::vector<int> fds;
  for (int i = 0; i < o.clients; ++i) fds.push_back(connect_fd(target));
  std::vector<std::thread> threads;
  for (int i = 0; i < o.clients; ++i) {
    threads.emplace_back([&, i] {
      const int fd = fds[i];
      std::vector<char> buf(65536);
      rtts[i].reserve(1 << 16);
      while (!go.load()) std::this_thread::yield();
      while (!stop.load()) {
        const auto t0 = Clock::now();
        if (::send(fd, frame.data(), frame.size(), MSG_NOSIGNAL) !=
            static_cast<ssize_t>(frame.size())) {
          ++failures;
          return;
        }
        contourd::wire::FrameDecoder decoder(kMaxEchoFrameBytes);
        for (;;) {
          pollfd p{fd, POLLIN, 0};
          if (::poll(&p, 1, 10000) <= 0) {
            ++failures;
            return;
          }
          const ssize_t n = ::read(fd, buf.data(), buf.size());
          if (n <= 0) {
            ++failures;
            return;
          }
          decoder.append(buf.data(), static_cast<std::size_t>(n));
          if (decoder.next() == contourd::wire::FrameDecoder::Result::kFrame) break;
        }
        rtts[i].push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
      }
    });
  }
  const auto t0 = Clock::now();
  go = true;
  std::this_thread::sleep_for(std::chrono::duration<double>(o.seconds));
  stop = true;
  for (auto& t : threads) t.join();
  const double elapsed_s = std::chrono::duration<double>(Clock::now() - t0).count();
  for (int fd : fds) ::close(fd);
  io.stop();
  server.join();
  if (address.kind == contourd::clients::Address::Kind::kUnix) ::unlink(address.path.c_str());
  std::vector<double> all;
  for (auto& v : rtts) all.insert(all.end(), v.begin(), v.end());
  const auto p = percentiles(std::move(all));
  if (o.json) {
    std::printf(
        "{\"mode\": \"echo\", \"address\": \"%s\", \"clients\": %d, \"reply_bytes\": %zu, "
        "\"seconds\": %.3f, \"requests\": %zu, \"requests_per_s\": %.1f, \"p50_us\": %.2f, "
        "\"p99_us\": %.2f, \"max_us\": %.2f, \"mean_us\": %.2f, \"failures\": %d}\n",
        o.address.c_str(), o.clients, o.reply_bytes, elapsed_s, p.n, p.n / elapsed_s, p.p50_us,
        p.p99_us, p.max_us, p.mean_us, failures.load());
  } else {
    std::printf(
        "echo over %s, %d clients, %zu-byte replies: %zu round trips in %.2f s, p50 %.1f us, p99 "
        "%.1f us, "
        "max %.1f us\n",
        o.address.c_str(), o.clients, o.reply_bytes, p.n, elapsed_s, p.p50_us, p.p99_us, p.max_us);
  }
  return failures.load() ? 1 : 0;
}

}  // namespace

int main(int argc, char** argv) {
  const Options o = parse(argc, argv);
  try {
    return o.mode == "status" ? run_status(o) : run_echo(o);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "contourd-apibench: %s\n", e.what());
    return 1;
  }
}
