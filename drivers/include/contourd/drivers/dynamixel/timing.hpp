#pragma once
/// @file
/// Wire-time arithmetic for Dynamixel Protocol 2.0 cycles, to tell which tracker rate a link
/// can carry. Sizes are before stuffing (stuffing adds a byte only after FF FF FD in the data).
/// Serial framing 8N1 = 10 bits per byte. Not included: the servo's Return Delay Time (default
/// 250 x 2 us = 500 us per reply; set it to 0 for cyclic use), its internal turnaround, and
/// USB adapter latency (FTDI's latency timer defaults to 16 ms and must be set to 1 ms).

#include <cstddef>
#include <cstdint>

namespace contourd::drivers::dynamixel::timing {

inline constexpr unsigned kBitsPerByte = 10;  // start + 8 data + stop

/// Header 4, ID 1, LEN 2, INST 1, CRC 2.
inline constexpr std::size_t kInstructionOverheadBytes = 10;
/// Header 4, ID 1, LEN 2, INST 1, ERR 1, CRC 2.
inline constexpr std::size_t kStatusOverheadBytes = 11;

constexpr std::size_t sync_write_bytes(std::size_t servos, std::size_t data_len) noexcept {
  return kInstructionOverheadBytes + 4 + servos * (1 + data_len);
}
constexpr std::size_t sync_read_request_bytes(std::size_t servos) noexcept {
  return kInstructionOverheadBytes + 4 + servos;
}
constexpr std::size_t status_bytes(std::size_t data_len) noexcept {
  return kStatusOverheadBytes + data_len;
}

/// Seconds to send `bytes` at `baud` bits per second.
constexpr double wire_time_s(std::size_t bytes, std::uint32_t baud) noexcept {
  return static_cast<double>(bytes * kBitsPerByte) / static_cast<double>(baud);
}

/// One cyclic exchange: Sync Write of `write_len` bytes per servo, then Sync Read of `read_len`
/// bytes per servo (one status packet each), each reply preceded by `return_delay_s`.
struct Cycle {
  std::size_t bytes = 0;
  double time_s = 0.0;
  [[nodiscard]] constexpr double max_rate_hz() const noexcept {
    return time_s > 0 ? 1.0 / time_s : 0.0;
  }
};
constexpr Cycle sync_cycle(std::size_t servos, std::size_t write_len, std::size_t read_len,
                           std::uint32_t baud, double return_delay_s = 0.0) noexcept {
  Cycle c;
  c.bytes = sync_write_bytes(servos, write_len) + sync_read_request_bytes(servos) +
            servos * status_bytes(read_len);
  c.time_s = wire_time_s(c.bytes, baud) + static_cast<double>(servos) * return_delay_s;
  return c;
}

}  // namespace contourd::drivers::dynamixel::timing
