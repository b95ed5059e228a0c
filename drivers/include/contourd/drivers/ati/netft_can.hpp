#pragma once
/// @file
/// ATI Net F/T (9105-NETB) "CAN Bus Operation" protocol, short format (docs/protocols.md §4.A; ATI
/// manual 9620-05-NET FT-11 §15, Tables 15.2 and 15.3):
///   request short: ID = base, DLC 1, data 0x02 -> two replies
///     base + 5, DLC 8: int16 Fx, Tx, Fy, Ty
///     base + 6, DLC 8: int16 Fz, Tz, status, sample number
///   bias:          ID = base, DLC 1, data 0x04 (zeroes the readings at the current load)
/// Values are little-endian two's complement (the manual's example: bytes 56 02 = 0x0256).
/// Counts become N and N·m by dividing by the calibration's counts-per-force (cpf) and
/// counts-per-torque (cpt).
///
/// UNVERIFIED (no public source found; do not rely on them): whether the short format is
/// scaled further than cpf/cpt; the meaning of the individual status bits (we report the raw
/// word and "nonzero"); the clear-threshold-latch data byte; the request-long opcode and its
/// reply identifiers (not implemented). A new request aborts a transfer in progress.

#include <array>
#include <cstdint>
#include <optional>

#include "contourd/drivers/can/frame.hpp"

namespace contourd::drivers::ati {

using can::Frame;

inline constexpr std::uint8_t kRequestShort = 0x02;
inline constexpr std::uint8_t kBias = 0x04;
inline constexpr std::uint32_t kReply1Offset = 5;
inline constexpr std::uint32_t kReply2Offset = 6;
/// Largest base ID whose replies (base + 6) still fit an 11-bit identifier.
inline constexpr std::uint32_t kMaxBaseId = 0x7FF - kReply2Offset;

Frame request_short_frame(std::uint32_t base_id) noexcept;
Frame bias_frame(std::uint32_t base_id) noexcept;

/// One short-format sample as counts, in the order Fx Fy Fz Tx Ty Tz.
struct ShortSample {
  std::array<std::int16_t, 6> counts{};
  std::uint16_t status = 0;
  std::uint16_t sample_number = 0;
  [[nodiscard]] bool status_ok() const noexcept { return status == 0; }
};

/// Emulator side: the two reply frames for `s`.
Frame reply1_frame(std::uint32_t base_id, const ShortSample& s) noexcept;
Frame reply2_frame(std::uint32_t base_id, const ShortSample& s) noexcept;

struct ForceTorque {
  double fx_n = 0, fy_n = 0, fz_n = 0;
  double tx_nm = 0, ty_nm = 0, tz_nm = 0;
};
/// Counts to SI with the calibration's counts per force unit and per torque unit (both must
/// be per newton and per newton-metre: convert the calibration's units first).
ForceTorque to_force_torque(const ShortSample& s, double counts_per_n,
                            double counts_per_nm) noexcept;

/// Samples skipped between two consecutive sample numbers (16-bit wrap-around): 0 when `cur`
/// directly follows `prev`.
constexpr std::uint16_t samples_skipped(std::uint16_t prev, std::uint16_t cur) noexcept {
  return static_cast<std::uint16_t>(cur - prev - 1);
}

/// Pairs the two reply frames into samples. Frames on other IDs are ignored. A second reply 1
/// before its reply 2 replaces the first (counted as an incomplete sample); a reply 2 without
/// a reply 1 is dropped (counted). RT-safe: yes. Thread: one owner.
class ShortReplyAssembler {
 public:
  explicit ShortReplyAssembler(std::uint32_t base_id) noexcept : base_id_(base_id) {}
  /// Returns a sample when `f` completes one.
  [[nodiscard]] std::optional<ShortSample> on_frame(const Frame& f) noexcept;
  /// Forgets a half-received sample (e.g. after sending a new request).
  void reset() noexcept { have_reply1_ = false; }
  [[nodiscard]] std::uint64_t incomplete() const noexcept { return incomplete_; }
  [[nodiscard]] std::uint32_t base_id() const noexcept { return base_id_; }

 private:
  std::uint32_t base_id_;
  bool have_reply1_ = false;
  ShortSample pending_{};
  std::uint64_t incomplete_ = 0;
};

}  // namespace contourd::drivers::ati
