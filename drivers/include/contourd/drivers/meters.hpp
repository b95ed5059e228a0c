#pragma once
/// @file
/// The drivers' statistics pieces: a per-second event rate and a window of the latest round-trip
/// times (request to reply), both fed by a driver's I/O thread and read from any thread.

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <mutex>
#include <vector>

namespace contourd::drivers {

/// Events per second over windows of at least one second, on the caller's steady-clock times.
/// RT-safe: yes (tick() and rate_hz() are noexcept and allocate nothing). Thread: one thread
/// calls restart() and tick(); any thread reads rate_hz().
class RateMeter {
 public:
  using TimePoint = std::chrono::steady_clock::time_point;

  RateMeter() noexcept : start_(std::chrono::steady_clock::now()) {}
  /// Starts a new window at `now` (the last published rate stays).
  void restart(TimePoint now) noexcept {
    start_ = now;
    count_ = 0;
  }
  /// One event at `now`; once the window spans a second, publishes count / span and restarts.
  void tick(TimePoint now) noexcept {
    ++count_;
    const double span_s = std::chrono::duration<double>(now - start_).count();
    if (span_s >= 1.0) {
      rate_hz_.store(static_cast<double>(count_) / span_s, std::memory_order_relaxed);
      count_ = 0;
      start_ = now;
    }
  }
  [[nodiscard]] double rate_hz() const noexcept { return rate_hz_.load(std::memory_order_relaxed); }

 private:
  TimePoint start_;
  std::uint64_t count_ = 0;
  std::atomic<double> rate_hz_{0.0};
};

/// The latest `capacity` round-trip times in seconds (a ring once full). Storage is reserved up
/// front, so add() does not allocate. Thread: add() from the I/O thread, snapshot() from any.
class RoundTripWindow {
 public:
  explicit RoundTripWindow(std::size_t capacity) : capacity_(std::max<std::size_t>(capacity, 1)) {
    samples_s_.reserve(capacity_);
  }
  void add(double round_trip_s) {
    std::lock_guard lock(mutex_);
    if (samples_s_.size() < capacity_) {
      samples_s_.push_back(round_trip_s);
    } else {
      samples_s_[next_] = round_trip_s;
      next_ = (next_ + 1) % capacity_;
    }
  }
  /// A copy of the window, in no particular order.
  [[nodiscard]] std::vector<double> snapshot() const {
    std::lock_guard lock(mutex_);
    return samples_s_;
  }

 private:
  std::size_t capacity_;
  mutable std::mutex mutex_;
  std::vector<double> samples_s_;
  std::size_t next_ = 0;
};

}  // namespace contourd::drivers
