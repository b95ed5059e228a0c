#include "contourd/drivers/ft300/stream.hpp"

#include <algorithm>
#include <cstring>

#include "contourd/drivers/bytes.hpp"
#include "contourd/drivers/ft300/modbus_rtu.hpp"

namespace contourd::drivers::ft300 {

std::size_t build_stream_start(std::span<std::uint8_t> out) noexcept {
  const std::uint16_t value = kStreamStartValue;
  return modbus::build_write_request(kSlaveId, kRegStreamControl, {&value, 1}, out);
}

std::size_t build_stream_stop(std::span<std::uint8_t> out) noexcept {
  const std::size_t n = std::min(out.size(), kStopBurstBytes);
  std::fill_n(out.begin(), n, std::uint8_t{0xFF});
  return n;
}

Wrench to_wrench(const std::array<std::int16_t, 6>& c) noexcept {
  return Wrench{c[0] / kForceCountsPerNewton,       c[1] / kForceCountsPerNewton,
                c[2] / kForceCountsPerNewton,       c[3] / kMomentCountsPerNewtonMetre,
                c[4] / kMomentCountsPerNewtonMetre, c[5] / kMomentCountsPerNewtonMetre};
}

std::size_t build_stream_frame(const StreamFrame& frame, std::span<std::uint8_t> out) noexcept {
  if (out.size() < kFrameBytes) return 0;
  out[0] = kFrameHeader0;
  out[1] = kFrameHeader1;
  for (std::size_t i = 0; i < 6; ++i) {
    bytes::put_u16_le(out.subspan(2 + 2 * i), static_cast<std::uint16_t>(frame.counts[i]));
  }
  bytes::put_u16_le(out.subspan(14), modbus::crc16(out.first(14)));
  return kFrameBytes;
}

std::size_t StreamParser::feed(std::span<const std::uint8_t> bytes) noexcept {
  return buf_.feed(bytes);
}

void StreamParser::clear() noexcept { dropped_bytes_ += buf_.clear(); }

bool StreamParser::next(StreamFrame& out) noexcept {
  while (true) {
    const std::uint8_t* b = buf_.unread().data();
    const std::size_t avail = buf_.size();
    std::size_t i = 0;
    while (i + 1 < avail && !(b[i] == kFrameHeader0 && b[i + 1] == kFrameHeader1)) ++i;
    if (i + 1 >= avail) {
      // No header: keep a trailing 0x20 that may start one.
      const std::size_t keep = (avail > 0 && b[avail - 1] == kFrameHeader0) ? 1 : 0;
      dropped_bytes_ += avail - keep;
      buf_.consume(avail - keep);
      return false;
    }
    dropped_bytes_ += i;
    buf_.consume(i);
    b += i;
    if (avail - i < kFrameBytes) return false;
    const std::span<const std::uint8_t> f(b, kFrameBytes);
    if (modbus::crc16(f.first(14)) != bytes::get_u16_le(f.subspan(14))) {
      ++crc_errors_;
      ++dropped_bytes_;
      buf_.consume(1);
      continue;
    }
    for (std::size_t k = 0; k < 6; ++k) out.counts[k] = bytes::get_i16_le(f.subspan(2 + 2 * k));
    buf_.consume(kFrameBytes);
    ++frames_;
    return true;
  }
}

}  // namespace contourd::drivers::ft300
