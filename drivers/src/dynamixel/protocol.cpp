#include "contourd/drivers/dynamixel/protocol.hpp"

#include <algorithm>
#include <cstring>

#include "contourd/drivers/bytes.hpp"

namespace contourd::drivers::dynamixel {
namespace {

constexpr std::array<std::uint16_t, 256> make_crc_table() {
  std::array<std::uint16_t, 256> t{};
  for (unsigned i = 0; i < 256; ++i) {
    std::uint16_t c = static_cast<std::uint16_t>(i << 8);
    for (int b = 0; b < 8; ++b) {
      c = (c & 0x8000) ? static_cast<std::uint16_t>((c << 1) ^ 0x8005)
                       : static_cast<std::uint16_t>(c << 1);
    }
    t[i] = c;
  }
  return t;
}
constexpr auto kCrcTable = make_crc_table();
static_assert(kCrcTable[1] == 0x8005);

// Appends packet bytes into `out`, stuffing the INST..params region on the fly (an FD goes in
// after every FF FF FD of the raw input), then writes LEN and CRC.
class Writer {
 public:
  Writer(std::span<std::uint8_t> out, std::uint8_t id) noexcept : out_(out) {
    if (out_.size() < kPrefixBytes) {
      ok_ = false;
      return;
    }
    out_[0] = 0xFF;
    out_[1] = 0xFF;
    out_[2] = 0xFD;
    out_[3] = 0x00;
    out_[4] = id;
    pos_ = kPrefixBytes;
  }

  void put(std::uint8_t b) noexcept {
    raw(b);
    if (b == 0xFD && prev1_ == 0xFF && prev2_ == 0xFF) raw(0xFD);
    prev2_ = prev1_;
    prev1_ = b;
  }
  void put16(std::uint16_t v) noexcept {
    put(static_cast<std::uint8_t>(v & 0xFF));
    put(static_cast<std::uint8_t>(v >> 8));
  }
  void put(std::span<const std::uint8_t> bytes) noexcept {
    for (auto b : bytes) put(b);
  }

  std::size_t finish() noexcept {
    if (!ok_ || pos_ + 2 > out_.size()) return 0;
    const std::size_t len = pos_ - kPrefixBytes + 2;
    if (len > kMaxLength) return 0;
    bytes::put_u16_le(out_.subspan(5, 2), static_cast<std::uint16_t>(len));
    const std::uint16_t crc = crc16(out_.first(pos_));
    bytes::put_u16_le(out_.subspan(pos_, 2), crc);
    return pos_ + 2;
  }

 private:
  void raw(std::uint8_t b) noexcept {
    if (!ok_ || pos_ >= out_.size()) {
      ok_ = false;
      return;
    }
    out_[pos_++] = b;
  }

