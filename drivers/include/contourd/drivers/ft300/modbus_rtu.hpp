#pragma once
/// @file
/// Modbus RTU codec (the subset a Robotiq FT 300 uses): CRC-16/MODBUS, FC03 Read Holding
/// Registers and FC16 Write Multiple Registers requests and replies, exception replies
/// (function | 0x80). Pure functions on byte spans; nothing allocates, blocks or throws.
/// Register values are big-endian on the wire; the CRC is sent low byte first.
///
/// Why not libmodbus (Debian's libmodbus-dev): libmodbus owns the file descriptor
/// (modbus_new_rtu() + modbus_connect() open and configure the tty themselves) and every call
/// (modbus_read_registers(), modbus_write_registers()) writes the request and then blocks in
/// select() until the reply or its timeout. It has no public call that only encodes a request
/// or only decodes a reply from a buffer, and no public CRC. That cannot sit under an Asio
/// serial_port whose reads are asynchronous on our single I/O thread, and it cannot share the
/// port with the FT 300's raw stream mode, whose 16-byte frames are not Modbus at all (libmodbus
/// would read them as garbage replies). Our needs are two function codes and a CRC, so the codec
/// below is written here and tested against the vendor's frames (docs/protocols.md §3).
///
/// Sources: docs/protocols.md §3 (Robotiq FT 300 manual and the vendor's driver
/// rq_sensor_com.cpp); exception codes from the Modbus Application Protocol v1.1b3 §7.

#include <cstddef>
#include <cstdint>
#include <span>

namespace contourd::drivers::modbus {

inline constexpr std::uint8_t kReadHoldingRegisters = 0x03;
inline constexpr std::uint8_t kWriteMultipleRegisters = 0x10;
inline constexpr std::uint8_t kExceptionFlag = 0x80;
/// FC03 may read at most 125 registers, FC16 write at most 123 (Modbus spec).
inline constexpr std::uint16_t kMaxReadRegisters = 125;
inline constexpr std::uint16_t kMaxWriteRegisters = 123;
/// Largest RTU frame (address + PDU 253 + CRC 2).
inline constexpr std::size_t kMaxFrameBytes = 256;

/// CRC-16/MODBUS: reflected polynomial 0xA001, initial 0xFFFF, no final XOR.
std::uint16_t crc16(std::span<const std::uint8_t> bytes) noexcept;

/// FC03 request (8 bytes). Returns the size, or 0 if `out` is too small or count is 0 or > 125.
std::size_t build_read_request(std::uint8_t slave, std::uint16_t address, std::uint16_t count,
                               std::span<std::uint8_t> out) noexcept;
/// FC16 request (9 + 2n bytes). Returns the size, or 0 if `out` is too small or the count is
/// 0 or > 123.
std::size_t build_write_request(std::uint8_t slave, std::uint16_t address,
                                std::span<const std::uint16_t> values,
                                std::span<std::uint8_t> out) noexcept;

/// Server side (emulators): FC03 reply with `values` (5 + 2n bytes).
std::size_t build_read_reply(std::uint8_t slave, std::span<const std::uint16_t> values,
                             std::span<std::uint8_t> out) noexcept;
/// Server side: FC16 echo (8 bytes).
std::size_t build_write_echo(std::uint8_t slave, std::uint16_t address, std::uint16_t count,
                             std::span<std::uint8_t> out) noexcept;
/// Server side: exception reply (5 bytes) to `function` with `code`.
std::size_t build_exception(std::uint8_t slave, std::uint8_t function, std::uint8_t code,
                            std::span<std::uint8_t> out) noexcept;

/// How many bytes the reply that starts with `prefix` has in all: 0 if that cannot be told yet
/// (fewer than 3 bytes), the full size once it can (exception 5, FC03 5 + byte count,
/// FC16 8). Returns 0 with `*unknown = true` for a function code this codec does not know.
std::size_t reply_size(std::span<const std::uint8_t> prefix, bool* unknown = nullptr) noexcept;
/// Same for requests (server side): FC03 8, FC16 9 + byte count (needs 7 bytes).
std::size_t request_size(std::span<const std::uint8_t> prefix, bool* unknown = nullptr) noexcept;

enum class ReplyStatus : std::uint8_t {
  kOk,
  kIncomplete,  ///< fewer bytes than the frame needs
  kBadCrc,
  kWrongSlave,
  kWrongFunction,  ///< neither the expected function nor its exception
  kBadLength,      ///< byte count, address or register count disagrees with the request
  kException,      ///< the slave answered with an exception; see exception_code
};
const char* to_string(ReplyStatus s) noexcept;

struct ReadReply {
  ReplyStatus status = ReplyStatus::kIncomplete;
  std::uint8_t exception_code = 0;
  std::size_t frame_bytes = 0;  ///< bytes the frame took (valid unless kIncomplete)
};

/// Decodes an FC03 reply to a request for `count` registers from `slave`; writes the register
/// values (host order) into `values` (which must hold `count`).
ReadReply decode_read_reply(std::span<const std::uint8_t> frame, std::uint8_t slave,
                            std::uint16_t count, std::span<std::uint16_t> values) noexcept;
/// Decodes the FC16 echo to a write of `count` registers at `address`.
ReadReply decode_write_echo(std::span<const std::uint8_t> frame, std::uint8_t slave,
                            std::uint16_t address, std::uint16_t count) noexcept;

/// A request as a server sees it. `values` points into the frame (big-endian pairs).
struct Request {
  std::uint8_t slave = 0;
  std::uint8_t function = 0;
  std::uint16_t address = 0;
  std::uint16_t count = 0;
  std::span<const std::uint8_t> values;  ///< FC16 only: 2 * count bytes, big-endian
};
/// Decodes an FC03 or FC16 request. kWrongFunction for other codes (answer with exception 1).
ReplyStatus decode_request(std::span<const std::uint8_t> frame, Request& out) noexcept;

/// Modbus exception codes and their meanings.
inline constexpr std::uint8_t kIllegalFunction = 0x01;
inline constexpr std::uint8_t kIllegalDataAddress = 0x02;
inline constexpr std::uint8_t kIllegalDataValue = 0x03;
inline constexpr std::uint8_t kServerDeviceFailure = 0x04;
/// "illegal data address", ...; "unknown exception code" otherwise.
const char* exception_meaning(std::uint8_t code) noexcept;

}  // namespace contourd::drivers::modbus
