// CANopen / CiA 402 codec against frames from public material:
// - docs/protocols.md §2.3 example frames for node 5 and the §2.5 statusword table;
// - christiansandberg/canopen test/test_sdo.py traces (taken by its authors from
//   canopensolutions.com), node 2: expedited upload/download, segmented upload of 0x1008
//   ("Tiny Node - Mega Domains !"), segmented download of "A long string", abort 0x06090011.

#include <gtest/gtest.h>

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "contourd/drivers/can/frame.hpp"
#include "contourd/drivers/canopen/canopen.hpp"
#include "contourd/drivers/canopen/cia402.hpp"
#include "contourd/drivers/canopen/sdo.hpp"

namespace co = contourd::drivers::canopen;
namespace ds = contourd::drivers::cia402;
using contourd::drivers::can::Frame;
using contourd::drivers::can::make_frame;

namespace {

Frame frame8(std::uint32_t id, std::array<std::uint8_t, 8> d) {
  Frame f;
  f.id = id;
  f.len = 8;
  f.data = d;
  return f;
}

}  // namespace

TEST(CanFrame, ConvertsToAndFromLinuxCanFrame) {
  const Frame f = make_frame(0x605, {0x2B, 0x40, 0x60, 0x00, 0x0F});
  const ::can_frame cf = contourd::drivers::can::to_can_frame(f);
  EXPECT_EQ(cf.can_id, 0x605u);
  EXPECT_EQ(cf.len, 5);
  EXPECT_EQ(cf.data[0], 0x2B);
  EXPECT_EQ(cf.data[4], 0x0F);
  EXPECT_EQ(contourd::drivers::can::from_can_frame(cf), f);
  ::can_frame big{};
  big.can_id = 0x123 | CAN_EFF_FLAG;
  big.len = 15;  // invalid DLC: clamped
  EXPECT_EQ(contourd::drivers::can::from_can_frame(big).len, 8);
  EXPECT_TRUE(contourd::drivers::can::from_can_frame(big).is_extended());
}

TEST(CanopenCobId, DecodesThePredefinedConnectionSet) {
  EXPECT_EQ(co::cob_id(co::Function::kSdoRx, 5), 0x605u);
  EXPECT_EQ(co::cob_id(co::Function::kTpdo1, 5), 0x185u);
  EXPECT_EQ(co::cob_id(co::Function::kHeartbeat, 127), 0x77Fu);
  auto c = co::decode_cob_id(0x585);
  EXPECT_EQ(c.kind, co::CobId::Kind::kSdoTx);
  EXPECT_EQ(c.node, 5);
  c = co::decode_cob_id(0x383);
  EXPECT_EQ(c.kind, co::CobId::Kind::kTpdo);
  EXPECT_EQ(c.pdo, 3);
  EXPECT_EQ(c.node, 3);
  EXPECT_EQ(co::decode_cob_id(0x080).kind, co::CobId::Kind::kSync);
  EXPECT_EQ(co::decode_cob_id(0x081).kind, co::CobId::Kind::kEmcy);
  EXPECT_EQ(co::decode_cob_id(0x000).kind, co::CobId::Kind::kNmt);
  EXPECT_EQ(co::decode_cob_id(0x7E5).kind, co::CobId::Kind::kLss);
  EXPECT_EQ(co::decode_cob_id(0x700).kind, co::CobId::Kind::kOther);  // node 0
  EXPECT_EQ(co::decode_cob_id(0x585 | contourd::drivers::can::kEffFlag).kind,
            co::CobId::Kind::kOther);
}

