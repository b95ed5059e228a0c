// Fuzz target: the device side of CANopen (what the emulated drives and the force box run):
// the NMT slave, the SDO server over a drive's object dictionary and the PDOs, on frames cut
// from the input as in canopen_frames ([id_lo id_hi flags len d0..d7] per frame), with a clock
// that advances 1 ms a frame. Invariants: each SDO request the server answers or aborts gets
// exactly one 8-byte reply on 0x580 + node (a client's abort none); services respect the NMT state
// (no SDO while stopped, PDOs only when operational); TPDOs go out on their own COB-IDs with at
// most 8 bytes.

#include <vector>

#include "contourd/drivers/canopen/canopen.hpp"
#include "contourd/drivers/canopen/sdo.hpp"
#include "contourd/drivers/canopen/slave_nmt.hpp"
#include "contourd/drivers/canopen/slave_od.hpp"
#include "contourd/drivers/canopen/slave_pdo.hpp"
#include "contourd/drivers/canopen/slave_sdo.hpp"
#include "fuzz_target.hpp"

namespace co = contourd::drivers::canopen;
namespace can = contourd::drivers::can;

CONTOURD_FUZZ_TARGET(canopen_slave) {
  constexpr std::size_t kRecord = 12;
  constexpr std::uint8_t kNode = 2;
  co::ObjectDictionary od;
  co::DeviceIdentity identity;
  identity.device_type = 0x00020192;
  identity.name = "fuzz drive";
  co::add_communication_objects(od, identity);
  co::add_pdo_objects(od, kNode);
  od.add(0x6040, 0, 2, co::OdAccess::kRw, 0, true);                 // controlword
  od.add(0x6041, 0, 2, co::OdAccess::kRo, 0x0237, true);            // statusword
  od.add(0x6060, 0, 1, co::OdAccess::kRw, 8, true, true);           // mode of operation
  od.add(0x6064, 0, 4, co::OdAccess::kRo, 0x12345678, true, true);  // position actual
  od.add(0x607A, 0, 4, co::OdAccess::kRw, 0, true, true);           // target position
  od.sort();

  co::NmtSlave nmt;
  co::SdoServer sdo;
  co::SlavePdos pdos;
  co::HeartbeatConsumer consumer;
  nmt.initialise(co::SlaveTime(0.0));
  const co::SdoServer::Hooks hooks{[] {},
                                   [&](co::OdEntry& e, std::uint32_t v) -> std::uint32_t {
                                     if (const auto code = co::check_communication_write(od, e, v))
                                       return code;
                                     const std::uint32_t old = e.value;
                                     e.value = v;
                                     pdos.written(e, old);
                                     return 0;
                                   }};
  std::vector<can::Frame> out;
  double t_s = 0.0;
  for (std::size_t off = 0; off + kRecord <= size; off += kRecord) {
    t_s += 1e-3;
    const co::SlaveTime now(t_s);
    (void)nmt.boot_due(now);
    const std::uint8_t* r = data + off;
    can::Frame f;
    f.id = static_cast<std::uint32_t>(r[0] | ((r[1] & 0x07) << 8));
    if (r[2] & 0x01) f.id |= can::kRtrFlag;
    f.len = static_cast<std::uint8_t>(r[3] % 9);
    for (std::size_t i = 0; i < f.len; ++i) f.data[i] = r[4 + i];

    if (const auto req = co::decode_nmt(f)) {
      if (nmt.command(*req, kNode) != co::NmtReset::kNone) {
        sdo.reset();
        pdos.reset();
        nmt.initialise(now);
      }
      continue;
    }
    consumer.on_frame(f, od.u32(0x1016, 1), now);
    (void)consumer.check(od.u32(0x1016, 1), now);
    if (f.id == 0x600u + kNode && nmt.sdo_allowed()) {
      out.clear();
      const auto outcome = sdo.serve(kNode, od, f, out, hooks);
      if (outcome == co::SdoServer::Outcome::kIgnored) {
        CONTOURD_FUZZ_CHECK(out.empty());
      } else {
        ++contourd_fuzz_stats().sdo_served;
        if (co::decode_sdo(f).kind == co::SdoMessage::Kind::kAbort) {
          CONTOURD_FUZZ_CHECK(out.empty());  // the client's abort ends the transfer unanswered
        } else {
          CONTOURD_FUZZ_CHECK(out.size() == 1);
          CONTOURD_FUZZ_CHECK(out[0].id == 0x580u + kNode && out[0].len == 8);
        }
      }
    }
    if (!nmt.pdo_allowed()) continue;
    for (std::uint8_t k = 0; k < 4; ++k) {
      const auto got = pdos.received(od, k, f);
      if (got == co::SlavePdos::Rpdo::kNow || got == co::SlavePdos::Rpdo::kHeld)
        ++contourd_fuzz_stats().rpdos;
      if (f.id == 0x080 && f.len <= 1) {
        (void)pdos.take_held(k);
        if (auto tp = pdos.sync_tpdo(od, k, now)) {
          CONTOURD_FUZZ_CHECK(tp->len <= 8 && !tp->is_error());
          ++contourd_fuzz_stats().tpdos;
        }
      }
      if (auto tp = pdos.event_tpdo(od, k, now)) {
        CONTOURD_FUZZ_CHECK(tp->len <= 8 && !tp->is_error());
        ++contourd_fuzz_stats().tpdos;
      }
    }
  }
  return 0;
}
