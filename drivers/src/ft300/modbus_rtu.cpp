#include "contourd/drivers/ft300/modbus_rtu.hpp"

#include "contourd/drivers/bytes.hpp"

namespace contourd::drivers::modbus {
namespace {

std::size_t finish(std::span<std::uint8_t> out, std::size_t n) noexcept {
  const std::uint16_t crc = crc16(out.first(n));
  bytes::put_u16_le(out.subspan(n, 2), crc);
  return n + 2;
}

bool crc_ok(std::span<const std::uint8_t> frame) noexcept {
  return frame.size() >= 4 &&
         crc16(frame.first(frame.size() - 2)) == bytes::get_u16_le(frame.last(2));
}

}  // namespace

std::uint16_t crc16(std::span<const std::uint8_t> bytes) noexcept {
  std::uint16_t crc = 0xFFFF;
  for (auto b : bytes) {
    crc ^= b;
    for (int i = 0; i < 8; ++i) {
      crc = (crc & 1) ? static_cast<std::uint16_t>((crc >> 1) ^ 0xA001)
                      : static_cast<std::uint16_t>(crc >> 1);
    }
  }
  return crc;
}

std::size_t build_read_request(std::uint8_t slave, std::uint16_t address, std::uint16_t count,
                               std::span<std::uint8_t> out) noexcept {
  if (out.size() < 8 || count == 0 || count > kMaxReadRegisters) return 0;
  out[0] = slave;
  out[1] = kReadHoldingRegisters;
  bytes::put_u16_be(out.subspan(2), address);
  bytes::put_u16_be(out.subspan(4), count);
  return finish(out, 6);
}

std::size_t build_write_request(std::uint8_t slave, std::uint16_t address,
                                std::span<const std::uint16_t> values,
                                std::span<std::uint8_t> out) noexcept {
  const std::size_t n = values.size();
  if (n == 0 || n > kMaxWriteRegisters || out.size() < 9 + 2 * n) return 0;
  out[0] = slave;
  out[1] = kWriteMultipleRegisters;
  bytes::put_u16_be(out.subspan(2), address);
  bytes::put_u16_be(out.subspan(4), static_cast<std::uint16_t>(n));
  out[6] = static_cast<std::uint8_t>(2 * n);
  for (std::size_t i = 0; i < n; ++i) bytes::put_u16_be(out.subspan(7 + 2 * i), values[i]);
  return finish(out, 7 + 2 * n);
}

std::size_t build_read_reply(std::uint8_t slave, std::span<const std::uint16_t> values,
                             std::span<std::uint8_t> out) noexcept {
  const std::size_t n = values.size();
  if (n > kMaxReadRegisters || out.size() < 5 + 2 * n) return 0;
  out[0] = slave;
  out[1] = kReadHoldingRegisters;
  out[2] = static_cast<std::uint8_t>(2 * n);
  for (std::size_t i = 0; i < n; ++i) bytes::put_u16_be(out.subspan(3 + 2 * i), values[i]);
  return finish(out, 3 + 2 * n);
}

std::size_t build_write_echo(std::uint8_t slave, std::uint16_t address, std::uint16_t count,
                             std::span<std::uint8_t> out) noexcept {
  if (out.size() < 8) return 0;
  out[0] = slave;
  out[1] = kWriteMultipleRegisters;
  bytes::put_u16_be(out.subspan(2), address);
  bytes::put_u16_be(out.subspan(4), count);
  return finish(out, 6);
}

std::size_t build_exception(std::uint8_t slave, std::uint8_t function, std::uint8_t code,
                            std::span<std::uint8_t> out) noexcept {
  if (out.size() < 5) return 0;
  out[0] = slave;
  out[1] = static_cast<std::uint8_t>(function | kExceptionFlag);
  out[2] = code;
  return finish(out, 3);
}

std::size_t reply_size(std::span<const std::uint8_t> prefix, bool* unknown) noexcept {
  if (unknown) *unknown = false;
  if (prefix.size() < 3) return 0;
  const std::uint8_t fn = prefix[1];
  if (fn & kExceptionFlag) return 5;
  if (fn == kReadHoldingRegisters) return 5 + static_cast<std::size_t>(prefix[2]);
  if (fn == kWriteMultipleRegisters) return 8;
  if (unknown) *unknown = true;
  return 0;
}

std::size_t request_size(std::span<const std::uint8_t> prefix, bool* unknown) noexcept {
  if (unknown) *unknown = false;
  if (prefix.size() < 2) return 0;
  const std::uint8_t fn = prefix[1];
  if (fn == kReadHoldingRegisters) return 8;
  if (fn == kWriteMultipleRegisters) {
    if (prefix.size() < 7) return 0;
    return 9 + static_cast<std::size_t>(prefix[6]);
  }
  if (unknown) *unknown = true;
  return 0;
}

const char* to_string(ReplyStatus s) noexcept {
  switch (s) {
    case ReplyStatus::kOk:
      return "ok";
    case ReplyStatus::kIncomplete:
      return "incomplete frame";
    case ReplyStatus::kBadCrc:
      return "CRC mismatch";
    case ReplyStatus::kWrongSlave:
      return "reply from another slave";
    case ReplyStatus::kWrongFunction:
      return "unexpected function code";
    case ReplyStatus::kBadLength:
      return "reply does not match the request";
    case ReplyStatus::kException:
      return "exception reply";
  }
  return "unknown";
}

namespace {

// Common checks: enough bytes, CRC, slave, function or exception.
ReadReply check_common(std::span<const std::uint8_t> frame, std::uint8_t slave,
                       std::uint8_t function) noexcept {
  ReadReply r;
  bool unknown = false;
  const std::size_t size = reply_size(frame, &unknown);
  if (unknown) {
    r.status = ReplyStatus::kWrongFunction;
    r.frame_bytes = frame.size();
    return r;
  }
  if (size == 0 || frame.size() < size) return r;  // kIncomplete
  r.frame_bytes = size;
  const auto f = frame.first(size);
  if (!crc_ok(f)) {
    r.status = ReplyStatus::kBadCrc;
  } else if (f[0] != slave) {
    r.status = ReplyStatus::kWrongSlave;
  } else if (f[1] == (function | kExceptionFlag)) {
    r.status = ReplyStatus::kException;
    r.exception_code = f[2];
  } else if (f[1] != function) {
    r.status = ReplyStatus::kWrongFunction;
  } else {
    r.status = ReplyStatus::kOk;
  }
  return r;
}

}  // namespace

ReadReply decode_read_reply(std::span<const std::uint8_t> frame, std::uint8_t slave,
                            std::uint16_t count, std::span<std::uint16_t> values) noexcept {
  ReadReply r = check_common(frame, slave, kReadHoldingRegisters);
  if (r.status != ReplyStatus::kOk) return r;
  if (frame[2] != 2 * count || values.size() < count) {
    r.status = ReplyStatus::kBadLength;
    return r;
  }
  for (std::size_t i = 0; i < count; ++i) values[i] = bytes::get_u16_be(frame.subspan(3 + 2 * i));
  return r;
}

ReadReply decode_write_echo(std::span<const std::uint8_t> frame, std::uint8_t slave,
                            std::uint16_t address, std::uint16_t count) noexcept {
  ReadReply r = check_common(frame, slave, kWriteMultipleRegisters);
  if (r.status != ReplyStatus::kOk) return r;
  if (bytes::get_u16_be(frame.subspan(2)) != address ||
      bytes::get_u16_be(frame.subspan(4)) != count) {
    r.status = ReplyStatus::kBadLength;
  }
  return r;
}

ReplyStatus decode_request(std::span<const std::uint8_t> frame, Request& out) noexcept {
  bool unknown = false;
  const std::size_t size = request_size(frame, &unknown);
  if (unknown) return ReplyStatus::kWrongFunction;
  if (size == 0 || frame.size() < size) return ReplyStatus::kIncomplete;
  const auto f = frame.first(size);
  if (!crc_ok(f)) return ReplyStatus::kBadCrc;
  out.slave = f[0];
  out.function = f[1];
  out.address = bytes::get_u16_be(f.subspan(2));
  out.count = bytes::get_u16_be(f.subspan(4));
  out.values = {};
  if (out.function == kReadHoldingRegisters) {
    if (out.count == 0 || out.count > kMaxReadRegisters) return ReplyStatus::kBadLength;
  } else {
    if (out.count == 0 || out.count > kMaxWriteRegisters || f[6] != 2 * out.count) {
      return ReplyStatus::kBadLength;
    }
    out.values = f.subspan(7, 2 * out.count);
  }
  return ReplyStatus::kOk;
}

const char* exception_meaning(std::uint8_t code) noexcept {
  switch (code) {
    case 0x01:
      return "illegal function";
    case 0x02:
      return "illegal data address";
    case 0x03:
      return "illegal data value";
    case 0x04:
      return "server device failure";
    case 0x05:
      return "acknowledge (long operation in progress)";
    case 0x06:
      return "server device busy";
    case 0x08:
      return "memory parity error";
    case 0x0A:
      return "gateway path unavailable";
    case 0x0B:
      return "gateway target device failed to respond";
    default:
      return "unknown exception code";
  }
}

}  // namespace contourd::drivers::modbus