TEST(CanopenNmt, BuildsCommandFramesAndDecodesThem) {
  EXPECT_EQ(co::nmt_frame(co::NmtCommand::kStart, 5), make_frame(0x000, {0x01, 0x05}));
  EXPECT_EQ(co::nmt_frame(co::NmtCommand::kResetCommunication, 0), make_frame(0x000, {0x82, 0x00}));
  EXPECT_EQ(co::nmt_frame(co::NmtCommand::kEnterPreOperational, 3),
            make_frame(0x000, {0x80, 0x03}));
  const auto r = co::decode_nmt(make_frame(0x000, {0x81, 0x07}));
  ASSERT_TRUE(r.has_value());
  EXPECT_EQ(r->command, co::NmtCommand::kResetNode);
  EXPECT_EQ(r->node, 7);
  EXPECT_FALSE(co::decode_nmt(make_frame(0x000, {0x03, 0x07})).has_value());
  EXPECT_FALSE(co::decode_nmt(make_frame(0x000, {0x01})).has_value());
}

TEST(CanopenHeartbeat, DecodesBootUpAndStates) {
  auto hb = co::decode_heartbeat(make_frame(0x705, {0x00}));
  ASSERT_TRUE(hb.has_value());
  EXPECT_EQ(hb->node, 5);
  EXPECT_TRUE(hb->is_boot_up());
  hb = co::decode_heartbeat(make_frame(0x705, {0x05}));
  ASSERT_TRUE(hb.has_value());
  EXPECT_EQ(hb->state, co::NmtState::kOperational);
  hb = co::decode_heartbeat(make_frame(0x701, {0x7F}));
  ASSERT_TRUE(hb.has_value());
  EXPECT_EQ(hb->state, co::NmtState::kPreOperational);
  EXPECT_EQ(co::decode_heartbeat(make_frame(0x701, {0x84}))->state,
            co::NmtState::kStopped);  // toggle
  EXPECT_FALSE(co::decode_heartbeat(make_frame(0x701, {0x33})).has_value());
  EXPECT_FALSE(co::decode_heartbeat(make_frame(0x701, {})).has_value());
  EXPECT_FALSE(co::decode_heartbeat(make_frame(0x581, {0x05})).has_value());
  EXPECT_EQ(co::heartbeat_frame(5, co::NmtState::kOperational), make_frame(0x705, {0x05}));
}

TEST(CanopenSync, CarriesACounterOnlyWhenConfigured) {
  EXPECT_EQ(co::sync_frame(), make_frame(0x080, {}));
  EXPECT_EQ(co::sync_frame(3), make_frame(0x080, {0x03}));
  EXPECT_EQ(co::next_sync_counter(0, 10), 1);
  EXPECT_EQ(co::next_sync_counter(9, 10), 10);
  EXPECT_EQ(co::next_sync_counter(10, 10), 1);
}

TEST(CanopenSdo, BuildsTheNotesExampleFramesForNode5) {
  EXPECT_EQ(co::sdo_download_u16(5, ds::kControlword, 0, 0x000F),
            frame8(0x605, {0x2B, 0x40, 0x60, 0x00, 0x0F, 0x00, 0x00, 0x00}));
  EXPECT_EQ(co::sdo_upload_request(5, ds::kStatusword, 0),
            frame8(0x605, {0x40, 0x41, 0x60, 0x00, 0x00, 0x00, 0x00, 0x00}));
  EXPECT_EQ(co::sdo_download_u32(5, ds::kTargetPosition, 0, 10000),
            frame8(0x605, {0x23, 0x7A, 0x60, 0x00, 0x10, 0x27, 0x00, 0x00}));
  EXPECT_EQ(co::sdo_download_u8(5, ds::kModesOfOperation, 0, 1),
            frame8(0x605, {0x2F, 0x60, 0x60, 0x00, 0x01, 0x00, 0x00, 0x00}));
  EXPECT_EQ(co::sdo_abort(5, 0x2000, 0, static_cast<std::uint32_t>(co::SdoAbort::kNoObject), true),
            frame8(0x585, {0x80, 0x00, 0x20, 0x00, 0x00, 0x00, 0x02, 0x06}));
  const std::uint8_t three[3] = {1, 2, 3};
  EXPECT_EQ(co::sdo_download_expedited(5, 0x2000, 1, three).data[0], 0x27);
}

