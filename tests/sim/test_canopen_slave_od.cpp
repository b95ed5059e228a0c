// The device-side CiA 301 objects the emulated drives are built on: the object dictionary
// (drivers/canopen/slave_od.hpp: lookups with the SDO abort code a server answers, signed values,
// the two resets, the error register an emergency code sets) and the SDO server over it
// (slave_sdo.hpp), fed hand-written request frames.
#include <gtest/gtest.h>

#include <algorithm>
#include <vector>

#include "contourd/drivers/canopen/canopen.hpp"
#include "contourd/drivers/canopen/sdo.hpp"
#include "contourd/drivers/canopen/slave_od.hpp"
#include "contourd/drivers/canopen/slave_sdo.hpp"

namespace {

namespace co = contourd::drivers::canopen;
using co::OdAccess;

co::ObjectDictionary sample() {
  co::ObjectDictionary od;
  od.add(0x6060, 0, 1, OdAccess::kRw, 8, true, true);
  od.add(0x1017, 0, 2, OdAccess::kRw, 0);
  od.add(0x1000, 0, 4, OdAccess::kConst, 0x00020192);
  od.add(0x607D, 1, 4, OdAccess::kRw, static_cast<std::uint32_t>(-1000), false, true);
  od.add(0x6041, 0, 2, OdAccess::kRo, 0x0240);
  od.sort();
  return od;
}

TEST(CanopenSlaveOd, LookupsAnswerWithTheAbortCodeOfWhatIsMissing) {
  auto od = sample();
  std::uint32_t code = 0;
  ASSERT_NE(od.lookup(0x1000, 0, code), nullptr);
  EXPECT_EQ(code, 0u);
  EXPECT_EQ(od.lookup(0x2000, 0, code), nullptr);
  EXPECT_EQ(code, static_cast<std::uint32_t>(co::SdoAbort::kNoObject));
  EXPECT_EQ(od.lookup(0x607D, 2, code), nullptr);
  EXPECT_EQ(code, static_cast<std::uint32_t>(co::SdoAbort::kNoSubIndex));
}

TEST(CanopenSlaveOd, ValuesKeepTheirSizeAndSign) {
  auto od = sample();
  EXPECT_EQ(od.u32(0x1000), 0x00020192u);
  EXPECT_EQ(od.i64(0x607D, 1), -1000);
  od.set(0x6060, 0, 0xFF);
  EXPECT_EQ(od.i64(0x6060), -1);
  EXPECT_EQ(od.u32(0x6060), 0xFFu);
  EXPECT_EQ(od.u32(0x2000), 0u);  // no such entry
  od.set(0x2000, 0, 5);           // ignored
  EXPECT_EQ(od.entry(0x2000, 0), nullptr);
}

TEST(CanopenSlaveOd, ResetsPutWritableEntriesBackToTheirDefaults) {
  auto od = sample();
  od.set(0x1017, 0, 100);
  od.set(0x6060, 0, 1);
  od.set(0x6041, 0, 0x0237);  // read-only: the device's own value, kept
  od.reset(true);             // communication only
  EXPECT_EQ(od.u32(0x1017), 0u);
  EXPECT_EQ(od.u32(0x6060), 1u);
  od.reset(false);
  EXPECT_EQ(od.u32(0x6060), 8u);
  EXPECT_EQ(od.u32(0x6041), 0x0237u);
}

TEST(CanopenSlaveOd, EmergencyCodesSetTheGenericBitAndTheirClass) {
  EXPECT_EQ(co::emcy_error_register(0x8611), co::kErrRegGeneric | co::kErrRegDeviceProfile);
  EXPECT_EQ(co::emcy_error_register(0x8130), co::kErrRegGeneric | co::kErrRegCommunication);
  EXPECT_EQ(co::emcy_error_register(0x8210), co::kErrRegGeneric | co::kErrRegCommunication);
  EXPECT_EQ(co::emcy_error_register(0x2310), co::kErrRegGeneric | co::kErrRegCurrent);
  EXPECT_EQ(co::emcy_error_register(0x3210), co::kErrRegGeneric | co::kErrRegVoltage);
  EXPECT_EQ(co::emcy_error_register(0x4210), co::kErrRegGeneric | co::kErrRegTemperature);
  EXPECT_EQ(co::emcy_error_register(0xFF00), co::kErrRegGeneric | co::kErrRegManufacturer);
  EXPECT_EQ(co::emcy_error_register(0x5000), co::kErrRegGeneric);
}

using Bytes = std::vector<std::uint8_t>;

contourd::drivers::can::Frame request(const Bytes& b) {
  contourd::drivers::can::Frame f;
  f.id = 0x605;
  f.len = static_cast<std::uint8_t>(b.size());
  std::copy(b.begin(), b.end(), f.data.begin());
  return f;
}

struct SdoFixture {
  co::ObjectDictionary od = sample();
  co::SdoServer server;
  std::vector<std::uint32_t> written;
  co::SdoServer::Hooks hooks;
  std::vector<contourd::drivers::can::Frame> out;
  SdoFixture() {
    od.add(0x1008, 0, 0, OdAccess::kConst, 0, false, false, "emulated drive");
    od.sort();
    hooks.write = [this](co::OdEntry& e, std::uint32_t v) -> std::uint32_t {
      if (v == 0xDEAD) return static_cast<std::uint32_t>(co::SdoAbort::kInvalidValue);
      e.value = v;
      written.push_back(v);
      return 0;
    };
  }
  Bytes serve(const Bytes& b, co::SdoServer::Outcome expected) {
    out.clear();
    EXPECT_EQ(server.serve(5, od, request(b), out, hooks), expected);
    if (out.size() != 1) return {};
    EXPECT_EQ(out[0].id, 0x585u);
    return Bytes(out[0].data.begin(), out[0].data.begin() + out[0].len);
  }
};

using O = co::SdoServer::Outcome;

TEST(CanopenSlaveSdo, AnswersExpeditedUploadsAndDownloads) {
  SdoFixture t;
  // Upload 0x1000: 43 00 10 00 92 01 02 00.
  EXPECT_EQ(t.serve({0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0}, O::kAnswered),
            (Bytes{0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00}));
  // Download 0x1017 = 100 ms (2B 17 10 00 64 00 00 00), confirmed with 60 17 10 00.
  EXPECT_EQ(t.serve({0x2B, 0x17, 0x10, 0x00, 0x64, 0x00, 0, 0}, O::kAnswered),
            (Bytes{0x60, 0x17, 0x10, 0x00, 0, 0, 0, 0}));
  EXPECT_EQ(t.od.u32(0x1017), 100u);
  // The device's refusal goes out as its abort code (0x06090030).
  EXPECT_EQ(t.serve({0x2B, 0x17, 0x10, 0x00, 0xAD, 0xDE, 0, 0}, O::kAborted),
            (Bytes{0x80, 0x17, 0x10, 0x00, 0x30, 0x00, 0x09, 0x06}));
}

TEST(CanopenSlaveSdo, UploadsAStringInToggledSegments) {
  SdoFixture t;
  // Initiate: 41 08 10 00, size 14.
  EXPECT_EQ(t.serve({0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0}, O::kAnswered),
            (Bytes{0x41, 0x08, 0x10, 0x00, 14, 0, 0, 0}));
  EXPECT_EQ(t.serve({0x60, 0, 0, 0, 0, 0, 0, 0}, O::kAnswered),
            (Bytes{0x00, 'e', 'm', 'u', 'l', 'a', 't', 'e'}));
  // The same toggle again: 0x05030000.
  EXPECT_EQ(t.serve({0x60, 0, 0, 0, 0, 0, 0, 0}, O::kAborted),
            (Bytes{0x80, 0x08, 0x10, 0x00, 0x00, 0x00, 0x03, 0x05}));
  t.serve({0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0}, O::kAnswered);
  t.serve({0x60, 0, 0, 0, 0, 0, 0, 0}, O::kAnswered);
  // Last segment: toggle 1, 7 - 7 = 0 bytes unused, c = 1: 0x11.
  EXPECT_EQ(t.serve({0x70, 0, 0, 0, 0, 0, 0, 0}, O::kAnswered),
            (Bytes{0x11, 'd', ' ', 'd', 'r', 'i', 'v', 'e'}));
}

TEST(CanopenSlaveSdo, RefusesWhatAServerDoesNotTake) {
  SdoFixture t;
  // No object 0x2000: 0x06020000; no sub-index 0x607D:02: 0x06090011.
  EXPECT_EQ(t.serve({0x40, 0x00, 0x20, 0x00, 0, 0, 0, 0}, O::kAborted),
            (Bytes{0x80, 0x00, 0x20, 0x00, 0x00, 0x00, 0x02, 0x06}));
  EXPECT_EQ(t.serve({0x40, 0x7D, 0x60, 0x02, 0, 0, 0, 0}, O::kAborted),
            (Bytes{0x80, 0x7D, 0x60, 0x02, 0x11, 0x00, 0x09, 0x06}));
  // Write to the read-only statusword: 0x06010002; wrong size to 0x1017 (4 bytes): 0x06070010.
  EXPECT_EQ(t.serve({0x2B, 0x41, 0x60, 0x00, 0, 0, 0, 0}, O::kAborted),
            (Bytes{0x80, 0x41, 0x60, 0x00, 0x02, 0x00, 0x01, 0x06}));
  EXPECT_EQ(t.serve({0x23, 0x17, 0x10, 0x00, 0, 0, 0, 0}, O::kAborted),
            (Bytes{0x80, 0x17, 0x10, 0x00, 0x10, 0x00, 0x07, 0x06}));
  // Block upload (0xA0): invalid command 0x05040001; a segment with no transfer: the same.
  EXPECT_EQ(t.serve({0xA0, 0x00, 0x10, 0x00, 0, 0, 0, 0}, O::kAborted),
            (Bytes{0x80, 0x00, 0x10, 0x00, 0x01, 0x00, 0x04, 0x05}));
  EXPECT_EQ(t.serve({0x60, 0, 0, 0, 0, 0, 0, 0}, O::kAborted).at(7), 0x05);
  // A 7-byte frame is no SDO.
  t.serve({0x40, 0x00, 0x10, 0x00, 0, 0, 0}, O::kIgnored);
  EXPECT_TRUE(t.out.empty());
  EXPECT_TRUE(t.written.empty());
}

}  // namespace
