#pragma once
/// @file
/// Latest-value mailbox for one producer and one consumer (a triple buffer): wait-free on both
/// sides, no allocation, no lock. For many readers, see SeqlockMailbox.

#include <array>
#include <atomic>
#include <cstdint>
#include <type_traits>

namespace contourd::rt {

/// The producer always writes into a private slot and publishes it by swapping it with the
/// shared middle slot; the consumer takes the middle slot only when a new value was published.
/// Neither side waits, and a value published before an unread one is overwritten (latest wins).
/// RT-safe: yes (both sides). Thread: exactly one producer, exactly one consumer.
template <typename T>
class TripleBuffer {
  static_assert(std::is_trivially_copyable_v<T>, "TripleBuffer holds trivially copyable values");

 public:
  /// Producer: publishes a copy of `value`.
  void publish(const T& value) noexcept {
    slots_[back_] = value;
    const std::uint8_t old =
        middle_.exchange(static_cast<std::uint8_t>(back_ | kFresh), std::memory_order_acq_rel);
    back_ = old & kIndexMask;
  }
  /// Consumer: if a value was published since the last take, copies it to `out` and returns
  /// true; otherwise leaves `out` alone and returns false.
  bool take(T& out) noexcept {
    if ((middle_.load(std::memory_order_relaxed) & kFresh) == 0) return false;
    const std::uint8_t old = middle_.exchange(front_, std::memory_order_acq_rel);
    front_ = old & kIndexMask;
    out = slots_[front_];
    return true;
  }

 private:
  static constexpr std::uint8_t kFresh = 0x4;
  static constexpr std::uint8_t kIndexMask = 0x3;
  std::array<T, 3> slots_{};
  std::uint8_t back_ = 0;                // producer's slot
  std::atomic<std::uint8_t> middle_{1};  // shared slot index | kFresh
  std::uint8_t front_ = 2;               // consumer's slot
};

}  // namespace contourd::rt