TEST(CanopenSdo, DecodesTheNotesExampleReplies) {
  auto m = co::decode_sdo(frame8(0x585, {0x60, 0x40, 0x60, 0x00, 0x00, 0x00, 0x00, 0x00}));
  EXPECT_EQ(m.kind, co::SdoMessage::Kind::kDownloadReply);
  EXPECT_EQ(m.node, 5);
  EXPECT_EQ(m.index, 0x6040);
  m = co::decode_sdo(frame8(0x585, {0x4B, 0x41, 0x60, 0x00, 0x37, 0x02, 0x00, 0x00}));
  ASSERT_EQ(m.kind, co::SdoMessage::Kind::kUploadExpeditedReply);
  EXPECT_EQ(m.index, 0x6041);
  ASSERT_EQ(m.data().size(), 2u);
  const std::uint16_t sw = static_cast<std::uint16_t>(m.data()[0] | (m.data()[1] << 8));
  EXPECT_EQ(sw, 0x0237);
  EXPECT_EQ(ds::decode_state(sw), ds::State::kOperationEnabled);
  m = co::decode_sdo(frame8(0x585, {0x80, 0x00, 0x20, 0x00, 0x00, 0x00, 0x02, 0x06}));
  ASSERT_EQ(m.kind, co::SdoMessage::Kind::kAbort);
  EXPECT_EQ(m.abort_code, 0x06020000u);
  EXPECT_STREQ(co::sdo_abort_meaning(m.abort_code),
               "object does not exist in the object dictionary");
}

TEST(CanopenSdo, DecodesRequestsOnTheServerSide) {
  auto m = co::decode_sdo(frame8(0x605, {0x23, 0x7A, 0x60, 0x00, 0x10, 0x27, 0x00, 0x00}));
  ASSERT_EQ(m.kind, co::SdoMessage::Kind::kDownloadExpedited);
  EXPECT_EQ(m.index, 0x607A);
  ASSERT_EQ(m.data().size(), 4u);
  EXPECT_EQ(m.data()[0], 0x10);
  EXPECT_EQ(m.data()[1], 0x27);
  m = co::decode_sdo(frame8(0x605, {0x40, 0x41, 0x60, 0x00, 0x00, 0x00, 0x00, 0x00}));
  EXPECT_EQ(m.kind, co::SdoMessage::Kind::kUploadRequest);
  m = co::decode_sdo(frame8(0x602, {0x70, 0, 0, 0, 0, 0, 0, 0}));
  EXPECT_EQ(m.kind, co::SdoMessage::Kind::kUploadSegmentRequest);
  EXPECT_TRUE(m.toggle);
  m = co::decode_sdo(frame8(0x602, {0x13, 0x73, 0x74, 0x72, 0x69, 0x6E, 0x67, 0x00}));
  ASSERT_EQ(m.kind, co::SdoMessage::Kind::kDownloadSegment);
  EXPECT_TRUE(m.toggle);
  EXPECT_TRUE(m.last);
  EXPECT_EQ(std::string(m.data().begin(), m.data().end()), "string");
}

TEST(CanopenSdo, AcceptsAShortExpeditedReply) {
  // UNSIGNED8 reply without the padding bytes (python canopen issue #5), DLC 5.
  const Frame f = make_frame(0x582, {0x4F, 0x00, 0x14, 0x02, 0xFE});
  const auto m = co::decode_sdo(f);
  ASSERT_EQ(m.kind, co::SdoMessage::Kind::kUploadExpeditedReply);
  ASSERT_EQ(m.data().size(), 1u);
  EXPECT_EQ(m.data()[0], 0xFE);
  // Size not indicated: all four data bytes are returned.
  const auto u = co::decode_sdo(frame8(0x582, {0x42, 0x00, 0x14, 0x02, 0xFE, 0x00, 0x00, 0x00}));
  ASSERT_EQ(u.kind, co::SdoMessage::Kind::kUploadExpeditedReply);
  EXPECT_FALSE(u.size_indicated);
  EXPECT_EQ(u.data().size(), 4u);
}

