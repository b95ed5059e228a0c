#include "contourd/drivers/canopen/canopen.hpp"

#include "contourd/drivers/bytes.hpp"

namespace contourd::drivers::canopen {

CobId decode_cob_id(std::uint32_t raw) noexcept {
  CobId c;
  if (raw & (can::kEffFlag | can::kRtrFlag | can::kErrFlag)) return c;
  const std::uint32_t id = raw & can::kSffMask;
  if (id == 0x000) {
    c.kind = CobId::Kind::kNmt;
    return c;
  }
  if (id == 0x080) {
    c.kind = CobId::Kind::kSync;
    return c;
  }
  if (id == 0x100) {
    c.kind = CobId::Kind::kTime;
    return c;
  }
  if (id == 0x7E4 || id == 0x7E5) {
    c.kind = CobId::Kind::kLss;
    return c;
  }
  const std::uint32_t base = id & 0x780;
  const auto node = static_cast<std::uint8_t>(id & 0x7F);
  if (node == 0) return c;
  c.node = node;
  switch (base) {
    case 0x080:
      c.kind = CobId::Kind::kEmcy;
      break;
    case 0x180:
      c.kind = CobId::Kind::kTpdo;
      c.pdo = 1;
      break;
    case 0x200:
      c.kind = CobId::Kind::kRpdo;
      c.pdo = 1;
      break;
    case 0x280:
      c.kind = CobId::Kind::kTpdo;
      c.pdo = 2;
      break;
    case 0x300:
      c.kind = CobId::Kind::kRpdo;
      c.pdo = 2;
      break;
    case 0x380:
      c.kind = CobId::Kind::kTpdo;
      c.pdo = 3;
      break;
    case 0x400:
      c.kind = CobId::Kind::kRpdo;
      c.pdo = 3;
      break;
    case 0x480:
      c.kind = CobId::Kind::kTpdo;
      c.pdo = 4;
      break;
    case 0x500:
      c.kind = CobId::Kind::kRpdo;
      c.pdo = 4;
      break;
    case 0x580:
      c.kind = CobId::Kind::kSdoTx;
      break;
    case 0x600:
      c.kind = CobId::Kind::kSdoRx;
      break;
    case 0x700:
      c.kind = CobId::Kind::kHeartbeat;
      break;
    default:
      c.node = 0;
      break;
  }
  return c;
}

Frame nmt_frame(NmtCommand cmd, std::uint8_t node) noexcept {
  return can::make_frame(0x000, {static_cast<std::uint8_t>(cmd), node});
}

std::optional<NmtRequest> decode_nmt(const Frame& f) noexcept {
  if (f.id != 0x000 || f.len != 2 || f.data[1] > kMaxNodeId) return std::nullopt;
  switch (f.data[0]) {
    case 0x01:
    case 0x02:
    case 0x80:
    case 0x81:
    case 0x82:
      return NmtRequest{static_cast<NmtCommand>(f.data[0]), f.data[1]};
    default:
      return std::nullopt;
  }
}

const char* to_string(NmtState s) noexcept {
  switch (s) {
    case NmtState::kBootUp:
      return "boot-up";
    case NmtState::kStopped:
      return "stopped";
    case NmtState::kOperational:
      return "operational";
    case NmtState::kPreOperational:
      return "pre-operational";
  }
  return "unknown";
}

Frame heartbeat_frame(std::uint8_t node, NmtState state) noexcept {
  return can::make_frame(cob_id(Function::kHeartbeat, node), {static_cast<std::uint8_t>(state)});
}

std::optional<Heartbeat> decode_heartbeat(const Frame& f) noexcept {
  const CobId c = decode_cob_id(f.id);
  if (c.kind != CobId::Kind::kHeartbeat || f.len < 1) return std::nullopt;
  const std::uint8_t s = f.data[0] & 0x7F;
  switch (s) {
    case 0x00:
    case 0x04:
    case 0x05:
    case 0x7F:
      return Heartbeat{c.node, static_cast<NmtState>(s)};
    default:
      return std::nullopt;
  }
}

Frame sync_frame() noexcept { return can::make_frame(0x080, {}); }
Frame sync_frame(std::uint8_t counter) noexcept { return can::make_frame(0x080, {counter}); }

std::optional<Emcy> decode_emcy(const Frame& f) noexcept {
  const CobId c = decode_cob_id(f.id);
  if (c.kind != CobId::Kind::kEmcy || f.len < 2) return std::nullopt;
  Emcy e;
  e.node = c.node;
  e.error_code = bytes::get_u16_le(f.payload());
  e.error_register = f.len > 2 ? f.data[2] : 0;
  for (std::size_t i = 0; i < 5; ++i) e.manufacturer[i] = f.data[3 + i];  // zero past len
  return e;
}

Frame emcy_frame(const Emcy& e) noexcept {
  Frame f;
  f.id = cob_id(Function::kEmcy, e.node);
  f.len = 8;
  bytes::put_u16_le(f.data, e.error_code);
  f.data[2] = e.error_register;
  for (std::size_t i = 0; i < 5; ++i) f.data[3 + i] = e.manufacturer[i];
  return f;
}

const char* emcy_code_meaning(std::uint16_t code) noexcept {
  switch (code) {
    case 0x0000:
      return "error reset or no error";
    case 0x1000:
      return "generic error";
    case 0x5000:
      return "device hardware";
    case 0x6000:
      return "device software";
    case 0x7121:
      return "motor blocked";
    case 0x8110:
      return "CAN overrun (objects lost)";
    case 0x8120:
      return "CAN in error passive mode";
    case 0x8130:
      return "life guard or heartbeat error";
    case 0x8140:
      return "recovered from bus off";
    case 0x8150:
      return "CAN-ID collision";
    case 0x8210:
      return "PDO not processed due to length error";
    case 0x8220:
      return "PDO length exceeded";
    case 0x8240:
      return "unexpected SYNC data length";
    case 0x8250:
      return "RPDO timeout";
    case 0x8611:
      return "following error";
    case 0x8612:
      return "reference limit";
    case 0xFF00:
      return "device specific";
    default:
      return emcy_code_class(code);
  }
}

const char* emcy_code_class(std::uint16_t code) noexcept {
  const unsigned hi = code >> 12;
  const unsigned mid = (code >> 8) & 0xFF;
  switch (hi) {
    case 0x0:
      return code == 0 ? "error reset or no error" : "unknown";
    case 0x1:
      return "generic error";
    case 0x2:
      return "current";
    case 0x3:
      return "voltage";
    case 0x4:
      return "temperature";
    case 0x5:
      return "device hardware";
    case 0x6:
      return "device software";
    case 0x7:
      return "additional modules";
    case 0x8:
      if (mid == 0x81) return "communication";
      if (mid == 0x82) return "protocol error";
      return "monitoring";
    case 0x9:
      return "external error";
    case 0xF:
      return mid == 0xFF ? "device specific" : "additional functions";
    default:
      return "unknown";
  }
}

std::string describe_error_register(std::uint8_t reg) {
  if (reg == 0) return "none";
  static constexpr const char* kNames[8] = {"generic",        "current",       "voltage",
                                            "temperature",    "communication", "device profile",
                                            "reserved bit 6", "manufacturer"};
  std::string s;
  for (unsigned bit = 0; bit < 8; ++bit) {
    if ((reg & (1u << bit)) == 0) continue;
    if (!s.empty()) s += ", ";
    s += kNames[bit];
  }
  return s;
}

std::string describe_emcy(const Emcy& e) {
  static constexpr char kHex[] = "0123456789ABCDEF";
  std::string s = "node ";
  s += std::to_string(e.node);
  s += ": 0x";
  for (int shift = 12; shift >= 0; shift -= 4) s += kHex[(e.error_code >> shift) & 0xF];
  s += ' ';
  s += emcy_code_meaning(e.error_code);
  s += " (register: ";
  s += describe_error_register(e.error_register);
  s += ')';
  return s;
}

}  // namespace contourd::drivers::canopen
