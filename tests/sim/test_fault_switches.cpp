// The fault-switch language on its own: every switch sim/README.md lists parses into the command
// the serving thread runs, and bad lines are refused with their reason (no cell, no ptys).
#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "contourd/drivers/dynamixel/protocol.hpp"
#include "fault_switches.hpp"

namespace {

using contourd::sim::EmulatedDrive;
using contourd::sim::detail::FaultCommand;
using contourd::sim::detail::FaultError;
using contourd::sim::detail::FaultSwitch;
using contourd::sim::detail::FaultTargets;
using contourd::sim::detail::parse_fault;
namespace dxl = contourd::drivers::dynamixel;

/// A cell with everything: both serial lines, a bus with drives 1-5 and the ATI box.
FaultTargets everything() {
  FaultTargets t;
  t.arm_line = t.force_line = t.can_bus = t.canopen = t.ati = true;
  for (std::uint8_t n = 1; n <= 5; ++n) {
    EmulatedDrive d;
    d.node_id = n;
    t.can_drives.push_back(d);
  }
  t.hangup_default_s = 0.5;
  return t;
}

struct Accepted {
  const char* line;
  FaultCommand expected;
};

FaultCommand cmd(FaultSwitch what, bool on = false, double value = 0.0, std::uint8_t id = 0,
                 std::uint32_t code = 0, std::array<double, 3> offset_n = {}) {
  FaultCommand c;
  c.what = what;
  c.on = on;
  c.value = value;
  c.id = id;
  c.code = code;
  c.offset_n = offset_n;
  return c;
}

void expect_same(const FaultCommand& got, const FaultCommand& want, const std::string& line) {
  SCOPED_TRACE(line);
  EXPECT_EQ(got.what, want.what);
  EXPECT_EQ(got.on, want.on);
  EXPECT_DOUBLE_EQ(got.value, want.value);
  EXPECT_EQ(got.id, want.id);
  EXPECT_EQ(got.code, want.code);
  for (std::size_t i = 0; i < 3; ++i) EXPECT_DOUBLE_EQ(got.offset_n[i], want.offset_n[i]);
}

TEST(FaultSwitches, EverySwitchTheReadmeListsParsesIntoItsCommand) {
  using S = FaultSwitch;
  const std::vector<Accepted> table{
      {"arm-drop=0.25", cmd(S::kArmDrop, false, 0.25)},
      {"arm-drop=", cmd(S::kArmDrop, false, 0.0)},
      {"force-drop=1", cmd(S::kForceDrop, false, 1.0)},
      {"arm-corrupt=0.5", cmd(S::kArmCorrupt, false, 0.5)},
      {"force-corrupt=0", cmd(S::kForceCorrupt, false, 0.0)},
      {"arm-silent", cmd(S::kArmSilent, true)},
      {"arm-silent=on", cmd(S::kArmSilent, true)},
      {"arm-silent=off", cmd(S::kArmSilent, false)},
      {"arm-silent=3", cmd(S::kServoSilent, false, 0.0, 3)},
      {"arm-silent=1", cmd(S::kServoSilent, false, 0.0, 1)},  // an ID here, not "on"
      {"arm-hangup", cmd(S::kArmHangup, false, 0.5)},
      {"arm-hangup=2", cmd(S::kArmHangup, false, 2.0)},
      {"force-hangup=0", cmd(S::kForceHangup, false, 0.0)},
      {"servo-error=2:overload", cmd(S::kServoError, false, 0.0, 2, dxl::kHwOverload)},
      {"servo-error=2:overheating", cmd(S::kServoError, false, 0.0, 2, dxl::kHwOverheating)},
      {"servo-error=2:voltage", cmd(S::kServoError, false, 0.0, 2, dxl::kHwInputVoltage)},
      {"servo-error=2:encoder", cmd(S::kServoError, false, 0.0, 2, dxl::kHwMotorEncoder)},
      {"servo-error=2:shock", cmd(S::kServoError, false, 0.0, 2, dxl::kHwElectricalShock)},
      {"servo-status-error=4:7", cmd(S::kServoStatusError, false, 0.0, 4, 7)},
      {"servo-status-error=4:0", cmd(S::kServoStatusError, false, 0.0, 4, 0)},
      {"force-silent", cmd(S::kForceSilent, true)},
      {"force-silent=1", cmd(S::kForceSilent, true)},
      {"force-silent=0", cmd(S::kForceSilent, false)},
      {"force-stream-stop=on", cmd(S::kForceStreamStop, true)},
      {"force-stream-stop=off", cmd(S::kForceStreamStop, false)},
      {"force-offset=0,0,400", cmd(S::kForceOffset, false, 0, 0, 0, {0, 0, 400})},
      {"force-offset=1.5,-2,3", cmd(S::kForceOffset, false, 0, 0, 0, {1.5, -2, 3})},
      {"clear", cmd(S::kClear)},
      {"  clear \r\n", cmd(S::kClear)},
      {"can-heartbeat-stop=3", cmd(S::kCanHeartbeatStop, false, 0.0, 3)},
      {"can-heartbeat-stop=off", cmd(S::kCanHeartbeatResume)},
      {"can-drive-fault=1:0x8611", cmd(S::kCanDriveFault, false, 0.0, 1, 0x8611)},
      {"can-drive-fault=5:33297", cmd(S::kCanDriveFault, false, 0.0, 5, 33297)},
      {"can-bus-off", cmd(S::kCanBusOff, false, 1.0)},
      {"can-bus-off=0.2", cmd(S::kCanBusOff, false, 0.2)},
      {"can-drop=0.1", cmd(S::kCanDrop, false, 0.1)},
      {"can-boot-late=2:1.5", cmd(S::kCanBootLate, false, 1.5, 2)},
      {"can-silent=4", cmd(S::kCanSilent, false, 0.0, 4)},
      {"can-silent=off", cmd(S::kCanSilentAll, false)},
      {"can-silent=on", cmd(S::kCanSilentAll, true)},
      {"can-silent=all", cmd(S::kCanSilentAll, true)},
      {"ati-silent", cmd(S::kAtiSilent, true)},
      {"ati-silent=off", cmd(S::kAtiSilent, false)},
      {"ati-status=0x0101", cmd(S::kAtiStatus, false, 0.0, 0, 0x0101)},
      {"ati-status=0", cmd(S::kAtiStatus, false, 0.0, 0, 0)},
      {"ati-offset=1,2,3", cmd(S::kAtiOffset, false, 0, 0, 0, {1, 2, 3})},
  };
  const auto t = everything();
  for (const auto& row : table) {
    try {
      expect_same(parse_fault(row.line, t), row.expected, row.line);
    } catch (const FaultError& e) {
      ADD_FAILURE() << row.line << " refused: " << e.what();
    }
  }
}

struct Refused {
  const char* line;
  const char* reason;  // a part of the message
};

std::string refusal(const std::string& line, const FaultTargets& t) {
  try {
    (void)parse_fault(line, t);
  } catch (const FaultError& e) {
    return e.what();
  }
  return "accepted";
}

TEST(FaultSwitches, BadLinesAreRefusedWithTheirReason) {
  const std::vector<Refused> table{
      {"melt", "unknown fault switch 'melt' (arm-drop,"},
      {"", "unknown fault switch ''"},
      {"arm-drop=2", "fault arm-drop: probability must be 0..1, not 2"},
      {"arm-drop=-0.1", "probability must be 0..1"},
      {"force-corrupt=lots", "fault force-corrupt: not a number: 'lots'"},
      {"arm-drop=nan", "not a number: 'nan'"},
      {"arm-silent=300", "fault arm-silent: servo ID must be 0..252, not 300"},
      {"arm-silent=1.5", "servo ID must be 0..252"},
      {"arm-hangup=-1", "fault arm-hangup: seconds must be >= 0"},
      {"servo-error=3", "fault servo-error: expected ID:VALUE, not '3'"},
      {"servo-error=3:melting", "unknown hardware error 'melting'"},
      {"servo-error=300:overload", "servo ID must be 0..252"},
      {"servo-status-error=1:128", "fault servo-status-error: error number 0..127"},
      {"force-silent=maybe", "fault force-silent: expected on or off, not 'maybe'"},
      {"force-offset=1,2", "fault force-offset: expected FX,FY,FZ (N)"},
      {"force-offset=1,2,3,4", "expected FX,FY,FZ (N)"},
      {"force-offset=1,x,3", "not a number: 'x'"},
      {"can-melt=1", "unknown fault switch 'can-melt' (can-heartbeat-stop,"},
      {"can-silent=9", "fault can-silent: no node 9 on the bus (nodes 1-5)"},
      {"can-silent=0", "fault can-silent: node ID must be 1..127, not 0"},
      {"can-heartbeat-stop=on", "fault can-heartbeat-stop: not a number: 'on'"},
      {"can-drive-fault=1", "fault can-drive-fault: expected N:CODE, not '1'"},
      {"can-boot-late=1", "fault can-boot-late: expected N:SECONDS, not '1'"},
      {"can-drive-fault=1:0", "code 0x0000 means no error"},
      {"can-drive-fault=1:0x10000", "expected a number 0..0xFFFF (hex 0x... or decimal), not"},
      {"can-drive-fault=1:-1", "expected a number 0..0xFFFF"},
      {"can-bus-off=0", "fault can-bus-off: seconds must be > 0 (and at most 3600), not 0"},
      {"can-bus-off=4000", "seconds must be > 0 (and at most 3600)"},
      {"can-boot-late=1:3601", "fault can-boot-late: seconds must be 0..3600, not 3601"},
      {"ati-status=0x1FFFF", "fault ati-status: expected a number 0..0xFFFF"},
      {"ati-offset=1", "fault ati-offset: expected FX,FY,FZ (N)"},
  };
  const auto t = everything();
  for (const auto& row : table) {
    const std::string got = refusal(row.line, t);
    EXPECT_NE(got.find(row.reason), std::string::npos) << row.line << " -> " << got;
  }
}

TEST(FaultSwitches, SwitchesForDevicesTheCellDoesNotRunAreRefused) {
  auto refused = [](const std::string& line, const FaultTargets& t, const std::string& reason) {
    return refusal(line, t).find(reason) != std::string::npos;
  };
  FaultTargets serial_only;
  serial_only.arm_line = true;
  EXPECT_TRUE(
      refused("force-hangup", serial_only, "fault force-hangup: that emulator is not running"));
  EXPECT_TRUE(refused("can-drop=0.1", serial_only, "fault can-drop: no CAN bus is emulated"));
  EXPECT_TRUE(refused("ati-silent", serial_only, "no CAN bus is emulated"));

  FaultTargets bus_without_nodes;
  bus_without_nodes.can_bus = true;
  EXPECT_TRUE(
      refused("ati-silent", bus_without_nodes, "fault ati-silent: no ATI box is on the bus"));
  EXPECT_TRUE(refused("can-silent=1", bus_without_nodes,
                      "fault can-silent: no CANopen drives are on the bus"));
  EXPECT_EQ(refusal("can-bus-off=1", bus_without_nodes), "accepted");
  // Switches for the serial devices' servers apply whether or not their line runs.
  EXPECT_EQ(refusal("arm-drop=0.5", bus_without_nodes), "accepted");
}

TEST(FaultSwitches, NodeListsRunsAsARangeAndOthersAsAList) {
  std::vector<EmulatedDrive> drives(3);
  drives[0].node_id = 11;
  drives[1].node_id = 12;
  drives[2].node_id = 13;
  EXPECT_EQ(contourd::sim::node_list(drives), "11-13");
  drives[2].node_id = 15;
  EXPECT_EQ(contourd::sim::node_list(drives), "11,12,15");
  EXPECT_EQ(contourd::sim::node_list(std::span(drives).first(1)), "11");
}

}  // namespace