TEST(CanopenSdo, RejectsMalformedFrames) {
  EXPECT_EQ(co::decode_sdo(make_frame(0x585, {0x4B, 0x41, 0x60, 0x00, 0x37})).kind,
            co::SdoMessage::Kind::kInvalid);  // says 2 bytes, carries 1
  EXPECT_EQ(co::decode_sdo(make_frame(0x585, {0x80, 0x00, 0x20, 0x00})).kind,
            co::SdoMessage::Kind::kInvalid);  // abort without its code
  EXPECT_EQ(co::decode_sdo(frame8(0x585, {0xE0, 0, 0, 0, 0, 0, 0, 0})).kind,
            co::SdoMessage::Kind::kInvalid);
  EXPECT_EQ(co::decode_sdo(frame8(0x485, {0x60, 0, 0, 0, 0, 0, 0, 0})).kind,
            co::SdoMessage::Kind::kInvalid);
}

TEST(CanopenSdoClient, ExpeditedUploadAndDownloadFollowTheTrace) {
  co::SdoClientTransfer t;
  std::array<std::uint8_t, 8> buf{};
  EXPECT_EQ(t.start_upload(2, 0x1018, 1, buf),
            frame8(0x602, {0x40, 0x18, 0x10, 0x01, 0x00, 0x00, 0x00, 0x00}));
  auto s = t.on_frame(frame8(0x582, {0x43, 0x18, 0x10, 0x01, 0x04, 0x00, 0x00, 0x00}));
  ASSERT_EQ(s.action, co::SdoStep::Action::kDone);
  ASSERT_EQ(t.size(), 4u);
  EXPECT_EQ(buf[0], 4);
  EXPECT_FALSE(t.active());

  const std::uint8_t hb[2] = {0xA0, 0x0F};  // 4000 ms
  EXPECT_EQ(t.start_download(2, 0x1017, 0, hb),
            frame8(0x602, {0x2B, 0x17, 0x10, 0x00, 0xA0, 0x0F, 0x00, 0x00}));
  s = t.on_frame(frame8(0x582, {0x60, 0x17, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00}));
  EXPECT_EQ(s.action, co::SdoStep::Action::kDone);
}

TEST(CanopenSdoClient, SegmentedUploadFollowsTheTrace) {
  co::SdoClientTransfer t;
  std::array<std::uint8_t, 64> buf{};
  EXPECT_EQ(t.start_upload(2, 0x1008, 0, buf),
            frame8(0x602, {0x40, 0x08, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00}));
  const std::vector<std::pair<Frame, Frame>> trace = {
      {frame8(0x582, {0x41, 0x08, 0x10, 0x00, 0x1A, 0x00, 0x00, 0x00}),
       frame8(0x602, {0x60, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00})},
      {frame8(0x582, {0x00, 0x54, 0x69, 0x6E, 0x79, 0x20, 0x4E, 0x6F}),
       frame8(0x602, {0x70, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00})},
      {frame8(0x582, {0x10, 0x64, 0x65, 0x20, 0x2D, 0x20, 0x4D, 0x65}),
       frame8(0x602, {0x60, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00})},
      {frame8(0x582, {0x00, 0x67, 0x61, 0x20, 0x44, 0x6F, 0x6D, 0x61}),
       frame8(0x602, {0x70, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00})},
  };
  for (const auto& [reply, request] : trace) {
    const auto s = t.on_frame(reply);
    ASSERT_EQ(s.action, co::SdoStep::Action::kSend);
    EXPECT_EQ(s.frame, request);
  }
  const auto s = t.on_frame(frame8(0x582, {0x15, 0x69, 0x6E, 0x73, 0x20, 0x21, 0x00, 0x00}));
  ASSERT_EQ(s.action, co::SdoStep::Action::kDone);
  EXPECT_EQ(std::string(buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(t.size())),
            "Tiny Node - Mega Domains !");
}

