#pragma once
// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
/// @file
/// The daemon's life on the I/O thread: the systemd watchdog (pinged, from a thread of its own,
/// only while both the tracker thread's and the I/O thread's heartbeats advance), SIGTERM/SIGINT (a
/// safe stop, then the end), SIGHUP (reload what can change while running).

#include <atomic>
#include <boost/asio/awaitable.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/signal_set.hpp>
#include <boost/asio/steady_timer.hpp>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
#include <string>
#include <thread>

#include "contourd/daemon/config.hpp"
#include "contourd/daemon/notify.hpp"
#include "contourd/daemon/tracker_link.hpp"
#include "contourd/daemon/tracker_thread.hpp"

namespace contourd::daemon {

class Lifecycle {
 public:
  /// What the rest of the daemon does when it stops.
  struct Hooks {
    std::function<void()> stop_accepting;  ///< close the listeners
    std::function<void()> finish;          ///< close the sessions, end every wait
  };

  /// `signals` holds SIGTERM, SIGINT and SIGHUP (added as early as possible: a client that
  /// sees the socket may send SIGTERM at once). `daemon` and `api` are the running
  /// configuration SIGHUP updates. All references must outlive this object.
  Lifecycle(boost::asio::io_context& io, boost::asio::signal_set& signals, Notifier& notifier,
            TrackerThread& tracker, TrackerLink& link, std::string config_file,
            DaemonConfig& daemon, ApiConfig& api, Hooks hooks);
  ~Lifecycle();
  Lifecycle(const Lifecycle&) = delete;
  Lifecycle& operator=(const Lifecycle&) = delete;

  /// Starts the watchdog and the signal handling.
  void start();
  /// Stops the daemon: stops accepting, stops a running motion safely (retreat) within
  /// daemon.shutdown_timeout_s, then ends every loop so the I/O thread returns.
  boost::asio::awaitable<void> shutdown(const char* why);

  [[nodiscard]] bool stopping() const noexcept { return stopping_; }
  /// 0, or 1 if the safe stop did not finish in time.
  [[nodiscard]] int exit_code() const noexcept { return exit_code_; }

 private:
  boost::asio::awaitable<void> io_heartbeat();
  void watchdog_run();
  void stop_watchdog();
  boost::asio::awaitable<void> signal_loop();
  void reload();

  boost::asio::io_context& io_;
  Notifier& notifier_;
  TrackerThread& tracker_;
  TrackerLink& link_;
  std::string config_file_;
  DaemonConfig& daemon_;
  ApiConfig& api_;
  Hooks hooks_;
  boost::asio::signal_set& signals_;
  boost::asio::steady_timer watchdog_timer_;
  std::atomic<std::uint64_t> io_beat_{0};
  std::thread watchdog_thread_;
  std::mutex watchdog_mutex_;
  std::condition_variable watchdog_cv_;
  bool watchdog_stop_ = false;
  bool stopping_ = false;
  bool finished_ = false;
  int exit_code_ = 0;
};

}  // namespace contourd::daemon
