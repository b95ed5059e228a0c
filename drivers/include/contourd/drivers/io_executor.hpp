#pragma once
/// @file
/// One I/O thread running an Asio io_context, the executor a driver does its bus or link I/O
/// on. The lifecycle thread hands work to it with run() (post and wait for it) and ends it with
/// stop(), which runs a last handler on the thread (cancel timers, close channels) first.

#include <atomic>
#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/io_context.hpp>
#include <functional>
#include <optional>
#include <thread>

namespace contourd::drivers {

class IoExecutor {
 public:
  IoExecutor() = default;
  ~IoExecutor() { stop(); }
  IoExecutor(const IoExecutor&) = delete;
  IoExecutor& operator=(const IoExecutor&) = delete;

  [[nodiscard]] boost::asio::io_context& context() noexcept { return io_; }

  /// Starts the thread (no-op if it runs). `on_thread` runs on it first (scheduling, names);
  /// start() returns after it has. Thread: lifecycle.
  void start(const std::function<void()>& on_thread = {});
  /// Runs `last` on the I/O thread after the handlers queued before it, lets the io_context run
  /// out of work and joins the thread. No-op if not started. Thread: lifecycle (never the I/O
  /// thread itself).
  void stop(std::function<void()> last = {});
  /// Queues `fn` for the I/O thread without waiting.
  void post(std::function<void()> fn);
  /// Runs `fn` on the I/O thread and waits for it; runs it here when called on the I/O thread
  /// or while the thread is not running (nothing else touches the I/O state then).
  void run(const std::function<void()>& fn);

  /// True from start() until the last handler of stop() has run.
  [[nodiscard]] bool active() const noexcept { return active_.load(); }
  [[nodiscard]] bool on_io_thread() const noexcept {
    return std::this_thread::get_id() == thread_id_.load();
  }

 private:
  boost::asio::io_context io_;
  std::optional<boost::asio::executor_work_guard<boost::asio::io_context::executor_type>> work_;
  std::thread thread_;
  std::atomic<std::thread::id> thread_id_{};
  std::atomic<bool> active_{false};
};

}  // namespace contourd::drivers