TEST(CanopenSdoClient, SegmentedDownloadFollowsTheTrace) {
  co::SdoClientTransfer t;
  const std::string text = "A long string";
  const std::span<const std::uint8_t> data(reinterpret_cast<const std::uint8_t*>(text.data()),
                                           text.size());
  EXPECT_EQ(t.start_download(2, 0x2000, 0, data),
            frame8(0x602, {0x21, 0x00, 0x20, 0x00, 0x0D, 0x00, 0x00, 0x00}));
  auto s = t.on_frame(frame8(0x582, {0x60, 0x00, 0x20, 0x00, 0x00, 0x00, 0x00, 0x00}));
  ASSERT_EQ(s.action, co::SdoStep::Action::kSend);
  EXPECT_EQ(s.frame, frame8(0x602, {0x00, 0x41, 0x20, 0x6C, 0x6F, 0x6E, 0x67, 0x20}));
  s = t.on_frame(frame8(0x582, {0x20, 0x00, 0x20, 0x00, 0x00, 0x00, 0x00, 0x00}));
  ASSERT_EQ(s.action, co::SdoStep::Action::kSend);
  EXPECT_EQ(s.frame, frame8(0x602, {0x13, 0x73, 0x74, 0x72, 0x69, 0x6E, 0x67, 0x00}));
  s = t.on_frame(frame8(0x582, {0x30, 0x00, 0x20, 0x00, 0x00, 0x00, 0x00, 0x00}));
  EXPECT_EQ(s.action, co::SdoStep::Action::kDone);
}

TEST(CanopenSdoClient, ReportsAServerAbortWithItsMeaning) {
  co::SdoClientTransfer t;
  std::array<std::uint8_t, 4> buf{};
  (void)t.start_upload(2, 0x1018, 1, buf);
  const auto s = t.on_frame(frame8(0x582, {0x80, 0x18, 0x10, 0x01, 0x11, 0x00, 0x09, 0x06}));
  ASSERT_EQ(s.action, co::SdoStep::Action::kAborted);
  EXPECT_EQ(s.abort_code, 0x06090011u);
  EXPECT_STREQ(co::sdo_abort_meaning(s.abort_code), "sub-index does not exist");
  EXPECT_FALSE(t.active());
}

TEST(CanopenSdoClient, AbortsOnAToggleErrorAndOnOverflow) {
  co::SdoClientTransfer t;
  std::array<std::uint8_t, 64> buf{};
  (void)t.start_upload(2, 0x1008, 0, buf);
  (void)t.on_frame(frame8(0x582, {0x41, 0x08, 0x10, 0x00, 0x1A, 0x00, 0x00, 0x00}));
  // The server repeats toggle 1 where 0 is expected.
  auto s = t.on_frame(frame8(0x582, {0x10, 0x54, 0x69, 0x6E, 0x79, 0x20, 0x4E, 0x6F}));
  ASSERT_EQ(s.action, co::SdoStep::Action::kFailed);
  EXPECT_EQ(s.frame, frame8(0x602, {0x80, 0x08, 0x10, 0x00, 0x00, 0x00, 0x03, 0x05}));

  std::array<std::uint8_t, 8> small{};
  (void)t.start_upload(2, 0x1008, 0, small);
  s = t.on_frame(frame8(0x582, {0x41, 0x08, 0x10, 0x00, 0x1A, 0x00, 0x00, 0x00}));
  ASSERT_EQ(s.action, co::SdoStep::Action::kFailed);
  EXPECT_EQ(s.abort_code, 0x05040005u);
}

