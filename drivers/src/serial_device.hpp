#pragma once
// Private to drivers/: what the serial device drivers (Dynamixel arm, FT 300 force table) share
// around their protocol code, on top of the lifecycle (LifecycleDevice: state, last error, log
// prefix): the SerialLink, the I/O thread, and the reconnect loop with back-off after a
// hang-up. A driver's Impl derives from it and keeps its protocol state.

#include <algorithm>
#include <atomic>
#include <chrono>
#include <functional>
#include <mutex>
#include <string>

#include "contourd/drivers/device.hpp"
#include "contourd/drivers/io_executor.hpp"
#include "contourd/drivers/lifecycle_device.hpp"
#include "contourd/drivers/mailbox.hpp"
#include "contourd/drivers/meters.hpp"
#include "serial_link.hpp"

namespace contourd::drivers::detail {

class SerialDevice : public LifecycleDevice {
 public:
  SerialDevice(std::string name, const serial::SerialConfig& serial, const Clock* clock,
               LogSink sink)
      : LifecycleDevice(std::move(name) + " " + serial.path + ": ", std::move(sink)),
        link(serial, clock ? *clock : SteadyClock::instance()) {}
  ~SerialDevice() override { stop_thread(); }
  [[nodiscard]] std::string link_message() const {
    return "serial " + link.config().path + ": " + link.link_error().message();
  }

  /// Waits `s` seconds on the driver's clock. Returns false when stop_thread() cut it short.
  bool sleep_s(double s) { return link.sleep_until(link.after_s(s)); }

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
      if (!sleep_s(backoff) || stop) break;
      std::string err;
      if (!link.open(&err)) {
        err = bring_up();
        if (stop) break;  // a bring-up cut short is no failed attempt
        if (err.empty()) {
          // Counted and logged before the state says active: whoever sees it active (a
          // reset, a test) finds the reconnection already told.
          set_error({});
          reconnects.fetch_add(1, std::memory_order_relaxed);
          log(kLogNotice, done_message);
          state = DeviceState::kActive;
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
    if (serial::is_unix_socket_path(link.config().path)) {
      log(kLogInfo, "a Unix socket, not a tty: baud, parity, stop_bits and exclusive do not apply");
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
    io_.start();
    io_.post(std::move(body));
  }
  /// Ends the I/O thread: its waits on the link return at once (a reply or a back-off is not
  /// waited for, on any clock) and its loop, seeing `stop`, returns without a fault.
  void stop_thread() {
    stop = true;
    link.abort_waits();
    io_.stop();
    link.allow_waits();
  }

  SerialLink link;
  std::atomic<bool> stop{false};
  std::atomic<std::uint64_t> reconnects{0};

 private:
  IoExecutor io_;  // runs the driver's blocking I/O loop as one long handler
};

}  // namespace contourd::drivers::detail
