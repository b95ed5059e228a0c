#pragma once
// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
/// @file
/// The store worker: a thread that runs the API's SQLite work, so that a slow query or a flood
/// of reads does not hold up the I/O thread (its timers, the other clients, the tracker's
/// events, the watchdog heartbeat). A coroutine on the I/O thread co_awaits run(f): f runs on
/// the worker, in the order asked, and the coroutine resumes on the I/O thread with its result.
/// The daemon runs two: the store's, and one for the calibration and registration fits, whose
/// seconds of CPU must hold up neither the I/O thread nor the other clients' store reads.

#include <boost/asio/awaitable.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/redirect_error.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/use_awaitable.hpp>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <exception>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <thread>
#include <type_traits>

namespace contourd::daemon {

class StoreWorker {
 public:
  explicit StoreWorker(boost::asio::io_context& io);
  ~StoreWorker();
  StoreWorker(const StoreWorker&) = delete;
  StoreWorker& operator=(const StoreWorker&) = delete;

  /// Runs what is queued, then ends the thread; run() after it runs f inline.
  void stop();

  /// f() on the worker thread; resumes on the I/O thread with what it returned, or rethrows
  /// what it threw. f may refer to the caller's frame: the caller waits for it.
  template <typename F>
  boost::asio::awaitable<std::invoke_result_t<F&>> run(F f) {
    using R = std::invoke_result_t<F&>;
    struct State {
      explicit State(boost::asio::io_context& io) : done(io) {}
      boost::asio::steady_timer done;
      std::conditional_t<std::is_void_v<R>, bool, std::optional<R>> value{};
      std::exception_ptr error;
    };
    auto st = std::make_shared<State>(io_);
    st->done.expires_at(boost::asio::steady_timer::time_point::max());
    auto job = [st, &f] {
      try {
        if constexpr (std::is_void_v<R>)
          f();
        else
          st->value.emplace(f());
      } catch (...) {
        st->error = std::current_exception();
      }
    };
    if (!enqueue([st, job, this]() mutable {
          job();
          boost::asio::post(io_, [st] { st->done.cancel(); });
        })) {
      job();  // stopped: nothing else runs on the worker any more
    } else {
      boost::system::error_code ec;
      co_await st->done.async_wait(boost::asio::redirect_error(boost::asio::use_awaitable, ec));
    }
    if (st->error) std::rethrow_exception(st->error);
    if constexpr (!std::is_void_v<R>) co_return std::move(*st->value);
  }

  /// Jobs run so far (tests).
  [[nodiscard]] std::uint64_t jobs_run() const;

 private:
  bool enqueue(std::function<void()> job);
  void loop();

  boost::asio::io_context& io_;
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<std::function<void()>> jobs_;
  std::uint64_t run_ = 0;
  bool stop_ = false;
  std::thread thread_;
};

}  // namespace contourd::daemon
