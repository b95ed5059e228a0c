#pragma once
/// @file
/// Little- and big-endian load/store helpers on byte spans, shared by the protocol codecs.
/// All are constexpr and noexcept; the caller guarantees the span holds enough bytes.
/// Also the fixed-size reassembly buffer the stream parsers keep their unread bytes in.

#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>

namespace contourd::drivers::bytes {

/// Unsigned 16-bit value, little-endian, at p[0..1].
constexpr std::uint16_t get_u16_le(std::span<const std::uint8_t> p) noexcept {
  return static_cast<std::uint16_t>(p[0] | (p[1] << 8));
}
/// Signed 16-bit value (two's complement), little-endian, at p[0..1].
constexpr std::int16_t get_i16_le(std::span<const std::uint8_t> p) noexcept {
  return static_cast<std::int16_t>(get_u16_le(p));
}
/// Unsigned 32-bit value, little-endian, at p[0..3].
constexpr std::uint32_t get_u32_le(std::span<const std::uint8_t> p) noexcept {
  return static_cast<std::uint32_t>(p[0]) | (static_cast<std::uint32_t>(p[1]) << 8) |
         (static_cast<std::uint32_t>(p[2]) << 16) | (static_cast<std::uint32_t>(p[3]) << 24);
}
/// Signed 32-bit value (two's complement), little-endian, at p[0..3].
constexpr std::int32_t get_i32_le(std::span<const std::uint8_t> p) noexcept {
  return static_cast<std::int32_t>(get_u32_le(p));
}
/// Unsigned 16-bit value, big-endian, at p[0..1].
constexpr std::uint16_t get_u16_be(std::span<const std::uint8_t> p) noexcept {
  return static_cast<std::uint16_t>((p[0] << 8) | p[1]);
}
/// Signed 16-bit value, big-endian, at p[0..1].
constexpr std::int16_t get_i16_be(std::span<const std::uint8_t> p) noexcept {
  return static_cast<std::int16_t>(get_u16_be(p));
}

constexpr void put_u16_le(std::span<std::uint8_t> p, std::uint16_t v) noexcept {
  p[0] = static_cast<std::uint8_t>(v & 0xFF);
  p[1] = static_cast<std::uint8_t>(v >> 8);
}
constexpr void put_u32_le(std::span<std::uint8_t> p, std::uint32_t v) noexcept {
  p[0] = static_cast<std::uint8_t>(v & 0xFF);
  p[1] = static_cast<std::uint8_t>((v >> 8) & 0xFF);
  p[2] = static_cast<std::uint8_t>((v >> 16) & 0xFF);
  p[3] = static_cast<std::uint8_t>(v >> 24);
}
constexpr void put_u16_be(std::span<std::uint8_t> p, std::uint16_t v) noexcept {
  p[0] = static_cast<std::uint8_t>(v >> 8);
  p[1] = static_cast<std::uint8_t>(v & 0xFF);
}

/// Bytes received but not yet parsed, in a fixed array of N: feed() appends what fits (moving
/// the unread bytes to the front first), the parser reads unread() and consume()s what it used.
/// RT-safe: yes (noexcept, no allocation). Thread: one owner.
template <std::size_t N>
class StreamBuffer {
 public:
  /// Copies as many bytes as fit; returns how many were taken.
  std::size_t feed(std::span<const std::uint8_t> in) noexcept {
    if (begin_ > 0) {
      std::memmove(buf_.data(), buf_.data() + begin_, end_ - begin_);
      end_ -= begin_;
      begin_ = 0;
    }
    const std::size_t n = std::min(in.size(), N - end_);
    if (n > 0) std::memcpy(buf_.data() + end_, in.data(), n);
    end_ += n;
    return n;
  }
  [[nodiscard]] std::span<const std::uint8_t> unread() const noexcept {
    return {buf_.data() + begin_, end_ - begin_};
  }
  [[nodiscard]] std::size_t size() const noexcept { return end_ - begin_; }
  /// Marks the first n unread bytes as used (n <= size()).
  void consume(std::size_t n) noexcept { begin_ += n; }
  /// Forgets every unread byte; returns how many there were.
  std::size_t clear() noexcept {
    const std::size_t n = end_ - begin_;
    begin_ = end_ = 0;
    return n;
  }
  static constexpr std::size_t capacity() noexcept { return N; }

 private:
  std::array<std::uint8_t, N> buf_{};
  std::size_t begin_ = 0;
  std::size_t end_ = 0;
};

}  // namespace contourd::drivers::bytes
