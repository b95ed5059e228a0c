// The force-table side of the emulated cell: a Robotiq FT 300 (Modbus RTU registers, slave 9,
// and the 100 Hz raw stream).
#include <algorithm>
#include <cmath>

#include "contourd/drivers/bytes.hpp"
#include "contourd/drivers/ft300/modbus_rtu.hpp"
#include "contourd/drivers/ft300/stream.hpp"
#include "emulate_devices.hpp"

namespace contourd::sim::detail {

namespace ft = drivers::ft300;
namespace mb = drivers::modbus;

namespace {

std::int16_t saturate(double v) {
  return static_cast<std::int16_t>(std::clamp(std::lround(v), -32768L, 32767L));
}

/// A stop needs this many 0xFF bytes in a row (the vendor's driver sends bursts of 50).
constexpr std::size_t kStopRun = 8;

}  // namespace

std::array<std::int16_t, 6> Ft300Server::counts() const noexcept {
  const auto& r = reading_;
  return {saturate((r.fx_n + offset_[0]) * ft::kForceCountsPerNewton),
          saturate((r.fy_n + offset_[1]) * ft::kForceCountsPerNewton),
          saturate((r.fz_n + offset_[2]) * ft::kForceCountsPerNewton),
          saturate(r.tx_nm * ft::kMomentCountsPerNewtonMetre),
          saturate(r.ty_nm * ft::kMomentCountsPerNewtonMetre),
          saturate(r.tz_nm * ft::kMomentCountsPerNewtonMetre)};
}

void Ft300Server::tick(double now_s, std::vector<std::uint8_t>& out) {
  if (!streaming_) {
    next_frame_s_ = now_s;
    return;
  }
  if (now_s < next_frame_s_) return;
  next_frame_s_ = std::max(next_frame_s_ + period_s_, now_s - period_s_);
  if (stream_stopped_ || silent_) return;
  ft::StreamFrame f;
  f.counts = counts();
  std::array<std::uint8_t, ft::kFrameBytes> b{};
  const auto n = ft::build_stream_frame(f, b);
  out.insert(out.end(), b.begin(), b.begin() + static_cast<std::ptrdiff_t>(n));
  ++frames;
}

void Ft300Server::receive(std::span<const std::uint8_t> in, std::vector<std::uint8_t>& out) {
  for (const auto byte : in) {
    // A run of 0xFF stops the stream; 0xFF is never a request's first byte (slave 9).
    if (byte == 0xFF) {
      if (++ff_run_ >= kStopRun && streaming_) {
        streaming_ = false;
        ++stops;
      }
      if (buf_len_ == 0) continue;
    } else {
      ff_run_ = 0;
    }
    if (buf_len_ == 0 && byte != ft::kSlaveId) continue;  // not for us / garbage
    if (buf_len_ < buf_.size()) buf_[buf_len_++] = byte;
    bool unknown = false;
    const auto need = mb::request_size(std::span(buf_.data(), buf_len_), &unknown);
    if (unknown) {
      if (!silent_) {
        std::array<std::uint8_t, 8> e{};
        const auto n = mb::build_exception(ft::kSlaveId, buf_[1], mb::kIllegalFunction, e);
        out.insert(out.end(), e.begin(), e.begin() + static_cast<std::ptrdiff_t>(n));
      }
      buf_len_ = 0;
      continue;
    }
    if (need == 0 || buf_len_ < need) {
      if (buf_len_ == buf_.size()) buf_len_ = 0;
      continue;
    }
    handle(std::span(buf_.data(), need), out);
    buf_len_ = 0;
  }
}

void Ft300Server::handle(std::span<const std::uint8_t> frame, std::vector<std::uint8_t>& out) {
  mb::Request req;
  const auto st = mb::decode_request(frame, req);
  if (st == mb::ReplyStatus::kBadCrc || req.slave != ft::kSlaveId)
    return;  // a real slave stays silent
  ++requests;
  if (silent_) return;
  auto exception = [&](std::uint8_t code) {
    std::array<std::uint8_t, 8> e{};
    const auto n = mb::build_exception(ft::kSlaveId, req.function, code, e);
    out.insert(out.end(), e.begin(), e.begin() + static_cast<std::ptrdiff_t>(n));
  };
  if (st != mb::ReplyStatus::kOk) {
    exception(st == mb::ReplyStatus::kWrongFunction ? mb::kIllegalFunction : mb::kIllegalDataValue);
    return;
  }
  if (req.function == mb::kReadHoldingRegisters) {
    std::array<std::uint16_t, mb::kMaxReadRegisters> regs{};
    const auto c = counts();
    for (std::uint16_t i = 0; i < req.count; ++i) {
      const std::uint16_t a = static_cast<std::uint16_t>(req.address + i);
      std::uint16_t v = 0;
      if (a >= ft::kRegForceX && a < ft::kRegForceX + 6)
        v = static_cast<std::uint16_t>(c[a - ft::kRegForceX]);
      else if (a >= ft::kRegAccelX && a < ft::kRegAccelX + 3)
        v = a == ft::kRegAccelX + 2 ? 1000 : 0;
      else if (a == ft::kRegFirmware)
        v = ('F' << 8) | 'T';
      else if (a == ft::kRegFirmware + 1)
        v = ('S' << 8) | 3;
      else if (a == ft::kRegFirmware + 2)
        v = (0 << 8) | 1;
      else if (a >= ft::kRegSerialNumber && a < ft::kRegSerialNumber + 4) {
        static constexpr char kSerial[] = "EMU00300";
        const auto k = 2 * (a - ft::kRegSerialNumber);
        v = static_cast<std::uint16_t>((kSerial[k] << 8) | kSerial[k + 1]);
      } else if (a == ft::kRegProductionYear)
        v = 2026;
      else {
        exception(mb::kIllegalDataAddress);
        return;
      }
      regs[i] = v;
    }
    std::array<std::uint8_t, mb::kMaxFrameBytes> r{};
    const auto n = mb::build_read_reply(ft::kSlaveId, std::span(regs.data(), req.count), r);
    out.insert(out.end(), r.begin(), r.begin() + static_cast<std::ptrdiff_t>(n));
    return;
  }
  // FC16: only the stream control register.
  if (req.address != ft::kRegStreamControl || req.count != 1 ||
      drivers::bytes::get_u16_be(req.values) != ft::kStreamStartValue) {
    exception(req.address != ft::kRegStreamControl ? mb::kIllegalDataAddress
                                                   : mb::kIllegalDataValue);
    return;
  }
  std::array<std::uint8_t, 8> echo{};
  const auto n = mb::build_write_echo(ft::kSlaveId, req.address, req.count, echo);
  out.insert(out.end(), echo.begin(), echo.begin() + static_cast<std::ptrdiff_t>(n));
  streaming_ = true;
  ++starts;
}

}  // namespace contourd::sim::detail
