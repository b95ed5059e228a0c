#pragma once
// Test harness: starts the built contourd as a child process and talks to it over its API.

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <filesystem>
#include <fstream>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <gtest/gtest.h>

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

inline fs::path make_temp_dir(const std::string& tag) {
  // Short paths: sun_path holds 107 bytes.
  static int counter = 0;
  const fs::path d = fs::path("/tmp") / ("cdt-" + std::to_string(::getpid()) + "-" + std::to_string(counter++) + "-" + tag);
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

inline std::string frame(const google::protobuf::MessageLite& m) { return contourd::wire::encode_frame(m); }

inline int connect_unix(const std::string& path) {
  const int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_un sa{};
  sa.sun_family = AF_UNIX;
  std::strncpy(sa.sun_path, path.c_str(), sizeof sa.sun_path - 1);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&sa), sizeof sa) != 0) {
    ::close(fd);
    return -1;
  }
  return fd;
}

/// One API connection with blocking calls and timeouts.
class Client {
 public:
  explicit Client(const std::string& socket_path) : fd_(connect_unix(socket_path)) {
    if (fd_ < 0) throw std::runtime_error("cannot connect to " + socket_path + ": " + std::strerror(errno));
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
    const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(timeout_s));
    for (;;) {
      const auto r = buf_.next();
      if (r == contourd::wire::FrameDecoder::Result::kFrame) {
        v1::ServerMessage m;
        const auto f = buf_.frame();
        if (!m.ParseFromArray(f.data(), static_cast<int>(f.size()))) throw std::runtime_error("bad server frame");
        return m;
      }
      if (r != contourd::wire::FrameDecoder::Result::kNeedMore) throw std::runtime_error("bad server frame prefix");
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now()).count();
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
      auto m = recv(timeout_s);
      if (!m) throw std::runtime_error(eof_ ? "connection closed before the response" : "no response in time");
      if (m->has_response()) {
        if (m->response().request_id() != r.request_id())
          throw std::runtime_error("response id " + std::to_string(m->response().request_id()) + " for request " +
                                   std::to_string(r.request_id()));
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

struct DaemonOptions {
  std::string sim_speed = "max";
  std::string object;                       // empty: default part
  std::vector<std::string> extra_args;
  std::vector<std::pair<std::string, std::string>> env;
  bool wait_ready = true;
  /// Empty: --listen unix:DIR/api.sock --db DIR/contours.db. Set: no --listen/--db flags (the
  /// defaults apply) and this is the socket to wait for.
  std::string default_paths_socket;
};

/// The built contourd as a child process in its own temporary directory.
class Daemon {
 public:
  using Options = DaemonOptions;

  explicit Daemon(fs::path dir, Options o = Options()) : dir_(std::move(dir)), options_(std::move(o)) { start(); }
  ~Daemon() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      int st = 0;
      ::waitpid(pid_, &st, 0);
    }
  }
  Daemon(const Daemon&) = delete;
  Daemon& operator=(const Daemon&) = delete;

  void start() {
    // CONTOURD_TEST_BIN runs the suite against another build of contourd (e.g. a sanitizer build).
    const char* bin = std::getenv("CONTOURD_TEST_BIN");
    std::vector<std::string> args = {bin != nullptr && *bin != '\0' ? bin : CONTOURD_BIN, "--sim", "--sim-speed",
                                     options_.sim_speed};
    if (options_.default_paths_socket.empty()) {
      for (const std::string& a : {std::string("--listen"), "unix:" + socket_path(), std::string("--db"), db_path()})
        args.push_back(a);
    }
    if (!options_.object.empty()) {
      args.push_back("--object");
      args.push_back(options_.object);
    }
    for (const auto& a : options_.extra_args) args.push_back(a);
    const std::string log = (dir_ / "contourd.log").string();
    pid_ = ::fork();
    if (pid_ == 0) {
      const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
      ::dup2(fd, 1);
      ::dup2(fd, 2);
      for (const auto& [k, v] : options_.env) ::setenv(k.c_str(), v.c_str(), 1);
      std::vector<char*> argv;
      for (auto& a : args) argv.push_back(a.data());
      argv.push_back(nullptr);
      ::execv(argv[0], argv.data());
      _exit(127);
    }
    if (options_.wait_ready && !wait_ready(20.0))
      throw std::runtime_error("contourd did not start listening; log:\n" + log_text());
  }

  bool wait_ready(double timeout_s) {
    const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(timeout_s));
    while (Clock::now() < deadline) {
      const int fd = connect_unix(socket_path());
      if (fd >= 0) {
        ::close(fd);
        return true;
      }
      int st = 0;
      if (::waitpid(pid_, &st, WNOHANG) == pid_) {
        pid_ = -1;
        exit_status_ = st;
        return false;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return false;
  }

  /// Sends `sig` and waits; returns the exit code (or 128 + signal), -1 on timeout.
  int stop(int sig = SIGTERM, double timeout_s = 30.0) {
    if (pid_ <= 0) return decode(exit_status_);
    ::kill(pid_, sig);
    return wait_exit(timeout_s);
  }
  int wait_exit(double timeout_s) {
    const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(timeout_s));
    while (Clock::now() < deadline) {
      int st = 0;
      if (::waitpid(pid_, &st, WNOHANG) == pid_) {
        pid_ = -1;
        exit_status_ = st;
        return decode(st);
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return -1;
  }
  [[nodiscard]] bool running() {
    if (pid_ <= 0) return false;
    int st = 0;
    if (::waitpid(pid_, &st, WNOHANG) == pid_) {
      pid_ = -1;
      exit_status_ = st;
      return false;
    }
    return true;
  }

  [[nodiscard]] std::string socket_path() const {
    return options_.default_paths_socket.empty() ? (dir_ / "api.sock").string() : options_.default_paths_socket;
  }
  [[nodiscard]] std::string db_path() const { return (dir_ / "contours.db").string(); }
  [[nodiscard]] const fs::path& dir() const { return dir_; }
  [[nodiscard]] pid_t pid() const { return pid_; }
  std::string log_text() const {
    std::ifstream in(dir_ / "contourd.log");
    std::stringstream ss;
    ss << in.rdbuf();
    return ss.str();
  }

 private:
  static int decode(int st) {
    if (WIFEXITED(st)) return WEXITSTATUS(st);
    if (WIFSIGNALED(st)) return 128 + WTERMSIG(st);
    return -1;
  }
  fs::path dir_;
  Options options_;
  pid_t pid_ = -1;
  int exit_status_ = 0;
};

/// Polls status until `pred` holds or the timeout passes; returns the last status.
template <typename Pred>
v1::Status wait_status(Client& c, Pred pred, double timeout_s, bool* ok = nullptr) {
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(timeout_s));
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

}  // namespace contourd::test
