#include "contourd/drivers/ati/netft_can.hpp"

#include "contourd/drivers/bytes.hpp"

namespace contourd::drivers::ati {
namespace {

Frame four_int16(std::uint32_t id, std::int16_t a, std::int16_t b, std::int16_t c,
                 std::int16_t d) noexcept {
  Frame f;
  f.id = id;
  f.len = 8;
  const std::span<std::uint8_t> p(f.data);
  bytes::put_u16_le(p.subspan(0), static_cast<std::uint16_t>(a));
  bytes::put_u16_le(p.subspan(2), static_cast<std::uint16_t>(b));
  bytes::put_u16_le(p.subspan(4), static_cast<std::uint16_t>(c));
  bytes::put_u16_le(p.subspan(6), static_cast<std::uint16_t>(d));
  return f;
}

}  // namespace

Frame request_short_frame(std::uint32_t base_id) noexcept {
  return can::make_frame(base_id, {kRequestShort});
}

Frame bias_frame(std::uint32_t base_id) noexcept { return can::make_frame(base_id, {kBias}); }

Frame reply1_frame(std::uint32_t base_id, const ShortSample& s) noexcept {
  return four_int16(base_id + kReply1Offset, s.counts[0], s.counts[3], s.counts[1], s.counts[4]);
}

Frame reply2_frame(std::uint32_t base_id, const ShortSample& s) noexcept {
  return four_int16(base_id + kReply2Offset, s.counts[2], s.counts[5],
                    static_cast<std::int16_t>(s.status),
                    static_cast<std::int16_t>(s.sample_number));
}

ForceTorque to_force_torque(const ShortSample& s, double counts_per_n,
                            double counts_per_nm) noexcept {
  return ForceTorque{s.counts[0] / counts_per_n,  s.counts[1] / counts_per_n,
                     s.counts[2] / counts_per_n,  s.counts[3] / counts_per_nm,
                     s.counts[4] / counts_per_nm, s.counts[5] / counts_per_nm};
}

std::optional<ShortSample> ShortReplyAssembler::on_frame(const Frame& f) noexcept {
  if (f.is_extended() || f.is_remote() || f.is_error() || f.len < 8) return std::nullopt;
  const auto p = f.payload();
  if (f.id == base_id_ + kReply1Offset) {
    if (have_reply1_) ++incomplete_;
    pending_.counts[0] = bytes::get_i16_le(p.subspan(0));  // Fx
    pending_.counts[3] = bytes::get_i16_le(p.subspan(2));  // Tx
    pending_.counts[1] = bytes::get_i16_le(p.subspan(4));  // Fy
    pending_.counts[4] = bytes::get_i16_le(p.subspan(6));  // Ty
    have_reply1_ = true;
    return std::nullopt;
  }
  if (f.id == base_id_ + kReply2Offset) {
    if (!have_reply1_) {
      ++incomplete_;
      return std::nullopt;
    }
    pending_.counts[2] = bytes::get_i16_le(p.subspan(0));  // Fz
    pending_.counts[5] = bytes::get_i16_le(p.subspan(2));  // Tz
    pending_.status = bytes::get_u16_le(p.subspan(4));
    pending_.sample_number = bytes::get_u16_le(p.subspan(6));
    have_reply1_ = false;
    return pending_;
  }
  return std::nullopt;
}

}  // namespace contourd::drivers::ati
