#pragma once
// Test helpers: start the real contourd (--sim --sim-speed max) on a temporary socket and
// database, and run programs (contourctl) capturing stdout, stderr and the exit code (the
// shared fixtures of tests/support, with the C++ client as the readiness probe).

#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "../support/daemon_process.hpp"
#include "../support/process.hpp"
#include "contourd/clients/client.hpp"

namespace contourd::clients::test_support {

using contourd::test::read_file;
using contourd::test::run;
using contourd::test::RunResult;
using contourd::test::spawn;
using contourd::test::TempDir;
using contourd::test::wait_exit;

// The real daemon on the simulated cell, on a temporary socket and database.
class Daemon {
 public:
  explicit Daemon(std::vector<std::string> extra_args = {}, std::string sim_speed = "max")
      : process_(dir_.path(), options(std::move(extra_args), std::move(sim_speed))) {
    // Ready when it answers a request, not only when it listens.
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
    for (;;) {
      if (!process_.running())
        throw std::runtime_error("contourd exited during start-up:\n" + log());
      try {
        Client probe(parse_address(address()));
        contour::v1::Request r;
        r.mutable_get_status();
        (void)probe.call(r, std::chrono::seconds(5));
        break;
      } catch (const std::exception&) {
        if (std::chrono::steady_clock::now() >= deadline) {
          throw std::runtime_error("contourd did not answer within 30 s:\n" + log());
        }
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
      }
    }
  }
  Daemon(const Daemon&) = delete;
  Daemon& operator=(const Daemon&) = delete;
  ~Daemon() { stop(); }

  // SIGTERM, then SIGKILL after 20 s. Returns the exit code.
  int stop() {
    const int code = process_.stop(SIGTERM, 20.0);
    return code >= 0 ? code : process_.stop(SIGKILL, 20.0);
  }

  [[nodiscard]] std::string address() const { return "unix:" + process_.socket_path(); }
  [[nodiscard]] const std::filesystem::path& dir() const { return dir_.path(); }
  [[nodiscard]] std::string log() const { return process_.log_text(); }

 private:
  static contourd::test::DaemonOptions options(std::vector<std::string> extra_args,
                                               std::string sim_speed) {
    contourd::test::DaemonOptions o;
    o.sim_speed = std::move(sim_speed);
    o.extra_args = {"--log-level", "info"};
    for (auto& a : extra_args) o.extra_args.push_back(std::move(a));
    o.wait_ready = false;
    return o;
  }
  TempDir dir_;
  contourd::test::DaemonProcess process_;
};

}  // namespace contourd::clients::test_support
