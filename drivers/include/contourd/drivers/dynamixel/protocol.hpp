#pragma once
/// @file
/// Dynamixel Protocol 2.0 codec: CRC-16, byte stuffing, instruction and status packet builders,
/// an incremental packet parser that resynchronises after garbage, and the meanings of the status
/// ERR byte and the Hardware Error Status bits. Pure functions on byte spans; nothing here
/// allocates, blocks or throws.
///
/// Facts and their sources: docs/protocols.md §1 (ROBOTIS e-Manual "Protocol 2.0" and
/// DynamixelSDK protocol2_packet_handler.cpp).
///
/// Packet layout (all multi-byte fields little-endian):
///   instruction: FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM... | CRC_L CRC_H
///   status:      FF FF FD 00 | ID | LEN_L LEN_H | 0x55 | ERR | PARAM... | CRC_L CRC_H
/// LEN counts everything after itself (INST, ERR, params, CRC) as sent, i.e. after stuffing.

#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>

#include "contourd/drivers/bytes.hpp"

namespace contourd::drivers::dynamixel {

inline constexpr std::uint8_t kBroadcastId = 0xFE;
inline constexpr std::uint8_t kMaxId = 0xFC;
/// Largest LEN field the receiver accepts (DynamixelSDK RXPACKET_MAX_LEN).
inline constexpr std::size_t kMaxLength = 1024;
/// Header (4) + ID (1) + LEN (2).
inline constexpr std::size_t kPrefixBytes = 7;
/// Largest packet on the wire, stuffing included.
inline constexpr std::size_t kMaxPacketBytes = kPrefixBytes + kMaxLength;
/// Smallest status packet: header, ID, LEN, 0x55, ERR, CRC.
inline constexpr std::size_t kMinStatusBytes = 11;
/// Smallest instruction packet: header, ID, LEN, INST, CRC.
inline constexpr std::size_t kMinInstructionBytes = 10;

enum class Instruction : std::uint8_t {
  kPing = 0x01,
  kRead = 0x02,
  kWrite = 0x03,
  kRegWrite = 0x04,
  kAction = 0x05,
  kFactoryReset = 0x06,
  kReboot = 0x08,
  kClear = 0x10,
  kStatus = 0x55,
  kSyncRead = 0x82,
  kSyncWrite = 0x83,
  kBulkRead = 0x92,
  kBulkWrite = 0x93,
};

/// Name of an instruction code ("ping", "sync read", ...), "unknown" for others.
const char* to_string(Instruction inst) noexcept;

/// CRC-16 with polynomial 0x8005, not reflected, initial value `crc`, no final XOR
/// (CRC-16/BUYPASS). Chain calls by passing the previous result.
std::uint16_t crc16(std::span<const std::uint8_t> bytes, std::uint16_t crc = 0) noexcept;

/// Stuffing: after every FF FF FD in `in`, an extra FD is inserted. Returns the stuffed size, or
/// 0 if `out` is too small (an empty `in` also gives 0). `in` and `out` must not overlap.
std::size_t stuff(std::span<const std::uint8_t> in, std::span<std::uint8_t> out) noexcept;
/// Removes the FD that follows every FF FF FD in `in`. Returns the unstuffed size (never larger
/// than `in`), or 0 if `out` is too small. `out` may be the same memory as `in`.
std::size_t unstuff(std::span<const std::uint8_t> in, std::span<std::uint8_t> out) noexcept;

/// Builds an instruction packet (header, stuffing of INST + params, LEN, CRC) into `out`.
/// Returns the packet size, or 0 if `out` is too small or the packet would exceed kMaxLength.
std::size_t build_instruction(std::uint8_t id, Instruction inst,
                              std::span<const std::uint8_t> params,
                              std::span<std::uint8_t> out) noexcept;

/// Builds a status packet (the device's reply; used by emulators). Same return convention.
std::size_t build_status(std::uint8_t id, std::uint8_t error, std::span<const std::uint8_t> params,
                         std::span<std::uint8_t> out) noexcept;

std::size_t build_ping(std::uint8_t id, std::span<std::uint8_t> out) noexcept;
/// Read `length` bytes starting at control-table `address`.
std::size_t build_read(std::uint8_t id, std::uint16_t address, std::uint16_t length,
                       std::span<std::uint8_t> out) noexcept;
/// Write `data` starting at `address`.
std::size_t build_write(std::uint8_t id, std::uint16_t address, std::span<const std::uint8_t> data,
                        std::span<std::uint8_t> out) noexcept;
/// Like build_write, held by the device until Action.
std::size_t build_reg_write(std::uint8_t id, std::uint16_t address,
                            std::span<const std::uint8_t> data,
                            std::span<std::uint8_t> out) noexcept;
std::size_t build_action(std::uint8_t id, std::span<std::uint8_t> out) noexcept;
std::size_t build_reboot(std::uint8_t id, std::span<std::uint8_t> out) noexcept;
/// Sync Read (broadcast): each listed device replies in turn with `length` bytes at `address`.
std::size_t build_sync_read(std::uint16_t address, std::uint16_t length,
                            std::span<const std::uint8_t> ids,
                            std::span<std::uint8_t> out) noexcept;
/// Sync Write (broadcast, no reply): `data` holds ids.size() consecutive blocks of `length`
/// bytes, one per ID in order. Returns 0 if data.size() != ids.size() * length.
std::size_t build_sync_write(std::uint16_t address, std::uint16_t length,
                             std::span<const std::uint8_t> ids, std::span<const std::uint8_t> data,
                             std::span<std::uint8_t> out) noexcept;

struct BulkReadEntry {
  std::uint8_t id = 0;
  std::uint16_t address = 0;
  std::uint16_t length = 0;
};
/// Bulk Read (broadcast): each ID (at most once) replies with its own address and length.
std::size_t build_bulk_read(std::span<const BulkReadEntry> entries,
                            std::span<std::uint8_t> out) noexcept;

/// One parsed packet. `params` is unstuffed and points into the parser's storage: it stays valid
/// until the next call to StatusParser::feed() or next().
struct Packet {
  std::uint8_t id = 0;
  std::uint8_t instruction = 0;  ///< 0x55 for a status packet
  std::uint8_t error = 0;        ///< status packets only
  std::span<const std::uint8_t> params;
};

/// Incremental Protocol 2.0 receiver with DynamixelSDK's resynchronisation rule: find
/// FF FF FD followed by a byte other than FD; if reserved != 0, ID out of range, LEN > 1024 (or
/// too small) or the INST byte is wrong for the mode, drop one byte and search again. A packet
/// whose CRC fails is also dropped one byte at a time (a corrupted LEN cannot swallow the next
/// good packet). Every byte that is not part of a returned packet counts as dropped.
///
/// Storage is a fixed array inside the object; nothing allocates.
/// Use: `while (!in.empty()) { in = in.subspan(p.feed(in)); while (p.next(pkt)) use(pkt); }`.
/// After next() has returned false, feed() always accepts at least kMaxPacketBytes bytes.
/// RT-safe: yes (noexcept, no allocation). Thread: one owner.
class PacketParser {
 public:
  enum class Mode : std::uint8_t {
    kStatus,       ///< accept only status packets (INST 0x55, ID 0..0xFC): the master's side
    kInstruction,  ///< accept only instruction packets (ID 0..0xFC or 0xFE): an emulator's side
  };