TEST(CanopenSdoClient, IgnoresFramesForOtherNodesAndLateReplies) {
  co::SdoClientTransfer t;
  std::array<std::uint8_t, 4> buf{};
  (void)t.start_upload(2, 0x1018, 1, buf);
  EXPECT_EQ(t.on_frame(frame8(0x583, {0x43, 0x18, 0x10, 0x01, 4, 0, 0, 0})).action,
            co::SdoStep::Action::kIgnored);
  EXPECT_EQ(t.on_frame(frame8(0x582, {0x43, 0x17, 0x10, 0x00, 4, 0, 0, 0})).action,
            co::SdoStep::Action::kIgnored);
  EXPECT_EQ(t.on_frame(make_frame(0x702, {0x05})).action, co::SdoStep::Action::kIgnored);
  EXPECT_TRUE(t.active());
  EXPECT_EQ(t.abort(), frame8(0x602, {0x80, 0x18, 0x10, 0x01, 0x00, 0x00, 0x04, 0x05}));
  EXPECT_FALSE(t.active());
}

TEST(CanopenEmcy, DecodesCodeRegisterAndMeaning) {
  const auto e = co::decode_emcy(frame8(0x083, {0x11, 0x86, 0x21, 0x01, 0x02, 0x03, 0x04, 0x05}));
  ASSERT_TRUE(e.has_value());
  EXPECT_EQ(e->node, 3);
  EXPECT_EQ(e->error_code, 0x8611);
  EXPECT_EQ(e->error_register, 0x21);
  EXPECT_EQ(e->manufacturer[0], 0x01);
  EXPECT_EQ(e->manufacturer[4], 0x05);
  EXPECT_STREQ(co::emcy_code_meaning(0x8611), "following error");
  EXPECT_EQ(co::describe_emcy(*e),
            "node 3: 0x8611 following error (register: generic, device profile)");
  EXPECT_EQ(co::emcy_frame(*e), frame8(0x083, {0x11, 0x86, 0x21, 0x01, 0x02, 0x03, 0x04, 0x05}));
}

TEST(CanopenEmcy, ClassifiesCodesByTheirHighBits) {
  EXPECT_STREQ(co::emcy_code_class(0x2310), "current");
  EXPECT_STREQ(co::emcy_code_class(0x3210), "voltage");
  EXPECT_STREQ(co::emcy_code_class(0x4210), "temperature");
  EXPECT_STREQ(co::emcy_code_meaning(0x4310), "temperature");
  EXPECT_STREQ(co::emcy_code_meaning(0x8120), "CAN in error passive mode");
  EXPECT_STREQ(co::emcy_code_meaning(0x8130), "life guard or heartbeat error");
  EXPECT_STREQ(co::emcy_code_meaning(0x7121), "motor blocked");
  EXPECT_STREQ(co::emcy_code_class(0x8150), "communication");
  EXPECT_STREQ(co::emcy_code_class(0xFF01), "device specific");
  const auto reset = co::decode_emcy(frame8(0x085, {0, 0, 0, 0, 0, 0, 0, 0}));
  ASSERT_TRUE(reset.has_value());
  EXPECT_TRUE(reset->is_reset());
  EXPECT_EQ(co::describe_error_register(0x0C), "voltage, temperature");
  EXPECT_FALSE(co::decode_emcy(make_frame(0x080, {0, 0})).has_value());  // SYNC, not EMCY
  EXPECT_FALSE(co::decode_emcy(make_frame(0x083, {0x11})).has_value());
}

TEST(CanopenPdo, EncodesAndDecodesMappingEntries) {
  EXPECT_EQ(co::pdo_mapping_entry(ds::kControlword, 0, 16), 0x60400010u);
  EXPECT_EQ(co::pdo_mapping_entry(ds::kTargetPosition, 0, 32), 0x607A0020u);
  const auto m = co::decode_pdo_mapping_entry(0x60640020u);
  EXPECT_EQ(m.index, 0x6064);
  EXPECT_EQ(m.sub, 0);
  EXPECT_EQ(m.bits, 32);
}

