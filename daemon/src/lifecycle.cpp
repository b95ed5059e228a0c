// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include "contourd/daemon/lifecycle.hpp"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <boost/asio/co_spawn.hpp>
#include <boost/asio/detached.hpp>
#include <boost/asio/redirect_error.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <chrono>
#include <exception>

#include "contourd/daemon/logging.hpp"

namespace contourd::daemon {

namespace asio = boost::asio;
using asio::use_awaitable;
using namespace std::chrono_literals;

Lifecycle::Lifecycle(asio::io_context& io, asio::signal_set& signals, Notifier& notifier,
                     TrackerThread& tracker, TrackerLink& link, std::string config_file,
                     DaemonConfig& daemon, ApiConfig& api, Hooks hooks)
    : io_(io),
      notifier_(notifier),
      tracker_(tracker),
      link_(link),
      config_file_(std::move(config_file)),
      daemon_(daemon),
      api_(api),
      hooks_(std::move(hooks)),
      signals_(signals),
      watchdog_timer_(io) {}

Lifecycle::~Lifecycle() { stop_watchdog(); }

void Lifecycle::start() {
  if (notifier_.watchdog_interval().count() > 0) {
    asio::co_spawn(io_, io_heartbeat(), asio::detached);
    watchdog_thread_ = std::thread([this] { watchdog_run(); });
  }
  asio::co_spawn(io_, signal_loop(), asio::detached);
}

asio::awaitable<void> Lifecycle::io_heartbeat() {
  // The I/O thread's heartbeat is a timer that gets its turn: a flood that keeps the thread
  // from its timers for a quarter of the watchdog interval stops the pings.
  const auto interval = notifier_.watchdog_interval();
  while (!finished_) {
    io_beat_.fetch_add(1, std::memory_order_release);
    watchdog_timer_.expires_after(interval / 8);
    boost::system::error_code ec;
    co_await watchdog_timer_.async_wait(asio::redirect_error(use_awaitable, ec));
  }
}

void Lifecycle::stop_watchdog() {
  {
    std::lock_guard lock(watchdog_mutex_);
    watchdog_stop_ = true;
  }
  watchdog_cv_.notify_all();
  if (watchdog_thread_.joinable()) watchdog_thread_.join();
}

void Lifecycle::watchdog_run() {
  const auto interval = notifier_.watchdog_interval();
  spdlog::info(
      "systemd watchdog: {} ms; pinging every {} ms while the I/O and tracker threads both run",
      interval.count() / 1000, interval.count() / 4000);
  std::uint64_t last_tracker = tracker_.heartbeat();
  std::uint64_t last_io = io_beat_.load(std::memory_order_acquire);
  bool tracker_stalled = false, io_stalled = false;
  std::unique_lock lock(watchdog_mutex_);
  while (!watchdog_cv_.wait_for(lock, interval / 4, [this] { return watchdog_stop_; })) {
    const std::uint64_t hb = tracker_.heartbeat();
    const std::uint64_t io = io_beat_.load(std::memory_order_acquire);
    const bool tracker_ok = hb != last_tracker;
    const bool io_ok = io != last_io;
    if (tracker_ok && io_ok) {
      notifier_.watchdog();
      if (tracker_stalled) spdlog::warn("tracker thread running again: watchdog pings resumed");
      if (io_stalled) spdlog::warn("I/O thread running again: watchdog pings resumed");
      tracker_stalled = io_stalled = false;
    }
    if (!tracker_ok && !tracker_stalled) {
      tracker_stalled = true;
      spdlog::error("tracker thread stalled (no cycle for {} ms): withholding watchdog pings",
                    interval.count() / 4000);
    }
    if (!io_ok && !io_stalled) {
      io_stalled = true;
      spdlog::error(
          "I/O thread stalled (its heartbeat missed for {} ms): withholding watchdog pings",
          interval.count() / 4000);
    }
    last_tracker = hb;
    last_io = io;
  }
}

void Lifecycle::reload() {
  if (config_file_.empty()) {
    spdlog::info("SIGHUP: no config file to reload");
    return;
  }
  try {
    const Config fresh = load_config_file(config_file_);
    if (fresh.daemon.log_level != daemon_.log_level) {
      set_log_level(fresh.daemon.log_level);
      daemon_.log_level = fresh.daemon.log_level;
    }
    api_.max_subscribe_rate_hz = fresh.api.max_subscribe_rate_hz;
    spdlog::info(
        "SIGHUP: reloaded {}: log level {}, api.max_subscribe_rate_hz {}; other settings "
        "take effect at the next start",
        config_file_, daemon_.log_level, api_.max_subscribe_rate_hz);
  } catch (const std::exception& e) {
    spdlog::error("SIGHUP: keeping the running configuration: {}", e.what());
  }
}

asio::awaitable<void> Lifecycle::signal_loop() {
  for (;;) {
    boost::system::error_code ec;
    const int sig = co_await signals_.async_wait(asio::redirect_error(use_awaitable, ec));
    if (ec) co_return;
    if (sig == SIGHUP) {
      reload();
      continue;
    }
    co_await shutdown(sig == SIGTERM ? "SIGTERM" : "SIGINT");
    co_return;
  }
}

asio::awaitable<void> Lifecycle::shutdown(const char* why) {
  if (stopping_) co_return;
  stopping_ = true;
  spdlog::info("{}: stopping", why);
  notifier_.stopping(fmt::format("stopping ({})", why));
  if (hooks_.stop_accepting) hooks_.stop_accepting();
  const auto st = tracker_.status();
  if (st.activity == Activity::kTracing || st.activity == Activity::kReplaying ||
      st.activity == Activity::kHoming || st.activity == Activity::kLocating) {
    spdlog::info("stopping the running {} safely (retreat)",
                 st.activity == Activity::kTracing ? "trace" : "motion");
    (void)co_await link_.call(command::Shutdown{});
    const auto deadline = std::chrono::steady_clock::now() +
                          std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                              std::chrono::duration<double>(daemon_.shutdown_timeout_s));
    asio::steady_timer t(io_);
    for (;;) {
      const auto s = tracker_.status();
      if (s.activity == Activity::kIdle || s.activity == Activity::kFault) {
        spdlog::info("safe stop done ({})", tracker::to_string(s.phase));
        break;
      }
      if (std::chrono::steady_clock::now() > deadline) {
        spdlog::error("safe stop did not finish in {} s (phase {}); stopping anyway",
                      daemon_.shutdown_timeout_s, tracker::to_string(s.phase));
        exit_code_ = 1;
        break;
      }
      t.expires_after(5ms);
      co_await t.async_wait(use_awaitable);
    }
  }
  finished_ = true;
  stop_watchdog();
  if (hooks_.finish) hooks_.finish();
  signals_.cancel();
  watchdog_timer_.cancel();
}

}  // namespace contourd::daemon
