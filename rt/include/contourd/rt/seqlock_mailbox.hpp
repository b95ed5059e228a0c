#pragma once
/// @file
/// Latest-value mailbox for many readers (a seqlock over atomic words): one writer publishes,
/// any number of readers take consistent copies without blocking the writer. For exactly one
/// reader that must never retry, see TripleBuffer.

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <type_traits>

namespace contourd::rt {

/// Thread: one writer thread; readers on any thread.
/// RT-safe: publish() is noexcept, wait-free and never allocates. read() may retry while the
/// writer is mid-update.
template <typename T>
class SeqlockMailbox {
  static_assert(std::is_trivially_copyable_v<T>, "SeqlockMailbox holds trivially copyable values");
  static constexpr std::size_t kWords = (sizeof(T) + 7) / 8;

 public:
  SeqlockMailbox() noexcept {
    T empty{};
    publish(empty);
  }

  void publish(const T& value) noexcept {
    std::uint64_t words[kWords] = {};
    std::memcpy(words, &value, sizeof(T));
    // Release stores keep the odd sequence number ahead of every data word; a reader that sees
    // any new word therefore sees the sequence change. No fences (ThreadSanitizer models these).
    const std::uint64_t s = seq_.load(std::memory_order_relaxed);
    seq_.store(s + 1, std::memory_order_relaxed);
    for (std::size_t i = 0; i < kWords; ++i) data_[i].store(words[i], std::memory_order_release);
    seq_.store(s + 2, std::memory_order_release);
  }

  /// A consistent copy of the last published value.
  [[nodiscard]] T read() const noexcept {
    std::uint64_t words[kWords];
    for (;;) {
      const std::uint64_t s1 = seq_.load(std::memory_order_acquire);
      if (s1 & 1U) continue;
      for (std::size_t i = 0; i < kWords; ++i) words[i] = data_[i].load(std::memory_order_acquire);
      if (seq_.load(std::memory_order_relaxed) == s1) break;
    }
    T out;
    std::memcpy(&out, words, sizeof(T));
    return out;
  }

 private:
  std::atomic<std::uint64_t> seq_{0};
  std::atomic<std::uint64_t> data_[kWords];
};

}  // namespace contourd::rt
