#pragma once
// Private to drivers/: what the serial device drivers (Dynamixel arm, FT 300 force table) share
// around their protocol code: the SerialLink, the lifecycle state, the last error (read from
// any thread), log lines prefixed with the device, the I/O thread, and the reconnect loop with
// back-off after a hang-up. A driver's Impl derives from it and keeps its protocol state.

#include <algorithm>
#include <atomic>
#include <chrono>
#include <functional>
#include <mutex>
#include <string>
#include <thread>

#include "contourd/drivers/device.hpp"
#include "contourd/drivers/mailbox.hpp"
#include "serial_link.hpp"

namespace contourd::drivers::detail {

class SerialDevice {
 public:
  SerialDevice(std::string name, const serial::SerialConfig& serial, LogSink sink)
      : link(serial), prefix_(std::move(name) + " " + serial.path + ": "), sink_(std::move(sink)) {}
  ~SerialDevice() { stop_thread(); }
  SerialDevice(const SerialDevice&) = delete;
  SerialDevice& operator=(const SerialDevice&) = delete;

  void log(int level, const std::string& line) const {
    if (sink_) sink_(level, prefix_ + line);
  }
  void set_error(const std::string& e) {
    std::lock_guard lock(error_mutex_);
    last_error_ = e;
  }
  [[nodiscard]] std::string error() const {
    std::lock_guard lock(error_mutex_);
    return last_error_;
  }
  [[nodiscard]] std::string link_message() const {
    return "serial " + link.config().path + ": " + link.link_error().message();
  }

  /// Sleeps `s` seconds, waking early when stop is set.
  void sleep_interruptible(double s) {
    using Steady = std::chrono::steady_clock;
    const auto until = Steady::now() + std::chrono::duration_cast<Steady::duration>(std::chrono::duration<double>(s));
    while (!stop && Steady::now() < until) {
      std::this_thread::sleep_for(std::min<Steady::duration>(until - Steady::now(), std::chrono::milliseconds(10)));
    }
  }

  /// After a hang-up (I/O thread): fault "PATH: ...; reconnecting", then reopen with back-off
  /// (`initial_s` doubling to `max_s`) until `bring_up` (run on the reopened link) returns "";
  /// then active again with `done_message` logged. Returns false if stopped first.
  bool reconnect(double initial_s, double max_s, const std::function<std::string()>& bring_up,
                 const std::string& done_message) {
    const std::string why = link_message();
    set_error(why + "; reconnecting");
    state = DeviceState::kFault;
    log(kLogWarning, "link lost (" + why + "); reconnecting");
    link.close();
    double backoff = initial_s;
    std::string last;
    while (!stop) {
      sleep_interruptible(backoff);
      if (stop) break;
      std::string err;
      if (!link.open(&err)) {
        err = bring_up();
        if (err.empty()) {
          set_error({});
          state = DeviceState::kActive;
          reconnects.fetch_add(1, std::memory_order_relaxed);
          log(kLogNotice, done_message);
          return true;
        }
        link.close();
      }
      if (err != last) log(kLogInfo, "reconnect attempt failed: " + err);
      last = err;
      backoff = std::min(backoff * 2.0, max_s);
    }
    return false;
  }

  /// Opens the link (configure); on failure records and logs the port's message.
  std::error_code open_link() {
    std::string why;
    if (auto ec = link.open(&why)) {
      set_error(why);
      log(kLogError, why);
      return ec;
    }
    return {};
  }
  /// reset(): reopens the link if it is closed or hung up; on failure records the message.
  std::error_code reopen_if_down() {
    if (link.is_open() && !link.link_down()) return {};
    std::string why;
    if (auto ec = link.open(&why)) {
      set_error(why);
      return ec;
    }
    return {};
  }

  /// The I/O thread runs `body` until it returns (it polls `stop`).
  void start_thread(std::function<void()> body) {
    stop = false;
    io_thread_ = std::thread(std::move(body));
  }
  void stop_thread() {
    stop = true;
    if (io_thread_.joinable()) io_thread_.join();
  }

  SerialLink link;
  /// Lifecycle state: the lifecycle thread moves it; the I/O thread moves active -> fault and,
  /// after a reconnect, back.
  std::atomic<DeviceState> state{DeviceState::kUnconfigured};
  std::atomic<bool> stop{false};
  std::atomic<std::uint64_t> reconnects{0};

 private:
  std::string prefix_;
  LogSink sink_;
  mutable std::mutex error_mutex_;
  std::string last_error_;
  std::thread io_thread_;
};

}  // namespace contourd::drivers::detail
