// The device-side object dictionary (drivers/canopen/slave_od.hpp) the emulated drives are built
// on: lookups with the SDO abort code a server answers, signed values, the two resets, and the
// error register an emergency code sets.
#include <gtest/gtest.h>

#include "contourd/drivers/canopen/canopen.hpp"
#include "contourd/drivers/canopen/sdo.hpp"
#include "contourd/drivers/canopen/slave_od.hpp"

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
  od.reset(true);              // communication only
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

}  // namespace