  explicit PacketParser(Mode mode = Mode::kStatus) noexcept : mode_(mode) {}

  /// Copies as many bytes as fit into the buffer; returns how many were taken.
  std::size_t feed(std::span<const std::uint8_t> bytes) noexcept;
  /// Extracts the next complete, CRC-valid packet. Returns false when more bytes are needed.
  [[nodiscard]] bool next(Packet& out) noexcept;
  /// Forgets buffered bytes (e.g. after a timeout); counters are kept.
  void clear() noexcept;

  [[nodiscard]] std::uint64_t dropped_bytes() const noexcept { return dropped_bytes_; }
  [[nodiscard]] std::uint64_t crc_errors() const noexcept { return crc_errors_; }
  [[nodiscard]] std::uint64_t packets() const noexcept { return packets_; }
  [[nodiscard]] std::size_t buffered() const noexcept { return buf_.size(); }

 private:
  void drop(std::size_t n) noexcept;

  Mode mode_;
  bytes::StreamBuffer<2 * kMaxPacketBytes> buf_;
  std::array<std::uint8_t, kMaxPacketBytes> unstuffed_{};
  std::uint64_t dropped_bytes_ = 0;
  std::uint64_t crc_errors_ = 0;
  std::uint64_t packets_ = 0;
};

/// Status packets are what the master receives; the default parser mode.
using StatusParser = PacketParser;

// ---- Status ERR byte --------------------------------------------------------------------------

/// Bit 7 of ERR: the device has a hardware fault; read Hardware Error Status (address 70).
inline constexpr std::uint8_t kErrAlertBit = 0x80;

enum class ErrorNumber : std::uint8_t {
  kNone = 0x00,
  kResultFail = 0x01,   ///< failed to process the instruction
  kInstruction = 0x02,  ///< undefined instruction, or Action without Reg Write
  kCrc = 0x03,          ///< the device saw a CRC mismatch
  kDataRange = 0x04,    ///< data to write is out of range
  kDataLength = 0x05,   ///< data shorter than the entry's size
  kDataLimit = 0x06,    ///< data exceeds the limit
  kAccess = 0x07,       ///< read-only or undefined address, or EEPROM write with torque on
};

struct StatusError {
  bool alert = false;
  std::uint8_t number = 0;  ///< bits 6..0; see ErrorNumber
  [[nodiscard]] bool ok() const noexcept { return !alert && number == 0; }
};

constexpr StatusError decode_status_error(std::uint8_t err) noexcept {
  return StatusError{(err & kErrAlertBit) != 0, static_cast<std::uint8_t>(err & 0x7F)};
}
/// Meaning of an error number (bits 6..0): "data range error", ...; "unknown error number".
const char* error_number_meaning(std::uint8_t number) noexcept;
/// Whole ERR byte in words, e.g. "alert (hardware error); data limit error"; "ok" for 0.
std::string describe_status_error(std::uint8_t err);

// ---- Hardware Error Status (70) / Shutdown (63) bits -----------------------------------------

enum HardwareErrorBit : std::uint8_t {
  kHwInputVoltage = 0x01,
  kHwOverheating = 0x04,
  kHwMotorEncoder = 0x08,
  kHwElectricalShock = 0x10,
  kHwOverload = 0x20,
};
/// Meaning of one hardware-error bit number 0..7 ("overheating"); "unused bit" for 1, 6, 7.
const char* hardware_error_bit_meaning(unsigned bit) noexcept;
/// All set bits in words, comma separated ("input voltage, overload"); "none" for 0.
std::string describe_hardware_error(std::uint8_t status);

}  // namespace contourd::drivers::dynamixel