  std::span<std::uint8_t> out_;
  std::size_t pos_ = 0;
  bool ok_ = true;
  std::uint8_t prev1_ = 0;
  std::uint8_t prev2_ = 0;
};

std::size_t build_simple(std::uint8_t id, Instruction inst, std::span<std::uint8_t> out) noexcept {
  Writer w(out, id);
  w.put(static_cast<std::uint8_t>(inst));
  return w.finish();
}

std::size_t build_addr_data(std::uint8_t id, Instruction inst, std::uint16_t address,
                            std::span<const std::uint8_t> data,
                            std::span<std::uint8_t> out) noexcept {
  Writer w(out, id);
  w.put(static_cast<std::uint8_t>(inst));
  w.put16(address);
  w.put(data);
  return w.finish();
}

}  // namespace

const char* to_string(Instruction inst) noexcept {
  switch (inst) {
    case Instruction::kPing:
      return "ping";
    case Instruction::kRead:
      return "read";
    case Instruction::kWrite:
      return "write";
    case Instruction::kRegWrite:
      return "reg write";
    case Instruction::kAction:
      return "action";
    case Instruction::kFactoryReset:
      return "factory reset";
    case Instruction::kReboot:
      return "reboot";
    case Instruction::kClear:
      return "clear";
    case Instruction::kStatus:
      return "status";
    case Instruction::kSyncRead:
      return "sync read";
    case Instruction::kSyncWrite:
      return "sync write";
    case Instruction::kBulkRead:
      return "bulk read";
    case Instruction::kBulkWrite:
      return "bulk write";
  }
  return "unknown";
}

std::uint16_t crc16(std::span<const std::uint8_t> bytes, std::uint16_t crc) noexcept {
  for (auto b : bytes) {
    crc = static_cast<std::uint16_t>((crc << 8) ^ kCrcTable[((crc >> 8) ^ b) & 0xFF]);
  }
  return crc;
}

std::size_t stuff(std::span<const std::uint8_t> in, std::span<std::uint8_t> out) noexcept {
  std::size_t o = 0;
  for (std::size_t i = 0; i < in.size(); ++i) {
    if (o >= out.size()) return 0;
    out[o++] = in[i];
    if (in[i] == 0xFD && i >= 2 && in[i - 1] == 0xFF && in[i - 2] == 0xFF) {
      if (o >= out.size()) return 0;
      out[o++] = 0xFD;
    }
  }
  return o;
}

std::size_t unstuff(std::span<const std::uint8_t> in, std::span<std::uint8_t> out) noexcept {
  std::size_t o = 0;
  for (std::size_t i = 0; i < in.size(); ++i) {
    // The FD after FF FF FD (in the received bytes) was added by the sender: skip it.
    if (in[i] == 0xFD && i >= 3 && in[i - 1] == 0xFD && in[i - 2] == 0xFF && in[i - 3] == 0xFF) {
      continue;
    }
    if (o >= out.size()) return 0;
    out[o++] = in[i];
  }
  return o;
}

std::size_t build_instruction(std::uint8_t id, Instruction inst,
                              std::span<const std::uint8_t> params,
                              std::span<std::uint8_t> out) noexcept {
  Writer w(out, id);
  w.put(static_cast<std::uint8_t>(inst));
  w.put(params);
  return w.finish();
}

std::size_t build_status(std::uint8_t id, std::uint8_t error, std::span<const std::uint8_t> params,
                         std::span<std::uint8_t> out) noexcept {
  Writer w(out, id);
  w.put(static_cast<std::uint8_t>(Instruction::kStatus));
  w.put(error);
  w.put(params);
  return w.finish();
}

std::size_t build_ping(std::uint8_t id, std::span<std::uint8_t> out) noexcept {
  return build_simple(id, Instruction::kPing, out);
}

std::size_t build_read(std::uint8_t id, std::uint16_t address, std::uint16_t length,
                       std::span<std::uint8_t> out) noexcept {
  Writer w(out, id);
  w.put(static_cast<std::uint8_t>(Instruction::kRead));
  w.put16(address);
  w.put16(length);
  return w.finish();
}

std::size_t build_write(std::uint8_t id, std::uint16_t address, std::span<const std::uint8_t> data,
                        std::span<std::uint8_t> out) noexcept {
  return build_addr_data(id, Instruction::kWrite, address, data, out);
}

std::size_t build_reg_write(std::uint8_t id, std::uint16_t address,
                            std::span<const std::uint8_t> data,
                            std::span<std::uint8_t> out) noexcept {
  return build_addr_data(id, Instruction::kRegWrite, address, data, out);
}

std::size_t build_action(std::uint8_t id, std::span<std::uint8_t> out) noexcept {
  return build_simple(id, Instruction::kAction, out);
}

std::size_t build_reboot(std::uint8_t id, std::span<std::uint8_t> out) noexcept {
  return build_simple(id, Instruction::kReboot, out);
}

std::size_t build_sync_read(std::uint16_t address, std::uint16_t length,
                            std::span<const std::uint8_t> ids,
                            std::span<std::uint8_t> out) noexcept {
  Writer w(out, kBroadcastId);
  w.put(static_cast<std::uint8_t>(Instruction::kSyncRead));
  w.put16(address);
  w.put16(length);
  w.put(ids);
  return w.finish();
}

std::size_t build_sync_write(std::uint16_t address, std::uint16_t length,
                             std::span<const std::uint8_t> ids, std::span<const std::uint8_t> data,
                             std::span<std::uint8_t> out) noexcept {
  if (data.size() != ids.size() * length) return 0;
  Writer w(out, kBroadcastId);
  w.put(static_cast<std::uint8_t>(Instruction::kSyncWrite));
  w.put16(address);
  w.put16(length);
  for (std::size_t i = 0; i < ids.size(); ++i) {
    w.put(ids[i]);
    w.put(data.subspan(i * length, length));
  }
  return w.finish();
}

std::size_t build_bulk_read(std::span<const BulkReadEntry> entries,
                            std::span<std::uint8_t> out) noexcept {
  Writer w(out, kBroadcastId);
  w.put(static_cast<std::uint8_t>(Instruction::kBulkRead));
  for (const auto& e : entries) {
    w.put(e.id);
    w.put16(e.address);
    w.put16(e.length);
  }
  return w.finish();
}

// ---- parser -----------------------------------------------------------------------------------

void PacketParser::drop(std::size_t n) noexcept {
  buf_.consume(n);
  dropped_bytes_ += n;
}

void PacketParser::clear() noexcept { dropped_bytes_ += buf_.clear(); }

std::size_t PacketParser::feed(std::span<const std::uint8_t> bytes) noexcept {
  return buf_.feed(bytes);
}

bool PacketParser::next(Packet& out) noexcept {
  while (true) {
    const std::uint8_t* b = buf_.unread().data();
    const std::size_t avail = buf_.size();

    // Search FF FF FD x, x != FD (FF FF FD FD is stuffing, not a header).
    std::size_t i = 0;
    for (; i + 3 < avail; ++i) {
      if (b[i] == 0xFF && b[i + 1] == 0xFF && b[i + 2] == 0xFD && b[i + 3] != 0xFD) break;
    }
    if (i + 3 >= avail) {
      // No header yet: keep only a tail that could start one (FF, FF FF or FF FF FD).
      std::size_t keep = 0;
      if (avail >= 3 && b[avail - 3] == 0xFF && b[avail - 2] == 0xFF && b[avail - 1] == 0xFD) {
        keep = 3;
      } else if (avail >= 2 && b[avail - 2] == 0xFF && b[avail - 1] == 0xFF) {
        keep = 2;
      } else if (avail >= 1 && b[avail - 1] == 0xFF) {
        keep = 1;
      }
      drop(avail - keep);
      return false;
    }
    if (i > 0) {
      drop(i);
      continue;
    }
    if (avail < kPrefixBytes + 1) return false;  // need ID, LEN and INST

    const std::uint8_t id = b[4];
    const std::size_t len = bytes::get_u16_le({b + 5, 2});
    const std::uint8_t inst = b[7];
    bool valid = b[3] == 0x00 && len <= kMaxLength;
    if (mode_ == Mode::kStatus) {
      valid = valid && id <= kMaxId && inst == static_cast<std::uint8_t>(Instruction::kStatus) &&
              len >= kMinStatusBytes - kPrefixBytes;
    } else {
      valid = valid && (id <= kMaxId || id == kBroadcastId) &&
              inst != static_cast<std::uint8_t>(Instruction::kStatus) &&
              len >= kMinInstructionBytes - kPrefixBytes;
    }
    if (!valid) {
      drop(1);
      continue;
    }
    const std::size_t total = kPrefixBytes + len;
    if (avail < total) return false;

    const std::uint16_t crc_rx = bytes::get_u16_le({b + total - 2, 2});
    if (crc16({b, total - 2}) != crc_rx) {
      ++crc_errors_;
      drop(1);
      continue;
    }

    // Unstuff INST (ERR) params; the CRC was checked over the bytes as received.
    const std::size_t body = unstuff({b + kPrefixBytes, len - 2}, unstuffed_);
    const std::size_t skip = mode_ == Mode::kStatus ? 2 : 1;  // INST (+ ERR)
    out.id = id;
    out.instruction = inst;
    out.error = mode_ == Mode::kStatus ? unstuffed_[1] : 0;
    out.params = std::span<const std::uint8_t>(unstuffed_.data() + skip, body - skip);
    buf_.consume(total);
    ++packets_;
    return true;
  }
}

// ---- error meanings ---------------------------------------------------------------------------

const char* error_number_meaning(std::uint8_t number) noexcept {
  switch (static_cast<ErrorNumber>(number)) {
    case ErrorNumber::kNone:
      return "no error";
    case ErrorNumber::kResultFail:
      return "result fail (instruction could not be processed)";
    case ErrorNumber::kInstruction:
      return "instruction error (undefined instruction, or action without reg write)";
    case ErrorNumber::kCrc:
      return "CRC error (the device received a corrupted packet)";
    case ErrorNumber::kDataRange:
      return "data range error (value out of range)";
    case ErrorNumber::kDataLength:
      return "data length error (data shorter than required)";
    case ErrorNumber::kDataLimit:
      return "data limit error (value exceeds the limit)";
    case ErrorNumber::kAccess:
      return "access error (read-only or undefined address, or EEPROM write with torque on)";
  }
  return "unknown error number";
}

std::string describe_status_error(std::uint8_t err) {
  const StatusError e = decode_status_error(err);
  if (e.ok()) return "ok";
  std::string s;
  if (e.alert) s = "alert (hardware error: read Hardware Error Status)";
  if (e.number != 0) {
    if (!s.empty()) s += "; ";
    s += error_number_meaning(e.number);
  }
  return s;
}

const char* hardware_error_bit_meaning(unsigned bit) noexcept {
  switch (bit) {
    case 0:
      return "input voltage error";
    case 2:
      return "overheating";
    case 3:
      return "motor encoder error";
    case 4:
      return "electrical shock";
    case 5:
      return "overload";
    default:
      return "unused bit";
  }
}

std::string describe_hardware_error(std::uint8_t status) {
  if (status == 0) return "none";
  std::string s;
  for (unsigned bit = 0; bit < 8; ++bit) {
    if ((status & (1u << bit)) == 0) continue;
    if (!s.empty()) s += ", ";
    s += hardware_error_bit_meaning(bit);
    if (bit == 1 || bit >= 6) {
      s += ' ';
      s += static_cast<char>('0' + bit);
    }
  }
  return s;
}

}  // namespace contourd::drivers::dynamixel
