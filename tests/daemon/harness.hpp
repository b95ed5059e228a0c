#pragma once
// Test harness: starts the built contourd as a child process (the shared fixture of
// tests/support) and talks to it over its API.

#include <fcntl.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <filesystem>
#include <fstream>
#include <memory>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "../support/daemon_process.hpp"
#include "contour/v1/api.pb.h"
#include "contour/v1/framing.hpp"

namespace contourd::test {

namespace fs = std::filesystem;
namespace v1 = contour::v1;
using Clock = std::chrono::steady_clock;

/// Removes the temporary directories at the end of the run when every test passed (kept for
/// inspection otherwise).
class TempDirs : public ::testing::Environment {
 public:
  static std::vector<fs::path>& dirs() {
    static std::vector<fs::path> d;
    return d;
  }
  void TearDown() override {
    if (!::testing::UnitTest::GetInstance()->Passed()) return;
    std::error_code ec;
    for (const auto& d : dirs()) fs::remove_all(d, ec);
  }
};
inline ::testing::Environment* const kTempDirs = ::testing::AddGlobalTestEnvironment(new TempDirs);

/// CONTOURD_TEST_TIMEOUT_SCALE (at least 1; scripts/test-sanitizers sets it): the factor on the
/// guard a request's response is awaited with. A sanitizer build on a shared machine answers
/// slower; the guard catches a daemon that never answers, it measures nothing.
inline double timeout_scale() {
  static const double scale = [] {
    const char* e = std::getenv("CONTOURD_TEST_TIMEOUT_SCALE");
    const double v = e != nullptr ? std::atof(e) : 1.0;
    return v > 1.0 ? v : 1.0;
  }();
  return scale;
}

inline fs::path make_temp_dir(const std::string& tag) {
  // Short paths: sun_path holds 107 bytes.
  static int counter = 0;
  const fs::path d = fs::path("/tmp") / ("cdt-" + std::to_string(::getpid()) + "-" +
                                         std::to_string(counter++) + "-" + tag);
  fs::remove_all(d);
  fs::create_directories(d);
  TempDirs::dirs().push_back(d);
  return d;
}

inline std::string varint(std::uint32_t v) {
  std::string out;
  contourd::wire::append_varint32(out, v);
  return out;
}

inline std::string frame(const google::protobuf::MessageLite& m) {
  return contourd::wire::encode_frame(m);
}

/// One API connection with blocking calls and timeouts.
class Client {
 public:
  explicit Client(const std::string& socket_path) : fd_(connect_unix(socket_path)) {
    if (fd_ < 0)
      throw std::runtime_error("cannot connect to " + socket_path + ": " + std::strerror(errno));
  }
  ~Client() { close(); }
  Client(const Client&) = delete;
  Client& operator=(const Client&) = delete;

  void close() {
    if (fd_ >= 0) ::close(fd_);
    fd_ = -1;
  }
  [[nodiscard]] int fd() const { return fd_; }

  void send_raw(const std::string& bytes) {
    std::size_t off = 0;
    while (off < bytes.size()) {
      const ssize_t n = ::send(fd_, bytes.data() + off, bytes.size() - off, MSG_NOSIGNAL);
      if (n <= 0) throw std::runtime_error(std::string("send: ") + std::strerror(errno));
      off += static_cast<std::size_t>(n);
    }
  }
  void send(const v1::Request& r) { send_raw(frame(r)); }

  /// Next server message, or nullopt on timeout or EOF (eof() tells which).
  std::optional<v1::ServerMessage> recv(double timeout_s = 10.0) {
    const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                             std::chrono::duration<double>(timeout_s));
    for (;;) {
      const auto r = buf_.next();
      if (r == contourd::wire::FrameDecoder::Result::kFrame) {
        v1::ServerMessage m;
        const auto f = buf_.frame();
        if (!m.ParseFromArray(f.data(), static_cast<int>(f.size())))
          throw std::runtime_error("bad server frame");
        return m;
      }
      if (r != contourd::wire::FrameDecoder::Result::kNeedMore)
        throw std::runtime_error("bad server frame prefix");
      const auto left =
          std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now()).count();
      if (left <= 0) return std::nullopt;
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, static_cast<int>(left)) <= 0) return std::nullopt;
      char tmp[65536];
      const ssize_t n = ::recv(fd_, tmp, sizeof tmp, 0);
      if (n <= 0) {
        eof_ = true;
        return std::nullopt;
      }
      buf_.append(tmp, static_cast<std::size_t>(n));
    }
  }
  [[nodiscard]] bool eof() const { return eof_; }

  /// Sends a request and returns its response; pushes received meanwhile are kept in pushes().
  v1::Response call(v1::Request r, double timeout_s = 10.0) {
    r.set_request_id(++next_id_);
    send(r);
    for (;;) {
      auto m = recv(timeout_s * timeout_scale());
      if (!m)
        throw std::runtime_error(eof_ ? "connection closed before the response"
                                      : "no response in time");
      if (m->has_response()) {
        if (m->response().request_id() != r.request_id())
          throw std::runtime_error("response id " + std::to_string(m->response().request_id()) +
                                   " for request " + std::to_string(r.request_id()));
        return m->response();
      }
      pushes_.push_back(std::move(*m));
    }
  }
  std::deque<v1::ServerMessage>& pushes() { return pushes_; }

  v1::Status status() {
    v1::Request r;
    r.mutable_get_status();
    auto resp = call(r);
    if (!resp.has_status()) throw std::runtime_error("GetStatus: " + resp.DebugString());
    return resp.status();
  }
  v1::Response acquire() {
    v1::Request r;
    r.mutable_acquire_control();
    return call(r);
  }

 private:
  int fd_ = -1;
  contourd::wire::FrameDecoder buf_{std::size_t{1} << 30};
  bool eof_ = false;
  std::uint64_t next_id_ = 0;
  std::deque<v1::ServerMessage> pushes_;
};

/// The built contourd on the simulated cell (tests/support/daemon_process.hpp).
using Daemon = DaemonProcess;

/// Polls status until `pred` holds or the timeout passes; returns the last status.
template <typename Pred>
v1::Status wait_status(Client& c, Pred pred, double timeout_s, bool* ok = nullptr) {
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                           std::chrono::duration<double>(timeout_s));
  v1::Status s;
  for (;;) {
    s = c.status();
    if (pred(s)) {
      if (ok) *ok = true;
      return s;
    }
    if (Clock::now() > deadline) {
      if (ok) *ok = false;
      return s;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
}

/// The stored contour's summary (state, fault, point count...); throws with the reply when it
/// has none.
inline v1::ContourInfo contour_info(Client& c, std::uint64_t id) {
  v1::Request r;
  r.mutable_get_contour()->set_id(id);
  r.mutable_get_contour()->set_limit(1);
  const auto resp = c.call(r);
  if (!resp.has_contour()) throw std::runtime_error(resp.DebugString());
  return resp.contour().info();
}

/// A test that runs one daemon of its own and prints the daemon's log when it failed.
class DaemonTest : public ::testing::Test {
 protected:
  void TearDown() override {
    if (HasFailure() && daemon_)
      std::fprintf(stderr, "--- contourd log ---\n%s\n", daemon_->log_text().c_str());
  }
  std::unique_ptr<Daemon> daemon_;
};

}  // namespace contourd::test