TEST(Cia402State, DecodesTheNotesStatuswordTable) {
  EXPECT_EQ(ds::decode_state(0x0237), ds::State::kOperationEnabled);
  EXPECT_EQ(ds::decode_state(0x0000), ds::State::kNotReadyToSwitchOn);
  EXPECT_EQ(ds::decode_state(0x0250), ds::State::kSwitchOnDisabled);
  EXPECT_EQ(ds::decode_state(0x0231), ds::State::kReadyToSwitchOn);
  EXPECT_EQ(ds::decode_state(0x0233), ds::State::kSwitchedOn);
  EXPECT_EQ(ds::decode_state(0x0217), ds::State::kQuickStopActive);
  EXPECT_EQ(ds::decode_state(0x021F), ds::State::kFaultReactionActive);
  EXPECT_EQ(ds::decode_state(0x0218), ds::State::kFault);
  EXPECT_EQ(ds::decode_state(0x1637), ds::State::kOperationEnabled);  // + target reached, ack
  EXPECT_EQ(ds::decode_state(0x0001), ds::State::kUnknown);
  for (auto s : {ds::State::kNotReadyToSwitchOn, ds::State::kSwitchOnDisabled,
                 ds::State::kReadyToSwitchOn, ds::State::kSwitchedOn, ds::State::kOperationEnabled,
                 ds::State::kQuickStopActive, ds::State::kFaultReactionActive, ds::State::kFault}) {
    EXPECT_EQ(ds::decode_state(ds::statusword_bits(s)), s) << ds::to_string(s);
  }
}

TEST(Cia402State, WalksUpToOperationEnabledAndBackDown) {
  using ds::Command;
  using ds::State;
  EXPECT_EQ(ds::next_command(State::kSwitchOnDisabled, State::kOperationEnabled),
            Command::kShutdown);
  EXPECT_EQ(ds::next_command(State::kReadyToSwitchOn, State::kOperationEnabled),
            Command::kSwitchOn);
  EXPECT_EQ(ds::next_command(State::kSwitchedOn, State::kOperationEnabled),
            Command::kEnableOperation);
  EXPECT_FALSE(ds::next_command(State::kOperationEnabled, State::kOperationEnabled).has_value());
  EXPECT_EQ(ds::next_command(State::kOperationEnabled, State::kSwitchOnDisabled),
            ds::kDisableOperation);
  EXPECT_EQ(ds::next_command(State::kSwitchedOn, State::kSwitchOnDisabled), Command::kShutdown);
  EXPECT_EQ(ds::next_command(State::kReadyToSwitchOn, State::kSwitchOnDisabled),
            Command::kDisableVoltage);
  EXPECT_EQ(ds::next_command(State::kQuickStopActive, State::kOperationEnabled),
            Command::kDisableVoltage);
  EXPECT_FALSE(ds::next_command(State::kNotReadyToSwitchOn, State::kOperationEnabled).has_value());
  EXPECT_FALSE(ds::next_command(State::kFaultReactionActive, State::kOperationEnabled).has_value());
  EXPECT_FALSE(ds::next_command(State::kSwitchedOn, State::kFault).has_value());
  EXPECT_EQ(ds::controlword(Command::kShutdown), 0x0006);
  EXPECT_EQ(ds::controlword(Command::kSwitchOn), 0x0007);
  EXPECT_EQ(ds::controlword(Command::kEnableOperation), 0x000F);
  EXPECT_EQ(ds::controlword(Command::kQuickStop), 0x0002);
}

TEST(Cia402State, MakesTheFaultResetARisingEdge) {
  using ds::Command;
  using ds::State;
  EXPECT_EQ(ds::next_command(State::kFault, State::kOperationEnabled, 0x000F),
            Command::kFaultReset);
  EXPECT_EQ(ds::next_command(State::kFault, State::kOperationEnabled, 0x0080),
            Command::kDisableVoltage);
}

