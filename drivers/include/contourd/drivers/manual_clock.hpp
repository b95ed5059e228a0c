#pragma once
/// @file
/// A Clock that moves only when told: tests step time exactly instead of sleeping on the wall
/// clock. Time is a steady_clock duration since the clock's epoch; now_s() is the same in
/// seconds for the Clock interface. RT-safe: yes (atomic). Thread: any.

#include <atomic>
#include <chrono>

#include "contourd/drivers/device.hpp"

namespace contourd::drivers {

class ManualClock final : public Clock {
 public:
  using Duration = std::chrono::steady_clock::duration;

  explicit ManualClock(Duration start = Duration::zero()) noexcept : now_(start.count()) {}

  [[nodiscard]] Duration now() const noexcept { return Duration(now_.load()); }
  [[nodiscard]] double now_s() const noexcept override {
    return std::chrono::duration<double>(now()).count();
  }
  /// Moves time forward by `step` (a negative step is ignored: the clock is monotonic).
  void advance(Duration step) noexcept {
    if (step > Duration::zero()) now_.fetch_add(step.count());
  }
  /// Sets the time, if it is not earlier than now.
  void set(Duration t) noexcept {
    auto cur = now_.load();
    while (t.count() > cur && !now_.compare_exchange_weak(cur, t.count())) {
    }
  }

 private:
  std::atomic<Duration::rep> now_;
};

}  // namespace contourd::drivers
