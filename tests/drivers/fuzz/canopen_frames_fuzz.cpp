// Fuzz target: every CAN frame decoder (COB-ID, NMT, heartbeat, SDO, EMCY, CiA 402 statusword,
// ATI replies, SocketCAN error frames) and the SDO client transfer, on frames cut from the
// input: [id_lo id_hi flags len d0..d7] per frame. Invariants: decoded data stays within the
// frame, the SDO client never overflows its buffer, encoders round-trip what decoders accept.

#include <array>
#include <span>

#include "contourd/drivers/ati/netft_can.hpp"
#include "contourd/drivers/can/error_frame.hpp"
#include "contourd/drivers/canopen/canopen.hpp"
#include "contourd/drivers/canopen/cia402.hpp"
#include "contourd/drivers/canopen/sdo.hpp"
#include "fuzz_target.hpp"

namespace co = contourd::drivers::canopen;
namespace can = contourd::drivers::can;

CONTOURD_FUZZ_TARGET(canopen_frames) {
  constexpr std::size_t kRecord = 12;
  std::array<std::uint8_t, 40> upload{};
  co::SdoClientTransfer sdo;
  // Mostly node 2, the node of the seed traces; sometimes any node.
  const std::uint8_t node =
      size > 0 && (data[0] & 0x80) ? static_cast<std::uint8_t>(1 + data[0] % 127) : 2;
  (void)sdo.start_upload(node, 0x1008, 0, upload);
  contourd::drivers::ati::ShortReplyAssembler ati(0x100);
  for (std::size_t off = 1; off + kRecord <= size; off += kRecord) {
    const std::uint8_t* r = data + off;
    can::Frame f;
    f.id = static_cast<std::uint32_t>(r[0] | ((r[1] & 0x07) << 8));
    if (r[2] & 0x01) f.id |= can::kRtrFlag;
    if (r[2] & 0x02) f.id = can::kErrFlag | static_cast<std::uint32_t>(r[0] | (r[1] << 8));
    if (r[2] & 0x04) f.id |= can::kEffFlag | (static_cast<std::uint32_t>(r[1]) << 11);
    f.len = static_cast<std::uint8_t>(r[3] % 9);
    for (std::size_t i = 0; i < f.len; ++i) f.data[i] = r[4 + i];

    (void)co::decode_cob_id(f.id);
    if (auto n = co::decode_nmt(f)) CONTOURD_FUZZ_CHECK(co::nmt_frame(n->command, n->node) == f);
    if (auto hb = co::decode_heartbeat(f)) CONTOURD_FUZZ_CHECK(co::valid_node_id(hb->node));
    if (auto e = co::decode_emcy(f)) {
      ++contourd_fuzz_stats().emcy;
      CONTOURD_FUZZ_CHECK(co::valid_node_id(e->node));
      (void)co::describe_emcy(*e);
      if (f.len == 8) CONTOURD_FUZZ_CHECK(co::emcy_frame(*e) == f);
    }
    const co::SdoMessage m = co::decode_sdo(f);
    CONTOURD_FUZZ_CHECK(m.data().size() <= 7);
    CONTOURD_FUZZ_CHECK(m.kind == co::SdoMessage::Kind::kInvalid || m.data().size() < f.len);
    if (m.kind != co::SdoMessage::Kind::kInvalid) ++contourd_fuzz_stats().sdo_messages;
    if (m.kind == co::SdoMessage::Kind::kAbort) (void)co::sdo_abort_meaning(m.abort_code);

    const co::SdoStep step = sdo.on_frame(f);
    CONTOURD_FUZZ_CHECK(sdo.size() <= upload.size());
    if (step.action == co::SdoStep::Action::kSend || step.action == co::SdoStep::Action::kFailed) {
      CONTOURD_FUZZ_CHECK(step.frame.id == 0x600u + node && step.frame.len == 8);
    }
    if (step.action == co::SdoStep::Action::kDone) ++contourd_fuzz_stats().sdo_transfers_done;
    if (!sdo.active()) (void)sdo.start_upload(node, 0x1008, 0, upload);

    if (f.len >= 2) {
      const std::uint16_t sw = static_cast<std::uint16_t>(f.data[0] | (f.data[1] << 8));
      const auto state = contourd::drivers::cia402::decode_state(sw);
      (void)contourd::drivers::cia402::next_command(
          state, contourd::drivers::cia402::State::kOperationEnabled, sw);
      (void)contourd::drivers::cia402::decode_command(sw);
    }
    if (ati.on_frame(f)) ++contourd_fuzz_stats().ati_samples;
    if (auto e = can::decode_error_frame(f)) {
      CONTOURD_FUZZ_CHECK(f.is_error());
      (void)can::describe(*e);
      (void)e->state();
    }
    const ::can_frame cf = can::to_can_frame(f);
    CONTOURD_FUZZ_CHECK(can::from_can_frame(cf) == f);
  }
  return 0;
}