TEST(Cia402State, EmulatedDriveReachesOperationEnabledByTheHelper) {
  // A minimal drive model: the transitions of the CiA 402 table, applied to decoded commands.
  auto step = [](ds::State s, std::uint16_t cw, std::uint16_t prev) {
    using ds::Command;
    using ds::State;
    const Command c = ds::decode_command(cw);
    if (c == Command::kFaultReset) {
      return (s == State::kFault && !(prev & ds::kCwFaultReset)) ? State::kSwitchOnDisabled : s;
    }
    if (s == State::kFault) return s;
    if (c == Command::kDisableVoltage) return State::kSwitchOnDisabled;
    if (c == Command::kQuickStop) {
      return s == State::kOperationEnabled ? State::kQuickStopActive : State::kSwitchOnDisabled;
    }
    if (c == Command::kShutdown) {
      return (s == State::kSwitchOnDisabled || s == State::kSwitchedOn ||
              s == State::kOperationEnabled)
                 ? State::kReadyToSwitchOn
                 : s;
    }
    if (c == Command::kSwitchOn) {
      return (s == State::kReadyToSwitchOn || s == State::kOperationEnabled) ? State::kSwitchedOn
                                                                             : s;
    }
    return (s == State::kSwitchedOn) ? State::kOperationEnabled : s;
  };
  for (auto start : {ds::State::kFault, ds::State::kSwitchOnDisabled, ds::State::kQuickStopActive,
                     ds::State::kSwitchedOn}) {
    ds::State s = start;
    std::uint16_t last = 0x0080;
    int steps = 0;
    while (auto cmd = ds::next_command(s, ds::State::kOperationEnabled, last)) {
      const std::uint16_t cw = ds::controlword(*cmd);
      s = step(s, cw, last);
      last = cw;
      ASSERT_LT(++steps, 10) << ds::to_string(start);
    }
    EXPECT_EQ(s, ds::State::kOperationEnabled) << ds::to_string(start);
    while (auto cmd = ds::next_command(s, ds::State::kSwitchOnDisabled, last)) {
      const std::uint16_t cw = ds::controlword(*cmd);
      s = step(s, cw, last);
      last = cw;
      ASSERT_LT(++steps, 20);
    }
    EXPECT_EQ(s, ds::State::kSwitchOnDisabled);
  }
}

TEST(Cia402Command, DecodesControlwordsByTheProfileMasks) {
  EXPECT_EQ(ds::decode_command(0x0006), ds::Command::kShutdown);
  EXPECT_EQ(ds::decode_command(0x000E), ds::Command::kShutdown);
  EXPECT_EQ(ds::decode_command(0x0007), ds::Command::kSwitchOn);
  EXPECT_EQ(ds::decode_command(0x000F), ds::Command::kEnableOperation);
  EXPECT_EQ(ds::decode_command(0x003F),
            ds::Command::kEnableOperation);  // + new set-point, immediate
  EXPECT_EQ(ds::decode_command(0x0000), ds::Command::kDisableVoltage);
  EXPECT_EQ(ds::decode_command(0x000D), ds::Command::kDisableVoltage);
  EXPECT_EQ(ds::decode_command(0x0002), ds::Command::kQuickStop);
  EXPECT_EQ(ds::decode_command(0x000B), ds::Command::kQuickStop);
  EXPECT_EQ(ds::decode_command(0x0080), ds::Command::kFaultReset);
}

TEST(Cia402Mode, ChecksSupportedModesByBit) {
  const std::uint32_t supported = (1u << 0) | (1u << 7);  // PP and CSP
  EXPECT_TRUE(ds::mode_supported(supported, ds::Mode::kProfilePosition));
  EXPECT_TRUE(ds::mode_supported(supported, ds::Mode::kCyclicSyncPosition));
  EXPECT_FALSE(ds::mode_supported(supported, ds::Mode::kHoming));
  EXPECT_EQ(static_cast<int>(ds::Mode::kCyclicSyncPosition), 8);
}
