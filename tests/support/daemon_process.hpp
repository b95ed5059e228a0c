#pragma once
/// @file
/// The one test fixture that starts the built contourd: the simulated cell, a socket and a
/// database in a directory of the test's, as a child process the test can signal and wait for.
/// Needs CONTOURD_BIN (the built daemon's path) defined by the test target.

#include <signal.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "process.hpp"

namespace contourd::test {

/// A connected Unix stream socket, or -1.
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

struct DaemonOptions {
  std::string sim_speed = "max";
  std::string object;  // empty: default part
  std::vector<std::string> extra_args;
  std::vector<std::pair<std::string, std::string>> env;
  bool wait_ready = true;
  /// Empty: --listen unix:DIR/api.sock --db DIR/contours.db. Set: no --listen/--db flags (the
  /// defaults apply) and this is the socket to wait for.
  std::string default_paths_socket;
};

/// The built contourd as a child process in the directory `dir`; its stdout and stderr go to
/// DIR/contourd.log.
class DaemonProcess {
 public:
  using Options = DaemonOptions;
  using Clock = std::chrono::steady_clock;

  explicit DaemonProcess(std::filesystem::path dir, Options o = Options())
      : dir_(std::move(dir)), options_(std::move(o)) {
    start();
  }
  ~DaemonProcess() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      int st = 0;
      ::waitpid(pid_, &st, 0);
    }
  }
  DaemonProcess(const DaemonProcess&) = delete;
  DaemonProcess& operator=(const DaemonProcess&) = delete;

  void start() {
    // CONTOURD_TEST_BIN runs the suite against another build of contourd (e.g. a sanitizer build).
    const char* bin = std::getenv("CONTOURD_TEST_BIN");
    std::vector<std::string> args = {bin != nullptr && *bin != '\0' ? bin : CONTOURD_BIN, "--sim",
                                     "--sim-speed", options_.sim_speed};
    if (options_.default_paths_socket.empty()) {
      for (const std::string& a :
           {std::string("--listen"), "unix:" + socket_path(), std::string("--db"), db_path()})
        args.push_back(a);
    }
    if (!options_.object.empty()) {
      args.push_back("--object");
      args.push_back(options_.object);
    }
    for (const auto& a : options_.extra_args) args.push_back(a);
    std::vector<std::string> env;
    for (const auto& [k, v] : options_.env) env.push_back(k + "=" + v);
    const std::filesystem::path log = dir_ / "contourd.log";
    pid_ = spawn(args, log, log, env);
    if (options_.wait_ready && !wait_ready(20.0))
      throw std::runtime_error("contourd did not start listening; log:\n" + log_text());
  }

  /// Waits until the socket accepts a connection; false when the daemon exits or time runs out.
  bool wait_ready(double timeout_s) {
    const auto deadline = Clock::now() + to_duration(timeout_s);
    while (Clock::now() < deadline) {
      const int fd = connect_unix(socket_path());
      if (fd >= 0) {
        ::close(fd);
        return true;
      }
      if (!running()) return false;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return false;
  }

  /// Sends `sig` and waits; returns the exit code (or 128 + signal), -1 on timeout.
  int stop(int sig = SIGTERM, double timeout_s = 30.0) {
    if (pid_ <= 0) return exit_code_of(exit_status_);
    ::kill(pid_, sig);
    return wait_exit(timeout_s);
  }
  /// Waits for the exit; returns the exit code (or 128 + signal), -1 on timeout.
  int wait_exit(double timeout_s) {
    const auto deadline = Clock::now() + to_duration(timeout_s);
    while (Clock::now() < deadline) {
      if (!running()) return exit_code_of(exit_status_);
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
    return options_.default_paths_socket.empty() ? (dir_ / "api.sock").string()
                                                 : options_.default_paths_socket;
  }
  [[nodiscard]] std::string db_path() const { return (dir_ / "contours.db").string(); }
  [[nodiscard]] const std::filesystem::path& dir() const { return dir_; }
  [[nodiscard]] pid_t pid() const { return pid_; }
  [[nodiscard]] std::string log_text() const { return read_file(dir_ / "contourd.log"); }

 private:
  static Clock::duration to_duration(double s) {
    return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
  }
  std::filesystem::path dir_;
  Options options_;
  pid_t pid_ = -1;
  int exit_status_ = 0;
};

}  // namespace contourd::test
