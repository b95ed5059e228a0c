#pragma once
/// @file
/// Robotiq FT 300 specifics: Modbus registers, the stream start/stop commands and the 16-byte
/// stream frame parser with resynchronisation. Pure code; nothing allocates, blocks or throws.
///
/// Stream frame (100 Hz after the start command), docs/protocols.md §3.3:
///   20 4E | Fx | Fy | Fz | Mx | My | Mz | CRC_L CRC_H
/// each value int16 little-endian (force x100 = N, moment x1000 = N·m), the CRC being
/// CRC-16/MODBUS over the first 14 bytes. Modbus register values are big-endian instead.

#include <array>
#include <cstddef>
#include <cstdint>
#include <span>

#include "contourd/drivers/bytes.hpp"

namespace contourd::drivers::ft300 {

inline constexpr std::uint8_t kSlaveId = 9;
inline constexpr std::uint32_t kBaudRate = 19200;  ///< 8N1, no flow control

// Holding registers (FC03), int16 big-endian.
inline constexpr std::uint16_t kRegForceX = 180;         ///< 180..182 Fx Fy Fz, /100 = N
inline constexpr std::uint16_t kRegMomentX = 183;        ///< 183..185 Mx My Mz, /1000 = N·m
inline constexpr std::uint16_t kRegAccelX = 190;         ///< 190..192, /1000 = g
inline constexpr std::uint16_t kRegStreamControl = 410;  ///< write kStreamStartValue to start
inline constexpr std::uint16_t kRegFirmware = 500;       ///< ASCII "FTS" + 3 version bytes
inline constexpr std::uint16_t kRegSerialNumber = 510;   ///< 510..513
inline constexpr std::uint16_t kRegProductionYear = 514;
inline constexpr std::uint16_t kStreamStartValue = 0x0200;

inline constexpr double kForceCountsPerNewton = 100.0;
inline constexpr double kMomentCountsPerNewtonMetre = 1000.0;

inline constexpr std::size_t kFrameBytes = 16;
inline constexpr std::uint8_t kFrameHeader0 = 0x20;
inline constexpr std::uint8_t kFrameHeader1 = 0x4E;
/// The stop command: a burst of 0xFF bytes (the vendor driver sends 50 and repeats it until the
/// line has been quiet for about 80 ms).
inline constexpr std::size_t kStopBurstBytes = 50;

/// Fills `out` with the start command: FC16 writing 0x0200 into register 410 (11 bytes).
std::size_t build_stream_start(std::span<std::uint8_t> out) noexcept;
/// Fills `out` (up to kStopBurstBytes) with 0xFF; returns the count written.
std::size_t build_stream_stop(std::span<std::uint8_t> out) noexcept;

/// One stream sample as raw counts, in the order Fx Fy Fz Mx My Mz.
struct StreamFrame {
  std::array<std::int16_t, 6> counts{};
};

/// A reading in SI units.
struct Wrench {
  double fx_n = 0, fy_n = 0, fz_n = 0;
  double mx_nm = 0, my_nm = 0, mz_nm = 0;
};
/// Counts (stream or registers 180..185) to N and N·m.
Wrench to_wrench(const std::array<std::int16_t, 6>& counts) noexcept;

/// Server side (emulators): encodes one stream frame (16 bytes, CRC included).
std::size_t build_stream_frame(const StreamFrame& frame, std::span<std::uint8_t> out) noexcept;

/// Incremental stream parser: searches 20 4E, needs 16 bytes, checks the CRC; a mismatch drops
/// one byte and searches again, so it resynchronises after garbage or a lost byte. Every byte
/// not part of a returned frame counts as dropped. Fixed internal storage, no allocation.
/// Use: `while (!in.empty()) { in = in.subspan(p.feed(in)); while (p.next(f)) use(f); }`.
/// RT-safe: yes. Thread: one owner.
class StreamParser {
 public:
  std::size_t feed(std::span<const std::uint8_t> bytes) noexcept;
  [[nodiscard]] bool next(StreamFrame& out) noexcept;
  void clear() noexcept;

  [[nodiscard]] std::uint64_t dropped_bytes() const noexcept { return dropped_bytes_; }
  [[nodiscard]] std::uint64_t crc_errors() const noexcept { return crc_errors_; }
  [[nodiscard]] std::uint64_t frames() const noexcept { return frames_; }

 private:
  bytes::StreamBuffer<512> buf_;
  std::uint64_t dropped_bytes_ = 0;
  std::uint64_t crc_errors_ = 0;
  std::uint64_t frames_ = 0;
};

}  // namespace contourd::drivers::ft300
