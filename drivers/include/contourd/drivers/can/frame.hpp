#pragma once
/// @file
/// A classic CAN frame as the codecs and channels exchange it, and its conversion to and from
/// Linux's `struct can_frame` (16 bytes, linux/can.h). The identifier keeps Linux's layout: the
/// 11- or 29-bit identifier plus the EFF (29-bit), RTR and ERR flags in the top bits.

#include <linux/can.h>

#include <array>
#include <cstddef>
#include <cstdint>
#include <initializer_list>
#include <span>

namespace contourd::drivers::can {

inline constexpr std::uint32_t kEffFlag = 0x80000000U;  ///< CAN_EFF_FLAG: 29-bit identifier
inline constexpr std::uint32_t kRtrFlag = 0x40000000U;  ///< CAN_RTR_FLAG: remote request
inline constexpr std::uint32_t kErrFlag = 0x20000000U;  ///< CAN_ERR_FLAG: error frame
inline constexpr std::uint32_t kSffMask = 0x000007FFU;
inline constexpr std::uint32_t kEffMask = 0x1FFFFFFFU;
inline constexpr std::size_t kMaxDataBytes = 8;

struct Frame {
  std::uint32_t id = 0;                            ///< identifier and flags, as can_frame::can_id
  std::uint8_t len = 0;                            ///< data length 0..8
  std::array<std::uint8_t, kMaxDataBytes> data{};  ///< bytes past len are zero

  /// The data bytes actually carried.
  [[nodiscard]] constexpr std::span<const std::uint8_t> payload() const noexcept {
    return {data.data(), len <= kMaxDataBytes ? len : kMaxDataBytes};
  }
  [[nodiscard]] constexpr bool is_extended() const noexcept { return (id & kEffFlag) != 0; }
  [[nodiscard]] constexpr bool is_remote() const noexcept { return (id & kRtrFlag) != 0; }
  [[nodiscard]] constexpr bool is_error() const noexcept { return (id & kErrFlag) != 0; }
  /// The identifier without flags (11 or 29 bits).
  [[nodiscard]] constexpr std::uint32_t arbitration_id() const noexcept {
    return is_extended() ? (id & kEffMask) : (id & kSffMask);
  }
  friend constexpr bool operator==(const Frame&, const Frame&) = default;
};

/// A standard (11-bit) data frame with the given bytes (at most 8; extra bytes are ignored).
constexpr Frame make_frame(std::uint32_t id, std::initializer_list<std::uint8_t> bytes) noexcept {
  Frame f;
  f.id = id;
  std::size_t i = 0;
  for (auto b : bytes) {
    if (i >= kMaxDataBytes) break;
    f.data[i++] = b;
  }
  f.len = static_cast<std::uint8_t>(i);
  return f;
}

/// Frame -> struct can_frame (len clamped to 8, padding zeroed).
::can_frame to_can_frame(const Frame& f) noexcept;
/// struct can_frame -> Frame (len clamped to 8; bytes past len zeroed).
Frame from_can_frame(const ::can_frame& cf) noexcept;

}  // namespace contourd::drivers::can
