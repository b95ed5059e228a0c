// The CAN side of the emulated cell: the CiA 402 drives and the ATI box as pure
// "frames in -> frames out" servers, fed hand-written frames worked out from CiA 301 / CiA 402
// and ATI's manual (docs/protocols.md; byte values in the comments), not by our encoders; then
// the bus hub, the world and the fault switches through CellEmulator over the Unix socket.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <signal.h>
#include <stdlib.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <mutex>
#include <numbers>
#include <optional>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "../support/process.hpp"
#include "contourd/drivers/io_executor.hpp"
#include "contourd/drivers/manual_clock.hpp"
#include "contourd/emulators/emulator.hpp"
#include "contourd/part/part.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "emulate_can.hpp"

namespace fs = std::filesystem;
using contourd::drivers::can::Frame;
using contourd::sim::detail::AtiServer;
using contourd::sim::detail::CanopenServer;
using State = contourd::drivers::cia402::State;
using Strings = std::vector<std::string>;
using namespace std::chrono_literals;

namespace {

/// "581: 43 00 10 00 92 01 02 00" (the data bytes the frame carries).
std::string str(const Frame& f) {
  char b[64];
  int k = std::snprintf(b, sizeof b, "%03X:", f.id);
  for (std::size_t i = 0; i < f.len && i < 8; ++i)
    k += std::snprintf(b + k, sizeof b - k, " %02X", f.data[i]);
  return b;
}
Strings strs(const std::vector<Frame>& v) {
  Strings s;
  for (const auto& f : v) s.push_back(str(f));
  return s;
}
Frame frame(std::uint32_t id, std::initializer_list<std::uint8_t> b) {
  Frame f;
  f.id = id;
  for (auto x : b) f.data[f.len++] = x;
  return f;
}

constexpr double kQ0Rad = 0.1;
// 0.1 rad at 131072 counts/rev: round(0.1 * 131072 / 2pi) = round(2086.08) = 2086 = 0x0826.
constexpr std::int32_t kQ0Counts = 2086;

/// Five drives (the default arm) on a hand-driven clock; the motors sit at 0.1 rad.
class CanopenDrives : public ::testing::Test {
 protected:
  CanopenDrives()
      : arm(contourd::tracker::default_arm()), server(drives(arm.joints.size()), arm.joints) {
    js.count = arm.joints.size();
    for (std::size_t i = 0; i < js.count; ++i) js.position_rad[i] = kQ0Rad;
    server.update_present(js);
  }
  static std::vector<contourd::sim::EmulatedDrive> drives(std::size_t n) {
    std::vector<contourd::sim::EmulatedDrive> d(n);
    for (std::size_t i = 0; i < n; ++i) d[i].node_id = static_cast<std::uint8_t>(i + 1);
    return d;
  }
  Strings send(std::uint32_t id, std::initializer_list<std::uint8_t> b) {
    out.clear();
    server.receive(frame(id, b), t, out);
    return strs(out);
  }
  Strings tick(double dt_s) {
    t += dt_s;
    out.clear();
    server.tick(t, out);
    return strs(out);
  }
  /// One physics step with the motors exactly on their set-points.
  Strings world_step() {
    out.clear();
    server.update_present(js);
    server.step(0.001, out);
    contourd::drivers::JointCommand cmd;
    server.goals(cmd);
    for (std::size_t i = 0; i < js.count; ++i) js.position_rad[i] = cmd.position_rad[i];
    server.update_present(js);
    return strs(out);
  }
  void power_up() {
    out.clear();
    server.power_up(t, out);
  }
  /// The contract's PDO configuration of node 1 (CiA 301 order), every step confirmed.
  void configure_pdos_node1() {
    const Strings ok;
    EXPECT_EQ(send(0x601, {0x23, 0x00, 0x14, 0x01, 0x01, 0x02, 0x00, 0x80}),
              Strings{"581: 60 00 14 01 00 00 00 00"});
    EXPECT_EQ(send(0x601, {0x2F, 0x00, 0x16, 0x00, 0x00, 0x00, 0x00, 0x00}),
              Strings{"581: 60 00 16 00 00 00 00 00"});
    EXPECT_EQ(send(0x601, {0x23, 0x00, 0x16, 0x01, 0x10, 0x00, 0x40, 0x60}),
              Strings{"581: 60 00 16 01 00 00 00 00"});
    EXPECT_EQ(send(0x601, {0x23, 0x00, 0x16, 0x02, 0x20, 0x00, 0x7A, 0x60}),
              Strings{"581: 60 00 16 02 00 00 00 00"});
    EXPECT_EQ(send(0x601, {0x2F, 0x00, 0x16, 0x00, 0x02, 0x00, 0x00, 0x00}),
              Strings{"581: 60 00 16 00 00 00 00 00"});
    EXPECT_EQ(send(0x601, {0x2F, 0x00, 0x14, 0x02, 0x01, 0x00, 0x00, 0x00}),
              Strings{"581: 60 00 14 02 00 00 00 00"});
    EXPECT_EQ(send(0x601, {0x23, 0x00, 0x14, 0x01, 0x01, 0x02, 0x00, 0x00}),
              Strings{"581: 60 00 14 01 00 00 00 00"});
    EXPECT_EQ(send(0x601, {0x23, 0x00, 0x18, 0x01, 0x81, 0x01, 0x00, 0xC0}),
              Strings{"581: 60 00 18 01 00 00 00 00"});
    EXPECT_EQ(send(0x601, {0x2F, 0x00, 0x1A, 0x00, 0x00, 0x00, 0x00, 0x00}),
              Strings{"581: 60 00 1A 00 00 00 00 00"});
    EXPECT_EQ(send(0x601, {0x23, 0x00, 0x1A, 0x01, 0x10, 0x00, 0x41, 0x60}),
              Strings{"581: 60 00 1A 01 00 00 00 00"});
    EXPECT_EQ(send(0x601, {0x23, 0x00, 0x1A, 0x02, 0x20, 0x00, 0x64, 0x60}),
              Strings{"581: 60 00 1A 02 00 00 00 00"});
    EXPECT_EQ(send(0x601, {0x2F, 0x00, 0x1A, 0x00, 0x02, 0x00, 0x00, 0x00}),
              Strings{"581: 60 00 1A 00 00 00 00 00"});
    EXPECT_EQ(send(0x601, {0x2F, 0x00, 0x18, 0x02, 0x01, 0x00, 0x00, 0x00}),
              Strings{"581: 60 00 18 02 00 00 00 00"});
    EXPECT_EQ(send(0x601, {0x23, 0x00, 0x18, 0x01, 0x81, 0x01, 0x00, 0x40}),
              Strings{"581: 60 00 18 01 00 00 00 00"});
  }
  /// Controlword by SDO (2B 40 60 00 lo hi 00 00), confirmed.
  void controlword(std::uint8_t node, std::uint16_t cw) {
    out.clear();
    server.receive(
        frame(0x600 + node, {0x2B, 0x40, 0x60, 0x00, static_cast<std::uint8_t>(cw & 0xFF),
                             static_cast<std::uint8_t>(cw >> 8), 0, 0}),
        t, out);
    ASSERT_FALSE(out.empty());
    char b[64];
    std::snprintf(b, sizeof b, "%03X: 60 40 60 00 00 00 00 00", 0x580 + node);
    EXPECT_EQ(str(out.back()), b);  // after any EMCY the write caused
  }
  /// Statusword by SDO upload (40 41 60 00): reply 4B 41 60 00 lo hi 00 00.
  std::uint16_t read_statusword(std::uint8_t node) {
    out.clear();
    server.receive(frame(0x600 + node, {0x40, 0x41, 0x60, 0x00, 0, 0, 0, 0}), t, out);
    EXPECT_EQ(out.size(), 1u);
    if (out.empty()) return 0xFFFF;
    EXPECT_EQ(out[0].data[0], 0x4B);
    return static_cast<std::uint16_t>(out[0].data[4] | (out[0].data[5] << 8));
  }

  contourd::tracker::ArmSpec arm;
  CanopenServer server;
  contourd::drivers::JointState js;
  std::vector<Frame> out;
  double t = 10.0;
};

}  // namespace

TEST_F(CanopenDrives, BootUpAtPowerUpAndAfterResetCommunicationOrResetNode) {
  power_up();
  EXPECT_EQ(strs(out), (Strings{"701: 00", "702: 00", "703: 00", "704: 00", "705: 00"}));
  // NMT reset communication of node 1 (000: 82 01): only node 1 answers.
  EXPECT_EQ(send(0x000, {0x82, 0x01}), Strings{"701: 00"});
  // Reset node, all nodes (000: 81 00).
  EXPECT_EQ(send(0x000, {0x81, 0x00}).size(), 5u);
  // A node not on the bus, or a bad NMT frame (DLC 1): nothing.
  EXPECT_TRUE(send(0x000, {0x82, 0x09}).empty());
  EXPECT_TRUE(send(0x000, {0x82}).empty());
  EXPECT_EQ(server.nmt_state(1), contourd::drivers::canopen::NmtState::kPreOperational);
  EXPECT_EQ(server.drive_state(1), State::kSwitchOnDisabled);
}

TEST_F(CanopenDrives, ResetCommunicationKeepsTheDriveObjectsResetNodeDoesNot) {
  power_up();
  send(0x601, {0x2F, 0x60, 0x60, 0x00, 0x08, 0, 0, 0});     // 0x6060 = 8
  send(0x601, {0x2B, 0x17, 0x10, 0x00, 0x64, 0x00, 0, 0});  // 0x1017 = 100 ms
  send(0x000, {0x82, 0x01});
  EXPECT_EQ(send(0x601, {0x40, 0x17, 0x10, 0x00, 0, 0, 0, 0}),
            Strings{"581: 4B 17 10 00 00 00 00 00"});
  EXPECT_EQ(send(0x601, {0x40, 0x60, 0x60, 0x00, 0, 0, 0, 0}),
            Strings{"581: 4F 60 60 00 08 00 00 00"});
  send(0x000, {0x81, 0x01});
  EXPECT_EQ(send(0x601, {0x40, 0x60, 0x60, 0x00, 0, 0, 0, 0}),
            Strings{"581: 4F 60 60 00 00 00 00 00"});
}

TEST_F(CanopenDrives, EventDrivenTpdoGoesOutOnChange) {
  power_up();
  // TPDO2 (0x1801, COB-ID 0x281): statusword only, type 255, inhibit 0.
  send(0x601, {0x23, 0x01, 0x18, 0x01, 0x81, 0x02, 0x00, 0xC0});
  send(0x601, {0x23, 0x01, 0x1A, 0x01, 0x10, 0x00, 0x41, 0x60});
  send(0x601, {0x2F, 0x01, 0x1A, 0x00, 0x01, 0, 0, 0});
  EXPECT_EQ(send(0x601, {0x23, 0x01, 0x18, 0x01, 0x81, 0x02, 0x00, 0x40}),
            Strings{"581: 60 01 18 01 00 00 00 00"});
  EXPECT_TRUE(tick(0.001).empty());  // pre-operational
  send(0x000, {0x01, 0x01});
  EXPECT_EQ(tick(0.001), Strings{"281: 40 02"});  // first one
  EXPECT_TRUE(tick(0.001).empty());               // unchanged
  controlword(1, 0x0006);
  EXPECT_EQ(tick(0.001), Strings{"281: 31 02"});
  EXPECT_TRUE(send(0x080, {}).empty());  // not a synchronous PDO
}

TEST_F(CanopenDrives, SdoExpeditedReadsOfTheIdentity) {
  power_up();
  // 0x1000 device type: 43 = 4 bytes expedited; 0x00020192 (CiA 402 servo drive).
  EXPECT_EQ(send(0x601, {0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0}),
            Strings{"581: 43 00 10 00 92 01 02 00"});
  // 0x1018:01 vendor 0x00000C0D, :02 product 0x00000402 (node 3 answers on 0x583).
  EXPECT_EQ(send(0x603, {0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0}),
            Strings{"583: 43 18 10 01 0D 0C 00 00"});
  EXPECT_EQ(send(0x603, {0x40, 0x18, 0x10, 0x02, 0, 0, 0, 0}),
            Strings{"583: 43 18 10 02 02 04 00 00"});
  // 0x6502 supported modes: PP (bit 0) and CSP (bit 7).
  EXPECT_EQ(send(0x601, {0x40, 0x02, 0x65, 0x00, 0, 0, 0, 0}),
            Strings{"581: 43 02 65 00 81 00 00 00"});
  // 0x1017 (U16): 4B = 2 bytes. 0x6060 (I8): 4F = 1 byte.
  EXPECT_EQ(send(0x601, {0x40, 0x17, 0x10, 0x00, 0, 0, 0, 0}),
            Strings{"581: 4B 17 10 00 00 00 00 00"});
  EXPECT_EQ(send(0x601, {0x40, 0x60, 0x60, 0x00, 0, 0, 0, 0}),
            Strings{"581: 4F 60 60 00 00 00 00 00"});
  // Position actual (I32): 2086 counts = 26 08 00 00.
  EXPECT_EQ(send(0x601, {0x40, 0x64, 0x60, 0x00, 0, 0, 0, 0}),
            Strings{"581: 43 64 60 00 26 08 00 00"});
  // An SDO frame shorter than 8 bytes is not a CiA 301 SDO: ignored.
  EXPECT_TRUE(send(0x601, {0x40, 0x00, 0x10, 0x00}).empty());
}

TEST_F(CanopenDrives, SegmentedUploadOfTheDeviceNameWithToggling) {
  power_up();
  // 0x1008 device name, VISIBLE_STRING: 41 = segmented, size indicated (31 = 0x1F bytes).
  EXPECT_EQ(send(0x601, {0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0}),
            Strings{"581: 41 08 10 00 1F 00 00 00"});
  // Upload segment requests 60 / 70 (toggle 0 / 1). Replies: 00 / 10 + 7 bytes; the last one
  // carries 3 bytes: toggle 0, n = 4 unused (4 << 1 = 08), c = 1 -> 09.
  std::string name;
  const std::uint8_t expect_cmd[] = {0x00, 0x10, 0x00, 0x10, 0x09};
  for (int i = 0; i < 5; ++i) {
    const auto r =
        send(0x601, {static_cast<std::uint8_t>(i % 2 ? 0x70 : 0x60), 0, 0, 0, 0, 0, 0, 0});
    ASSERT_EQ(out.size(), 1u);
    EXPECT_EQ(out[0].id, 0x581u);
    EXPECT_EQ(out[0].data[0], expect_cmd[i]) << i;
    const std::size_t n = 7 - ((out[0].data[0] >> 1) & 7);
    name.append(reinterpret_cast<const char*>(&out[0].data[1]), n);
  }
  EXPECT_EQ(name, "contourd emulated CiA 402 drive");
  // Another segment after the end: no transfer -> abort 0x05040001 (bad command specifier),
  // naming the last object.
  EXPECT_EQ(send(0x601, {0x70, 0, 0, 0, 0, 0, 0, 0}), Strings{"581: 80 08 10 00 01 00 04 05"});
  // Toggle wrong on the second segment: abort 0x05030000 with the object's index.
  send(0x601, {0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0});
  send(0x601, {0x60, 0, 0, 0, 0, 0, 0, 0});
  EXPECT_EQ(send(0x601, {0x60, 0, 0, 0, 0, 0, 0, 0}), Strings{"581: 80 08 10 00 00 00 03 05"});
  // Short strings go expedited: 0x1009 "ODE 1" is 5 bytes -> segmented; fine either way, but
  // the reply must name the size.
  EXPECT_EQ(send(0x601, {0x40, 0x09, 0x10, 0x00, 0, 0, 0, 0}),
            Strings{"581: 41 09 10 00 05 00 00 00"});
}

TEST_F(CanopenDrives, SegmentedDownloadOfAU32) {
  power_up();
  // Initiate download 0x6081:00 with size 4 (21 = segmented, size indicated) -> 60.
  EXPECT_EQ(send(0x601, {0x21, 0x81, 0x60, 0x00, 0x04, 0, 0, 0}),
            Strings{"581: 60 81 60 00 00 00 00 00"});
  // One segment, 4 bytes (n = 3 -> 3 << 1 = 06), last (01): 07 + 0x00012345.
  EXPECT_EQ(send(0x601, {0x07, 0x45, 0x23, 0x01, 0x00, 0, 0, 0}),
            Strings{"581: 20 00 00 00 00 00 00 00"});
  EXPECT_EQ(send(0x601, {0x40, 0x81, 0x60, 0x00, 0, 0, 0, 0}),
            Strings{"581: 43 81 60 00 45 23 01 00"});
  // Initiate with the wrong size (2 for a U32): 0x06070010.
  EXPECT_EQ(send(0x601, {0x21, 0x81, 0x60, 0x00, 0x02, 0, 0, 0}),
            Strings{"581: 80 81 60 00 10 00 07 06"});
  // Block download (C0): not supported -> 0x05040001.
  EXPECT_EQ(send(0x601, {0xC0, 0x81, 0x60, 0x00, 0, 0, 0, 0}),
            Strings{"581: 80 81 60 00 01 00 04 05"});
}

TEST_F(CanopenDrives, SdoAbortsWithTheContractCodes) {
  power_up();
  // No object 0x2000: 0x06020000 (the protocol notes' example frame, node 1).
  EXPECT_EQ(send(0x601, {0x40, 0x00, 0x20, 0x00, 0, 0, 0, 0}),
            Strings{"581: 80 00 20 00 00 00 02 06"});
  // 0x1018:07 does not exist: 0x06090011.
  EXPECT_EQ(send(0x601, {0x40, 0x18, 0x10, 0x07, 0, 0, 0, 0}),
            Strings{"581: 80 18 10 07 11 00 09 06"});
  // Write the statusword (read-only): 0x06010002. Write 0x1000 (constant): same.
  EXPECT_EQ(send(0x601, {0x2B, 0x41, 0x60, 0x00, 0x0F, 0x00, 0, 0}),
            Strings{"581: 80 41 60 00 02 00 01 06"});
  EXPECT_EQ(send(0x601, {0x23, 0x00, 0x10, 0x00, 0, 0, 0, 0}),
            Strings{"581: 80 00 10 00 02 00 01 06"});
  // 2 bytes into the 32-bit target position: 0x06070010.
  EXPECT_EQ(send(0x601, {0x2B, 0x7A, 0x60, 0x00, 0x10, 0x27, 0, 0}),
            Strings{"581: 80 7A 60 00 10 00 07 06"});
  // Mode 3 (profile velocity) is not supported: 0x06090030.
  EXPECT_EQ(send(0x601, {0x2F, 0x60, 0x60, 0x00, 0x03, 0, 0, 0}),
            Strings{"581: 80 60 60 00 30 00 09 06"});
  // The protocol notes' example: 0x607A = 10000 (23 7A 60 00 10 27 00 00) is confirmed.
  EXPECT_EQ(send(0x601, {0x23, 0x7A, 0x60, 0x00, 0x10, 0x27, 0, 0}),
            Strings{"581: 60 7A 60 00 00 00 00 00"});
}

TEST_F(CanopenDrives, PdoMappingFollowsTheCiA301OrderAndRefusesTheRest) {
  power_up();
  // Defaults after reset: RPDO1 disabled (0x80000201), mapping empty.
  EXPECT_EQ(send(0x601, {0x40, 0x00, 0x14, 0x01, 0, 0, 0, 0}),
            Strings{"581: 43 00 14 01 01 02 00 80"});
  EXPECT_EQ(send(0x601, {0x40, 0x00, 0x16, 0x00, 0, 0, 0, 0}),
            Strings{"581: 4F 00 16 00 00 00 00 00"});
  configure_pdos_node1();
  // Mapping writes while RPDO1 is valid: 0x06040043 (sub 0 and entries alike).
  EXPECT_EQ(send(0x601, {0x2F, 0x00, 0x16, 0x00, 0x00, 0, 0, 0}),
            Strings{"581: 80 00 16 00 43 00 04 06"});
  EXPECT_EQ(send(0x601, {0x23, 0x00, 0x16, 0x01, 0x10, 0x00, 0x40, 0x60}),
            Strings{"581: 80 00 16 01 43 00 04 06"});
  // Changing the COB-ID of a valid PDO: 0x06090030.
  EXPECT_EQ(send(0x601, {0x23, 0x00, 0x14, 0x01, 0x05, 0x02, 0x00, 0x00}),
            Strings{"581: 80 00 14 01 30 00 09 06"});
  // Disable, then an entry while sub 0 is still 2: 0x06040043.
  send(0x601, {0x23, 0x00, 0x14, 0x01, 0x01, 0x02, 0x00, 0x80});
  EXPECT_EQ(send(0x601, {0x23, 0x00, 0x16, 0x01, 0x10, 0x00, 0x40, 0x60}),
            Strings{"581: 80 00 16 01 43 00 04 06"});
  send(0x601, {0x2F, 0x00, 0x16, 0x00, 0x00, 0, 0, 0});
  // Not mappable: 0x1000 (device type), the statusword into an RPDO, a wrong length.
  EXPECT_EQ(send(0x601, {0x23, 0x00, 0x16, 0x01, 0x20, 0x00, 0x00, 0x10}),
            Strings{"581: 80 00 16 01 41 00 04 06"});
  EXPECT_EQ(send(0x601, {0x23, 0x00, 0x16, 0x01, 0x10, 0x00, 0x41, 0x60}),
            Strings{"581: 80 00 16 01 41 00 04 06"});
  EXPECT_EQ(send(0x601, {0x23, 0x00, 0x16, 0x01, 0x20, 0x00, 0x40, 0x60}),
            Strings{"581: 80 00 16 01 41 00 04 06"});
  // Three 32-bit targets = 96 bits: refused when sub 0 is set (0x06040042).
  for (std::uint8_t s = 1; s <= 3; ++s) {
    EXPECT_EQ(send(0x601, {0x23, 0x00, 0x16, s, 0x20, 0x00, 0x7A, 0x60}).front().substr(5, 2),
              "60");
  }
  EXPECT_EQ(send(0x601, {0x2F, 0x00, 0x16, 0x00, 0x03, 0, 0, 0}),
            Strings{"581: 80 00 16 00 42 00 04 06"});
  // More than 8 entries: 0x06090031.
  EXPECT_EQ(send(0x601, {0x2F, 0x00, 0x16, 0x00, 0x09, 0, 0, 0}),
            Strings{"581: 80 00 16 00 31 00 09 06"});
  // A transmission type an RPDO cannot have (252): 0x06090030.
  EXPECT_EQ(send(0x601, {0x2F, 0x00, 0x14, 0x02, 0xFC, 0, 0, 0}),
            Strings{"581: 80 00 14 02 30 00 09 06"});
}

TEST_F(CanopenDrives, SyncLatchesTheRpdoAndSendsTheTpdoWalkingTheStateMachine) {
  power_up();
  configure_pdos_node1();
  send(0x601, {0x2F, 0x60, 0x60, 0x00, 0x08, 0, 0, 0});  // CSP
  // Pre-operational: PDOs and SYNC are ignored.
  EXPECT_TRUE(send(0x201, {0x06, 0x00, 0x26, 0x08, 0x00, 0x00}).empty());
  EXPECT_TRUE(send(0x080, {}).empty());
  EXPECT_EQ(send(0x000, {0x01, 0x01}), Strings{});  // NMT start node 1
  // RPDO1 [cw 0x0006, target 2086] takes effect at the SYNC: the TPDO right after it carries
  // statusword 0x0231 (ready to switch on, voltage enabled, remote) and the actual 2086.
  EXPECT_TRUE(send(0x201, {0x06, 0x00, 0x26, 0x08, 0x00, 0x00}).empty());
  EXPECT_EQ(server.drive_state(1), State::kSwitchOnDisabled);
  EXPECT_EQ(send(0x080, {}), Strings{"181: 31 02 26 08 00 00"});
  send(0x201, {0x07, 0x00, 0x26, 0x08, 0x00, 0x00});
  EXPECT_EQ(send(0x080, {}), Strings{"181: 33 02 26 08 00 00"});  // switched on
  send(0x201, {0x0F, 0x00, 0x26, 0x08, 0x00, 0x00});
  // Operation enabled, CSP: 0x1237 (bit 12: the drive follows the target).
  EXPECT_EQ(send(0x080, {}), Strings{"181: 37 12 26 08 00 00"});
  EXPECT_EQ(server.drive_state(1), State::kOperationEnabled);
  // A new target (2086 + 1000 = 3086 = 0x0C0E) moves the set-point at the next step, not before
  // the SYNC.
  send(0x201, {0x0F, 0x00, 0x0E, 0x0C, 0x00, 0x00});
  world_step();
  EXPECT_NEAR(js.position_rad[0], kQ0Rad, 1e-4);
  send(0x080, {});
  world_step();
  EXPECT_NEAR(js.position_rad[0], 3086 * 2 * std::numbers::pi / 131072, 1e-9);
  EXPECT_EQ(send(0x080, {}), Strings{"181: 37 12 0E 0C 00 00"});
  // SYNC with a counter byte (0x1019 > 0) is a SYNC too.
  EXPECT_EQ(send(0x080, {0x05}).size(), 1u);
  // A target beyond 0x607D:02 is clamped, with bit 11 (internal limit): 0x1A37.
  send(0x201, {0x0F, 0x00, 0xFF, 0xFF, 0xFF, 0x3F});
  send(0x080, {});
  world_step();
  const auto r = send(0x080, {});
  ASSERT_EQ(r.size(), 1u);
  EXPECT_EQ(r[0].substr(0, 10), "181: 37 1A");
  EXPECT_NEAR(js.position_rad[0], arm.joints[0].upper_rad, 1e-4);
  // A short RPDO (4 bytes for 6 mapped): EMCY 0x8210, ignored.
  EXPECT_EQ(send(0x201, {0x06, 0x00, 0x00, 0x00}), Strings{"081: 10 82 11 00 00 00 00 00"});
  // Disable operation (0x0007) holds the motor where it is; NMT stop: no more TPDOs.
  send(0x201, {0x07, 0x00, 0x00, 0x00, 0x00, 0x00});
  send(0x080, {});
  EXPECT_EQ(server.drive_state(1), State::kSwitchedOn);
  const double held = js.position_rad[0];
  world_step();
  EXPECT_DOUBLE_EQ(js.position_rad[0], held);
  send(0x000, {0x02, 0x01});
  EXPECT_TRUE(send(0x080, {}).empty());
  EXPECT_TRUE(send(0x601, {0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0}).empty());  // Stopped: NMT only
}

TEST_F(CanopenDrives, StateMachineRefusesSkippedStepsAndQuickStops) {
  power_up();
  send(0x601, {0x2F, 0x60, 0x60, 0x00, 0x08, 0, 0, 0});
  EXPECT_EQ(read_statusword(1), 0x0240);  // switch on disabled + remote
  controlword(1, 0x0007);                 // switch on without shutdown first: no transition
  EXPECT_EQ(read_statusword(1), 0x0240);
  controlword(1, 0x0006);
  EXPECT_EQ(read_statusword(1), 0x0231);
  controlword(1, 0x0007);
  EXPECT_EQ(read_statusword(1), 0x0233);
  controlword(1, 0x000F);
  EXPECT_EQ(read_statusword(1), 0x1237);
  controlword(1, 0x0002);  // quick stop
  EXPECT_EQ(read_statusword(1), 0x0217);
  EXPECT_EQ(server.drive_state(1), State::kQuickStopActive);
  controlword(1, 0x0000);  // disable voltage
  EXPECT_EQ(read_statusword(1), 0x0240);
  // Shutdown then "switch on + enable operation" (0x000F from Ready): transitions 3 + 4.
  controlword(1, 0x0006);
  controlword(1, 0x000F);
  EXPECT_EQ(server.drive_state(1), State::kOperationEnabled);
  controlword(1, 0x0006);  // shutdown from Operation enabled
  EXPECT_EQ(read_statusword(1), 0x0231);
}

TEST_F(CanopenDrives, HeartbeatProducerAndTheMasterHeartbeatConsumer) {
  power_up();
  // 0x1017 = 100 ms (2B 17 10 00 64 00): pre-operational heartbeats 0x7F.
  send(0x601, {0x2B, 0x17, 0x10, 0x00, 0x64, 0x00, 0, 0});
  EXPECT_TRUE(tick(0.05).empty());
  EXPECT_EQ(tick(0.051), Strings{"701: 7F"});
  send(0x000, {0x01, 0x00});
  EXPECT_EQ(tick(0.1), Strings{"701: 05"});
  // Consumer: 0x1016:01 = 0x007F012C (master 0x7F, 300 ms).
  EXPECT_EQ(send(0x601, {0x23, 0x16, 0x10, 0x01, 0x2C, 0x01, 0x7F, 0x00}),
            Strings{"581: 60 16 10 01 00 00 00 00"});
  // Nothing is watched before the first master heartbeat.
  t += 1.0;
  EXPECT_EQ(tick(0.0), Strings{"701: 05"});
  send(0x77F, {0x05});
  controlword(1, 0x0006);
  controlword(1, 0x0007);
  tick(0.2);
  send(0x77F, {0x05});
  EXPECT_EQ(server.drive_state(1), State::kSwitchedOn);
  // 0.31 s without one: EMCY 0x8130, error register generic + communication (0x11), Fault.
  tick(0.2);
  const auto lost = tick(0.11);
  EXPECT_NE(std::find(lost.begin(), lost.end(), "081: 30 81 11 00 00 00 00 00"), lost.end());
  EXPECT_EQ(server.drive_state(1), State::kFault);
  EXPECT_EQ(read_statusword(1), 0x0208);
  EXPECT_EQ(send(0x601, {0x40, 0x3F, 0x60, 0x00, 0, 0, 0, 0}),
            Strings{"581: 4B 3F 60 00 30 81 00 00"});
  EXPECT_EQ(send(0x601, {0x40, 0x01, 0x10, 0x00, 0, 0, 0, 0}),
            Strings{"581: 4F 01 10 00 11 00 00 00"});
  // A fault reset while the master is still missing does nothing; once it is back it clears:
  // EMCY 0x0000 and Switch on disabled.
  controlword(1, 0x0080);
  EXPECT_EQ(server.drive_state(1), State::kFault);
  send(0x77F, {0x05});
  controlword(1, 0x0000);
  out.clear();
  server.receive(frame(0x601, {0x2B, 0x40, 0x60, 0x00, 0x80, 0x00, 0, 0}), t, out);
  EXPECT_EQ(strs(out), (Strings{"081: 00 00 00 00 00 00 00 00", "581: 60 40 60 00 00 00 00 00"}));
  EXPECT_EQ(server.drive_state(1), State::kSwitchOnDisabled);
}

TEST_F(CanopenDrives, DriveFaultSendsEmcyAndFaultResetClearsIt) {
  power_up();
  out.clear();
  ASSERT_TRUE(server.raise_fault(2, 0x8611, t, out));
  // EMCY 0x082: 11 86 (0x8611 LE), register 0x21 (generic + device profile), 5 zero bytes.
  EXPECT_EQ(strs(out), Strings{"082: 11 86 21 00 00 00 00 00"});
  EXPECT_EQ(read_statusword(2), 0x0208);
  // Fault reset is a rising edge of bit 7.
  controlword(2, 0x0080);
  EXPECT_EQ(server.drive_state(2), State::kSwitchOnDisabled);
  EXPECT_EQ(send(0x602, {0x40, 0x3F, 0x60, 0x00, 0, 0, 0, 0}),
            Strings{"582: 4B 3F 60 00 00 00 00 00"});
  // A current fault: register generic + current.
  out.clear();
  server.raise_fault(2, 0x2310, t, out);
  EXPECT_EQ(strs(out), Strings{"082: 10 23 03 00 00 00 00 00"});
  EXPECT_FALSE(server.raise_fault(9, 0x1000, t, out));
}

TEST_F(CanopenDrives, FollowingErrorFaultsAfterItsTimeout) {
  power_up();
  send(0x601, {0x2F, 0x60, 0x60, 0x00, 0x08, 0, 0, 0});
  send(0x601, {0x23, 0x65, 0x60, 0x00, 0x64, 0x00, 0x00, 0x00});  // window 100 counts
  send(0x601, {0x2B, 0x66, 0x60, 0x00, 0x05, 0x00, 0x00, 0x00});  // for 5 ms
  send(0x601, {0x23, 0x7A, 0x60, 0x00, 0x0E, 0x0C, 0x00, 0x00});  // target 3086
  controlword(1, 0x0006);
  controlword(1, 0x000F);
  // The motor does not move (present not updated): 1000 counts behind.
  Strings emcy;
  for (int i = 0; i < 10 && emcy.empty(); ++i) {
    out.clear();
    server.step(0.001, out);
    emcy = strs(out);
    if (i < 5) {
      EXPECT_TRUE(emcy.empty()) << i;
    }
  }
  EXPECT_EQ(emcy, Strings{"081: 11 86 21 00 00 00 00 00"});
  EXPECT_EQ(server.drive_state(1), State::kFault);
}

TEST_F(CanopenDrives, ProfilePositionHandshakeAndTargetReached) {
  power_up();
  send(0x601, {0x2F, 0x60, 0x60, 0x00, 0x01, 0, 0, 0});  // PP
  EXPECT_EQ(send(0x601, {0x40, 0x61, 0x60, 0x00, 0, 0, 0, 0}),
            Strings{"581: 4F 61 60 00 01 00 00 00"});
  controlword(1, 0x0006);
  controlword(1, 0x0007);
  controlword(1, 0x000F);
  EXPECT_EQ(read_statusword(1), 0x0637);  // at rest: target reached
  // Target 2086 + 4000 = 6086 = 0x17C6, then new set-point (bit 4): acknowledge (bit 12), moving.
  send(0x601, {0x23, 0x7A, 0x60, 0x00, 0xC6, 0x17, 0x00, 0x00});
  controlword(1, 0x001F);
  world_step();
  EXPECT_EQ(read_statusword(1), 0x1237);
  controlword(1, 0x000F);  // bit 4 low: acknowledge drops
  EXPECT_EQ(read_statusword(1) & 0x1000, 0);
  int steps = 0;
  while ((read_statusword(1) & 0x0400) == 0 && steps < 2000) {
    world_step();
    ++steps;
  }
  // 4000 counts at 20000 counts/s with 50000 counts/s^2 ramps: 0.2 + 0.4 s = ~600 steps.
  EXPECT_GT(steps, 450);
  EXPECT_LT(steps, 800);
  EXPECT_EQ(send(0x601, {0x40, 0x64, 0x60, 0x00, 0, 0, 0, 0}),
            Strings{"581: 43 64 60 00 C6 17 00 00"});
  // Relative (bit 6): -1000 from the last target -> 5086.
  send(0x601, {0x23, 0x7A, 0x60, 0x00, 0x18, 0xFC, 0xFF, 0xFF});
  controlword(1, 0x005F);
  controlword(1, 0x004F);
  for (int i = 0; i < 1000; ++i) world_step();
  EXPECT_EQ(send(0x601, {0x40, 0x64, 0x60, 0x00, 0, 0, 0, 0}),
            Strings{"581: 43 64 60 00 DE 13 00 00"});
}

TEST_F(CanopenDrives, SwitchesSilenceStopHeartbeatsAndBootLate) {
  power_up();
  send(0x601, {0x2B, 0x17, 0x10, 0x00, 0x0A, 0x00, 0, 0});  // 10 ms
  EXPECT_EQ(tick(0.011), Strings{"701: 7F"});
  server.set_heartbeat_stopped(1, true);
  EXPECT_TRUE(tick(0.011).empty());
  EXPECT_EQ(send(0x601, {0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0}).size(), 1u);  // still working
  server.set_silent(3, true);
  EXPECT_TRUE(send(0x603, {0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0}).empty());
  EXPECT_TRUE(send(0x000, {0x82, 0x03}).empty());
  server.set_boot_late(2, 0.5);
  EXPECT_TRUE(send(0x000, {0x82, 0x02}).empty());
  EXPECT_TRUE(tick(0.4).empty());
  EXPECT_TRUE(send(0x602, {0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0}).empty());  // still booting
  EXPECT_EQ(tick(0.11), Strings{"702: 00"});
  EXPECT_EQ(send(0x000, {0x82, 0x02}), Strings{"702: 00"});  // one-shot
  server.clear_switches();
  EXPECT_EQ(send(0x000, {0x82, 0x03}), Strings{"703: 00"});
}

TEST_F(CanopenDrives, RandomFramesNeverGetMoreThanOneSdoAnswerAndNothingMalformed) {
  power_up();
  std::mt19937 rng(7);
  const std::uint32_t ids[] = {0x000, 0x080, 0x601, 0x602, 0x605,
                               0x201, 0x301, 0x77F, 0x010, 0x123};
  std::size_t answers = 0;
  for (int i = 0; i < 100000; ++i) {
    Frame f;
    f.id = ids[rng() % std::size(ids)];
    f.len = static_cast<std::uint8_t>(f.id >= 0x600 && rng() % 4 ? 8 : rng() % 9);
    for (std::size_t k = 0; k < f.len; ++k) f.data[k] = static_cast<std::uint8_t>(rng());
    // Keep most SDO requests on objects that exist, and NMT on our nodes, so deep paths run.
    if (f.id >= 0x600 && rng() % 2) {
      static const std::uint16_t idx[] = {0x1000, 0x1008, 0x1400, 0x1600, 0x1800,
                                          0x1A00, 0x6040, 0x6060, 0x607A, 0x1016};
      const auto x = idx[rng() % std::size(idx)];
      f.data[1] = static_cast<std::uint8_t>(x);
      f.data[2] = static_cast<std::uint8_t>(x >> 8);
      f.data[3] = static_cast<std::uint8_t>(rng() % 4);
    }
    if (f.id == 0 && f.len == 2) f.data[1] = static_cast<std::uint8_t>(rng() % 7);
    out.clear();
    t += 0.0001;
    server.receive(f, t, out);
    std::size_t sdo = 0;
    for (const auto& o : out) {
      ASSERT_LE(o.len, 8u);
      if (o.id >= 0x581 && o.id <= 0x585) {
        ++sdo;
        EXPECT_EQ(o.len, 8u);
        EXPECT_EQ(o.id, f.id - 0x80);
      }
    }
    EXPECT_LE(sdo, 1u) << str(f);
    answers += sdo;
    if (i % 100 == 0) {
      out.clear();
      server.tick(t, out);
      world_step();
    }
  }
  EXPECT_GT(answers, 10000u);
}

TEST(AtiBox, ShortRequestGetsTwoRepliesInTheManualsLayout) {
  AtiServer box(0x010, 100.0, 1000.0);
  contourd::drivers::ForceReading r;
  r.fx_n = 1.23;
  r.fy_n = -4.56;
  r.fz_n = 10.0;
  r.tx_nm = 0.1;
  r.ty_nm = -0.2;
  r.tz_nm = 0.031;
  box.set_reading(r);
  for (int i = 0; i < 3; ++i) box.sample();
  std::vector<Frame> out;
  box.receive(frame(0x010, {0x02}), out);
  // base+5: Fx 123 (7B 00), Tx 100 (64 00), Fy -456 (38 FE), Ty -200 (38 FF).
  // base+6: Fz 1000 (E8 03), Tz 31 (1F 00), status 0, sample 3.
  EXPECT_EQ(strs(out), (Strings{"015: 7B 00 64 00 38 FE 38 FF", "016: E8 03 1F 00 00 00 03 00"}));
  // Bias (010: 04) zeroes the reading; the sample number goes on.
  out.clear();
  box.receive(frame(0x010, {0x04}), out);
  EXPECT_TRUE(out.empty());
  box.sample();
  box.receive(frame(0x010, {0x02}), out);
  EXPECT_EQ(strs(out), (Strings{"015: 00 00 00 00 00 00 00 00", "016: 00 00 00 00 00 00 04 00"}));
  // Offset +400 N on z saturates at 32767 (FF 7F); status bits are reported.
  box.set_offset(0, 0, 400);
  box.set_status(0x8001);
  out.clear();
  box.receive(frame(0x010, {0x02}), out);
  EXPECT_EQ(strs(out)[1], "016: FF 7F 00 00 01 80 04 00");
  // Silent, other IDs and other DLCs: nothing.
  out.clear();
  box.receive(frame(0x010, {0x02, 0x00}), out);
  box.receive(frame(0x011, {0x02}), out);
  box.set_silent(true);
  box.receive(frame(0x010, {0x02}), out);
  EXPECT_TRUE(out.empty());
}

// ---- over the socket
// -----------------------------------------------------------------------------

namespace {

/// One peer on the emulated bus: frames packed into struct can_frame by hand (id u32 @0,
/// len u8 @4, data @8).
class Peer {
 public:
  explicit Peer(const std::string& path) {
    fd_ = ::socket(AF_UNIX, SOCK_SEQPACKET | SOCK_CLOEXEC, 0);
    ::sockaddr_un a{};
    a.sun_family = AF_UNIX;
    std::strncpy(a.sun_path, path.c_str(), sizeof a.sun_path - 1);
    if (::connect(fd_, reinterpret_cast<::sockaddr*>(&a), sizeof a) != 0)
      throw std::runtime_error("connect " + path);
  }
  ~Peer() { close(); }
  void close() {
    if (fd_ >= 0) ::close(fd_);
    fd_ = -1;
  }
  void send(std::uint32_t id, std::initializer_list<std::uint8_t> b) {
    send(id, std::vector<std::uint8_t>(b));
  }
  void send(std::uint32_t id, const std::vector<std::uint8_t>& b) {
    std::uint8_t rec[16] = {};
    std::memcpy(rec, &id, 4);
    rec[4] = static_cast<std::uint8_t>(b.size());
    std::size_t i = 8;
    for (auto x : b) rec[i++] = x;
    ASSERT_EQ(::send(fd_, rec, sizeof rec, MSG_NOSIGNAL), 16);
  }
  /// Frames received within `quiet` of each other (at most `total`), optionally only those IDs
  /// for which `keep` holds.
  Strings receive(std::chrono::milliseconds quiet = 50ms, std::chrono::milliseconds total = 500ms,
                  bool (*keep)(std::uint32_t) = nullptr) {
    Strings out;
    const auto end = std::chrono::steady_clock::now() + total;
    while (std::chrono::steady_clock::now() < end) {
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, static_cast<int>(quiet.count())) <= 0) break;
      std::uint8_t rec[64];
      const ssize_t n = ::recv(fd_, rec, sizeof rec, 0);
      if (n != 16) break;
      Frame f;
      std::memcpy(&f.id, rec, 4);
      f.len = rec[4];
      std::memcpy(f.data.data(), rec + 8, 8);
      if (keep && !keep(f.id)) continue;
      out.push_back(str(f));
    }
    return out;
  }
  /// The ID of the next frame, within `timeout`.
  std::optional<std::uint32_t> receive_one(std::chrono::milliseconds timeout) {
    pollfd p{fd_, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(timeout.count())) <= 0) return std::nullopt;
    std::uint8_t rec[64];
    if (::recv(fd_, rec, sizeof rec, 0) != 16) return std::nullopt;
    std::uint32_t id = 0;
    std::memcpy(&id, rec, 4);
    return id;
  }
  /// Waits for a frame whose text starts with `prefix`; returns it or "".
  std::string wait_for(const std::string& prefix, std::chrono::milliseconds total = 1000ms) {
    const auto end = std::chrono::steady_clock::now() + total;
    while (std::chrono::steady_clock::now() < end) {
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, 10) <= 0) continue;
      std::uint8_t rec[64];
      if (::recv(fd_, rec, sizeof rec, 0) != 16) break;
      Frame f;
      std::memcpy(&f.id, rec, 4);
      f.len = rec[4];
      std::memcpy(f.data.data(), rec + 8, 8);
      const std::string s = str(f);
      if (s.rfind(prefix, 0) == 0) return s;
    }
    return "";
  }
  /// Sends and waits for the reply on `reply_id` (text starting with it).
  std::string request(std::uint32_t id, const std::vector<std::uint8_t>& b,
                      const std::string& reply_prefix) {
    send(id, b);
    return wait_for(reply_prefix);
  }

 private:
  int fd_ = -1;
};

class CanCell : public ::testing::Test {
 protected:
  CanCell() {
    std::string t = (fs::temp_directory_path() / "contourd-can-XXXXXX").string();
    if (!::mkdtemp(t.data())) throw std::runtime_error("mkdtemp");
    dir = t;
    contourd::sim::EmulatorOptions o;
    o.sim.part = contourd::sim::load_part(fs::path(CONTOURD_PARTS_DIR) / "square-60.json");
    o.sim.force_noise_sigma_n = 0.0;
    o.sim.torque_noise_sigma_nm = 0.0;
    o.can_bus_path = (dir / "bus").string();
    o.ati_can = true;
    emu = std::make_unique<contourd::sim::CellEmulator>(o);
    emu->start();
  }
  ~CanCell() override {
    emu.reset();
    fs::remove_all(dir);
  }
  std::string bus() const { return (dir / "bus").string(); }
  fs::path dir;
  std::unique_ptr<contourd::sim::CellEmulator> emu;
};

}  // namespace

TEST_F(CanCell, HubForwardsBetweenPeersAndNodesAnswerEveryPeer) {
  Peer a(bus()), b(bus());
  std::this_thread::sleep_for(20ms);
  a.send(0x123, {1, 2, 3});
  EXPECT_EQ(b.receive(), Strings{"123: 01 02 03"});
  EXPECT_TRUE(a.receive(20ms, 50ms).empty());  // not echoed
  // A node's boot-up reaches both peers.
  a.send(0x000, {0x82, 0x04});
  EXPECT_EQ(a.receive(), Strings{"704: 00"});
  EXPECT_EQ(b.receive(), (Strings{"000: 82 04", "704: 00"}));
  b.close();
  std::this_thread::sleep_for(20ms);
  EXPECT_EQ(a.request(0x010, {0x02}, "015:").substr(0, 4), "015:");
  std::this_thread::sleep_for(20ms);  // the counters are copied once per serving loop
  const auto st = emu->stats();
  EXPECT_EQ(st.can_peers, 1u);
  EXPECT_GE(st.can_frames_in, 3u);
  EXPECT_EQ(st.ati_requests, 1u);
  EXPECT_TRUE(fs::exists(dir / "bus"));
}

namespace {

/// The contract's boot of node 1 up to Operational, CSP, 0x1017 = `heartbeat_ms`.
void boot_node1(Peer& m, std::uint8_t heartbeat_ms = 0) {
  ASSERT_EQ(m.request(0x000, {0x82, 0x01}, "701:"), "701: 00");
  const std::vector<std::vector<std::uint8_t>> cmds{
      {0x23, 0x00, 0x14, 0x01, 0x01, 0x02, 0x00, 0x80},
      {0x2F, 0x00, 0x16, 0x00, 0x00, 0, 0, 0},
      {0x23, 0x00, 0x16, 0x01, 0x10, 0x00, 0x40, 0x60},
      {0x23, 0x00, 0x16, 0x02, 0x20, 0x00, 0x7A, 0x60},
      {0x2F, 0x00, 0x16, 0x00, 0x02, 0, 0, 0},
      {0x2F, 0x00, 0x14, 0x02, 0x01, 0, 0, 0},
      {0x23, 0x00, 0x14, 0x01, 0x01, 0x02, 0x00, 0x00},
      {0x23, 0x00, 0x18, 0x01, 0x81, 0x01, 0x00, 0xC0},
      {0x2F, 0x00, 0x1A, 0x00, 0x00, 0, 0, 0},
      {0x23, 0x00, 0x1A, 0x01, 0x10, 0x00, 0x41, 0x60},
      {0x23, 0x00, 0x1A, 0x02, 0x20, 0x00, 0x64, 0x60},
      {0x2F, 0x00, 0x1A, 0x00, 0x02, 0, 0, 0},
      {0x2F, 0x00, 0x18, 0x02, 0x01, 0, 0, 0},
      {0x23, 0x00, 0x18, 0x01, 0x81, 0x01, 0x00, 0x40},
      {0x2F, 0x60, 0x60, 0x00, 0x08, 0, 0, 0},
      {0x2B, 0x17, 0x10, 0x00, heartbeat_ms, 0, 0, 0}};
  for (const auto& c : cmds) {
    const std::string r = m.request(0x601, c, "581:");
    ASSERT_EQ(r.substr(0, 7), "581: 60") << r;
  }
  m.send(0x000, {0x01, 0x01});
}

/// Position actual of node 1 by SDO.
std::int32_t read_actual(Peer& m) {
  const std::string r = m.request(0x601, {0x40, 0x64, 0x60, 0x00, 0, 0, 0, 0}, "581: 43 64 60");
  EXPECT_FALSE(r.empty());
  if (r.empty()) return 0;
  unsigned b[4];
  std::sscanf(r.c_str() + 17, "%x %x %x %x", &b[0], &b[1], &b[2], &b[3]);
  return static_cast<std::int32_t>(b[0] | (b[1] << 8) | (b[2] << 16) | (b[3] << 24));
}

std::vector<std::uint8_t> rpdo(std::uint16_t cw, std::int32_t target) {
  const auto u = static_cast<std::uint32_t>(target);
  return {static_cast<std::uint8_t>(cw),      static_cast<std::uint8_t>(cw >> 8),
          static_cast<std::uint8_t>(u),       static_cast<std::uint8_t>(u >> 8),
          static_cast<std::uint8_t>(u >> 16), static_cast<std::uint8_t>(u >> 24)};
}

}  // namespace

TEST_F(CanCell, RpdoTargetsAtOneKilohertzMoveTheOdeJoint) {
  Peer m(bus());
  std::this_thread::sleep_for(20ms);
  boot_node1(m);
  const std::int32_t start = read_actual(m);
  const double q0 = emu->joint_positions_rad()[0];
  EXPECT_NEAR(start * 2 * std::numbers::pi / 131072, q0, 1e-3);
  // Walk to Operation enabled with target = actual, then ramp the target by 0.1 rad over
  // 0.2 s, one RPDO + SYNC per millisecond; every SYNC is answered by a TPDO.
  const std::int32_t delta = 2086;  // 0.1 rad
  std::size_t tpdos = 0;
  std::string last;
  auto cycle = [&](std::uint16_t cw, std::int32_t target) {
    m.send(0x201, rpdo(cw, target));
    m.send(0x080, {});
    for (const auto& f : m.receive(0ms, 1ms)) {
      if (f.rfind("181:", 0) == 0) {
        ++tpdos;
        last = f;
      }
    }
    std::this_thread::sleep_for(1ms);
  };
  for (std::uint16_t cw : {0x06, 0x07, 0x0F}) {
    for (int i = 0; i < 5; ++i) cycle(cw, start);
  }
  EXPECT_EQ(last.substr(0, 10), "181: 37 12") << last;
  const int n = 200;
  for (int i = 1; i <= n; ++i) cycle(0x0F, start + delta * i / n);
  for (int i = 0; i < 300; ++i) cycle(0x0F, start + delta);
  const double q1 = emu->joint_positions_rad()[0];
  EXPECT_NEAR(q1 - q0, 0.1, 0.002);
  EXPECT_NEAR(read_actual(m) - start, delta, 40);
  EXPECT_GT(tpdos, 0u);  // one per SYNC exactly: CanCellLockstep below
}

TEST_F(CanCell, BusOffDropsEverythingBetweenItsErrorFrames) {
  Peer m(bus());
  std::this_thread::sleep_for(20ms);
  emu->apply_fault("can-bus-off=0.3");
  // CAN_ERR_FLAG | CAN_ERR_BUSOFF = 0x20000040, DLC 8.
  EXPECT_EQ(m.wait_for("20000040:"), "20000040: 00 00 00 00 00 00 00 00");
  m.send(0x000, {0x82, 0x01});
  EXPECT_TRUE(m.receive(50ms, 100ms).empty());
  EXPECT_EQ(m.wait_for("20000100:"), "20000100: 00 00 00 00 00 00 00 00");  // restarted
  EXPECT_EQ(m.request(0x000, {0x82, 0x01}, "701:"), "701: 00");
  EXPECT_GE(emu->stats().can_dropped, 1u);
}

TEST_F(CanCell, DropLosesFramesAndClearEndsIt) {
  Peer m(bus()), other(bus());
  std::this_thread::sleep_for(20ms);
  emu->apply_fault("can-drop=1");
  std::this_thread::sleep_for(10ms);
  m.send(0x000, {0x82, 0x01});
  m.send(0x010, {0x02});
  EXPECT_TRUE(m.receive(50ms, 150ms).empty());
  EXPECT_TRUE(other.receive(20ms, 50ms).empty());
  emu->apply_fault("clear");
  std::this_thread::sleep_for(10ms);
  EXPECT_EQ(m.request(0x000, {0x82, 0x01}, "701:"), "701: 00");
}

TEST_F(CanCell, EveryNodeSwitchThroughTheCell) {
  Peer m(bus());
  std::this_thread::sleep_for(20ms);
  // can-boot-late: the next reset's boot-up comes 0.3 s late.
  emu->apply_fault("can-boot-late=2:0.3");
  std::this_thread::sleep_for(10ms);
  const auto t0 = std::chrono::steady_clock::now();
  m.send(0x000, {0x82, 0x02});
  EXPECT_EQ(m.wait_for("702:", 1000ms), "702: 00");
  const double late_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_GT(late_s, 0.28);  // exactly 0.3 s on manual time: CanCellLockstep below
  // can-silent: node 3 answers nothing, then comes back.
  emu->apply_fault("can-silent=3");
  std::this_thread::sleep_for(10ms);
  m.send(0x603, {0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0});
  EXPECT_TRUE(m.receive(50ms, 100ms).empty());
  emu->apply_fault("can-silent=off");
  std::this_thread::sleep_for(10ms);
  EXPECT_EQ(m.request(0x603, {0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0}, "583:"),
            "583: 43 00 10 00 92 01 02 00");
  // can-drive-fault: EMCY with the code.
  emu->apply_fault("can-drive-fault=4:0x2310");
  EXPECT_EQ(m.wait_for("084:"), "084: 10 23 03 00 00 00 00 00");
  // can-heartbeat-stop: node 1 beats every 20 ms, then stops, then (clear) beats again.
  boot_node1(m, 20);
  EXPECT_EQ(m.wait_for("701:"), "701: 05");
  emu->apply_fault("can-heartbeat-stop=1");
  std::this_thread::sleep_for(30ms);
  m.receive(5ms, 10ms);
  EXPECT_EQ(m.wait_for("701:", 200ms), "");
  emu->apply_fault("clear");
  EXPECT_EQ(m.wait_for("701:", 200ms), "701: 05");
}

TEST_F(CanCell, AtiSwitchesSilenceSetStatusAndOffset) {
  Peer m(bus());
  std::this_thread::sleep_for(20ms);
  const std::string r2 = m.request(0x010, {0x02}, "016:");
  ASSERT_FALSE(r2.empty());
  EXPECT_EQ(r2.substr(17, 5), "00 00");  // status 0
  // Fz reads the part's weight: -2.38 N = -238 counts (FF12 region), no noise here.
  unsigned lo = 0, hi = 0;
  std::sscanf(r2.c_str() + 5, "%x %x", &lo, &hi);
  EXPECT_NEAR(static_cast<std::int16_t>(lo | (hi << 8)) / 100.0, emu->table_force_n().z, 0.02);
  emu->apply_fault("ati-status=0x8001");
  std::this_thread::sleep_for(10ms);
  EXPECT_EQ(m.request(0x010, {0x02}, "016:").substr(17, 5), "01 80");
  emu->apply_fault("ati-offset=0,0,400");
  std::this_thread::sleep_for(10ms);
  EXPECT_EQ(m.request(0x010, {0x02}, "016:").substr(5, 5), "FF 7F");
  emu->apply_fault("ati-silent");
  std::this_thread::sleep_for(10ms);
  m.send(0x010, {0x02});
  EXPECT_TRUE(m.receive(50ms, 100ms).empty());
  emu->apply_fault("clear");
  std::this_thread::sleep_for(10ms);
  const std::string again = m.request(0x010, {0x02}, "016:");
  EXPECT_EQ(again.substr(17, 5), "00 00");
  // The sample number advances once per emulated millisecond.
  unsigned s1a = 0, s1b = 0, s2a = 0, s2b = 0;
  std::sscanf(again.c_str() + 23, "%x %x", &s1a, &s1b);
  std::this_thread::sleep_for(100ms);
  const std::string later = m.request(0x010, {0x02}, "016:");
  std::sscanf(later.c_str() + 23, "%x %x", &s2a, &s2b);
  const int dn = static_cast<std::uint16_t>((s2a | (s2b << 8)) - (s1a | (s1b << 8)));
  EXPECT_GT(dn, 0);  // exactly one per emulated millisecond: CanCellLockstep below
}

TEST_F(CanCell, RefusesBadSwitchLinesWithTheirReason) {
  auto reason = [&](const char* line) {
    try {
      emu->apply_fault(line);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  EXPECT_EQ(reason("can-drop=2"), "fault can-drop: probability must be 0..1, not 2");
  EXPECT_EQ(reason("can-silent=9"), "fault can-silent: no node 9 on the bus (nodes 1-5)");
  EXPECT_EQ(reason("can-drive-fault=1"), "fault can-drive-fault: expected N:CODE, not '1'");
  EXPECT_NE(reason("can-drive-fault=1:xyz").find("expected a number"), std::string::npos);
  EXPECT_NE(reason("can-drive-fault=1:0").find("means no error"), std::string::npos);
  EXPECT_NE(reason("can-melt=1").find("unknown fault switch 'can-melt'"), std::string::npos);
  EXPECT_NE(reason("ati-status=0x10000").find("0..0xFFFF"), std::string::npos);
  EXPECT_NE(reason("can-bus-off=-1").find("seconds must be > 0"), std::string::npos);
  EXPECT_NE(reason("can-boot-late=1:x").find("not a number"), std::string::npos);
  EXPECT_EQ(reason("can-heartbeat-stop=2"), "accepted");
  // The serial switches are refused on a CAN-only cell? No: they parse, the serial side is idle.
}

TEST(CanCellOptions, RefusesAnAtiBoxWithoutABusAndTwoArms) {
  contourd::sim::EmulatorOptions o;
  o.sim.part = contourd::sim::load_part(fs::path(CONTOURD_PARTS_DIR) / "square-60.json");
  o.ati_can = true;
  o.force_link = "/tmp/contourd-nowhere-ft300";
  EXPECT_THROW(contourd::sim::CellEmulator{o}, std::invalid_argument);
  o.ati_can = false;
  o.force_link.clear();
  o.can_bus_path = "/tmp/contourd-nowhere-bus";
  o.arm_link = "/tmp/contourd-nowhere-dxl";
  EXPECT_THROW(contourd::sim::CellEmulator{o}, std::invalid_argument);
}

TEST(ContourSimEmulateCan, PrintsTheBusLinesServesAndRemovesTheSocket) {
  std::string t = (fs::temp_directory_path() / "contourd-can-XXXXXX").string();
  ASSERT_TRUE(::mkdtemp(t.data()));
  const fs::path dir = t;
  int out[2];
  ASSERT_EQ(::pipe(out), 0);
  const std::string part = std::string(CONTOURD_PARTS_DIR) + "/square-60.json";
  const std::string bus = (dir / "bus").string();
  const std::string arm = "canopen:unix:" + bus;
  const std::string fifo = (dir / "control").string();
  const pid_t parent = ::getpid();
  const pid_t pid = ::fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    contourd::test::die_with_parent(parent);
    ::dup2(out[1], 1);
    ::close(out[0]);
    ::execl(CONTOUR_SIM_PATH, "contour-sim", "emulate", "--part", part.c_str(), "--arm",
            arm.c_str(), "--force", "ati-can", "--ati-base", "0x020", "--can-nodes", "11..15",
            "--control", fifo.c_str(), static_cast<char*>(nullptr));
    ::_exit(127);
  }
  ::close(out[1]);
  std::string text;
  const auto end = std::chrono::steady_clock::now() + 10s;
  while (text.find("ready\n") == std::string::npos && std::chrono::steady_clock::now() < end) {
    pollfd p{out[0], POLLIN, 0};
    if (::poll(&p, 1, 100) <= 0) continue;
    char buf[256];
    const ssize_t n = ::read(out[0], buf, sizeof buf);
    if (n <= 0) break;
    text.append(buf, static_cast<std::size_t>(n));
  }
  EXPECT_EQ(text, "arm: canopen:unix:" + bus +
                      " (nodes 11-15)\nforce: ati-can base 0x020 on unix:" + bus + "\nready\n");
  {
    Peer m(bus);
    EXPECT_EQ(m.request(0x000, {0x82, 0x0B}, "70B:"), "70B: 00");
    EXPECT_EQ(m.request(0x020, {0x02}, "026:").substr(0, 4), "026:");  // base + 6, after base + 5
    // A switch through the FIFO: node 12 goes silent.
    const int f = ::open(fifo.c_str(), O_WRONLY | O_NONBLOCK);
    ASSERT_GE(f, 0);
    const std::string line = "can-silent=12\n";
    ASSERT_EQ(::write(f, line.data(), line.size()), static_cast<ssize_t>(line.size()));
    ::close(f);
    std::this_thread::sleep_for(50ms);
    m.send(0x000, {0x82, 0x0C});
    EXPECT_TRUE(m.receive(50ms, 150ms).empty());
  }
  ::kill(pid, SIGTERM);
  int status = 0;
  ASSERT_EQ(::waitpid(pid, &status, 0), pid);
  ::close(out[0]);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
  EXPECT_FALSE(fs::exists(fs::symlink_status(bus)));
  fs::remove_all(dir);
}

// ---- figures (printed; the bounds only catch a pathological slowdown)
// ----------------------------

namespace {

/// The contract's configuration for node `n` (COB-IDs 0x200 + n, 0x180 + n), CSP, operational.
void configure_node(Peer& m, std::uint8_t n) {
  const auto r = static_cast<std::uint8_t>(n);         // low byte of 0x200 + n
  const auto t = static_cast<std::uint8_t>(0x80 + n);  // low byte of 0x180 + n
  const auto hi_r = std::uint8_t{0x02}, hi_t = std::uint8_t{0x01};
  const std::vector<std::vector<std::uint8_t>> cmds{
      {0x23, 0x00, 0x14, 0x01, r, hi_r, 0x00, 0x80},
      {0x2F, 0x00, 0x16, 0x00, 0x00, 0, 0, 0},
      {0x23, 0x00, 0x16, 0x01, 0x10, 0x00, 0x40, 0x60},
      {0x23, 0x00, 0x16, 0x02, 0x20, 0x00, 0x7A, 0x60},
      {0x2F, 0x00, 0x16, 0x00, 0x02, 0, 0, 0},
      {0x2F, 0x00, 0x14, 0x02, 0x01, 0, 0, 0},
      {0x23, 0x00, 0x14, 0x01, r, hi_r, 0x00, 0x00},
      {0x23, 0x00, 0x18, 0x01, t, hi_t, 0x00, 0xC0},
      {0x2F, 0x00, 0x1A, 0x00, 0x00, 0, 0, 0},
      {0x23, 0x00, 0x1A, 0x01, 0x10, 0x00, 0x41, 0x60},
      {0x23, 0x00, 0x1A, 0x02, 0x20, 0x00, 0x64, 0x60},
      {0x2F, 0x00, 0x1A, 0x00, 0x02, 0, 0, 0},
      {0x2F, 0x00, 0x18, 0x02, 0x01, 0, 0, 0},
      {0x23, 0x00, 0x18, 0x01, t, hi_t, 0x00, 0x40},
      {0x2F, 0x60, 0x60, 0x00, 0x08, 0, 0, 0}};
  char prefix[8];
  std::snprintf(prefix, sizeof prefix, "%03X: 60", 0x580 + n);
  for (const auto& c : cmds) ASSERT_EQ(m.request(0x600 + n, c, prefix).substr(0, 7), prefix);
  m.send(0x000, {0x01, n});
}

}  // namespace

// Wall-time throughput of this machine: run and reported by scripts/bench (ctest skips it).
TEST_F(CanCell, DISABLED_FiguresPdoRoundTripAndServingCostWithFiveDrivesAtOneKilohertz) {
  Peer m(bus());
  std::this_thread::sleep_for(20ms);
  for (std::uint8_t n = 1; n <= 5; ++n) configure_node(m, n);
  std::this_thread::sleep_for(10ms);
  m.receive(5ms, 20ms);
  std::vector<double> rtt_us;
  const auto idle0 = emu->stats();
  std::this_thread::sleep_for(300ms);
  const auto before = emu->stats();
  const double idle_us = (before.serve_cpu_s - idle0.serve_cpu_s) * 1e6 /
                         static_cast<double>(before.world_steps - idle0.world_steps);
  const auto wall0 = std::chrono::steady_clock::now();
  const int cycles = 1000;
  std::size_t tpdos = 0;
  for (int c = 0; c < cycles; ++c) {
    const auto t0 = std::chrono::steady_clock::now();
    // Target = 0 with cw 0x0006: the drives stay in Ready to switch on (nothing moves).
    for (std::uint8_t n = 1; n <= 5; ++n) m.send(0x200 + n, rpdo(0x0006, 0));
    m.send(0x080, {});
    std::size_t got = 0;
    while (got < 5) {
      const auto r = m.receive_one(20ms);
      if (!r) break;
      got += (*r >> 7) == 0x180 >> 7 && *r >= 0x181 && *r <= 0x185;
    }
    tpdos += got;
    if (got == 5)
      rtt_us.push_back(
          std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count());
    std::this_thread::sleep_until(t0 + 1ms);
  }
  const double wall_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - wall0).count();
  const auto after = emu->stats();
  ASSERT_FALSE(rtt_us.empty());
  std::sort(rtt_us.begin(), rtt_us.end());
  const double cpu_per_ms_us = (after.serve_cpu_s - before.serve_cpu_s) * 1e6 /
                               static_cast<double>(after.world_steps - before.world_steps);
  std::printf(
      "[ figures  ] %d cycles of 5 RPDOs + SYNC -> 5 TPDOs in %.2f s: round trip median %.0f us, "
      "p99 %.0f us, max %.0f us; %zu/%d TPDOs; serving thread %.1f us CPU per emulated ms "
      "(%.1f %% of a core; %.1f us with no traffic)\n",
      cycles, wall_s, rtt_us[rtt_us.size() / 2], rtt_us[rtt_us.size() * 99 / 100], rtt_us.back(),
      tpdos, 5 * cycles, cpu_per_ms_us, cpu_per_ms_us / 10.0, idle_us);
}

TEST_F(CanCell, FiguresHubForwardsFramesBetweenTwoPeers) {
  Peer a(bus());
  const int b_fd = [&] {
    const int fd = ::socket(AF_UNIX, SOCK_SEQPACKET | SOCK_CLOEXEC, 0);
    ::sockaddr_un addr{};
    addr.sun_family = AF_UNIX;
    std::strncpy(addr.sun_path, bus().c_str(), sizeof addr.sun_path - 1);
    EXPECT_EQ(::connect(fd, reinterpret_cast<::sockaddr*>(&addr), sizeof addr), 0);
    return fd;
  }();
  std::this_thread::sleep_for(20ms);
  const int n = 50000;
  std::atomic<int> received{0};
  std::thread reader([&] {
    std::uint8_t rec[16];
    while (received < n) {
      pollfd p{b_fd, POLLIN, 0};
      if (::poll(&p, 1, 500) <= 0) break;
      if (::recv(b_fd, rec, sizeof rec, 0) != 16) break;
      ++received;
    }
  });
  const auto t0 = std::chrono::steady_clock::now();
  // A window of 1000 frames in flight (the hub queues for a slow reader, but only so far: a
  // SocketCAN receive queue is bounded too).
  for (int i = 0; i < n; ++i) {
    while (i - received.load() > 1000) std::this_thread::yield();
    a.send(0x123, {static_cast<std::uint8_t>(i), static_cast<std::uint8_t>(i >> 8)});
  }
  reader.join();
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  ::close(b_fd);
  std::printf(
      "[ figures  ] hub: %d of %d frames forwarded peer to peer in %.3f s = %.0f frames/s "
      "(overruns %llu)\n",
      received.load(), n, s, received / s,
      static_cast<unsigned long long>(emu->stats().can_overruns));
  EXPECT_EQ(received.load(), n);
}

TEST_F(CanopenDrives, FiguresServerCostOfOneCycleWithFiveDrives) {
  power_up();
  // Enable all five in CSP by SDO; RPDO1/TPDO1 mapped as the contract says, for every node.
  for (std::uint8_t n = 1; n <= 5; ++n) {
    const auto r = n, tp = static_cast<std::uint8_t>(0x80 + n);
    const std::uint32_t sdo = 0x600U + n;
    for (const auto& c :
         std::vector<std::vector<std::uint8_t>>{{0x23, 0x00, 0x14, 0x01, r, 0x02, 0x00, 0x80},
                                                {0x23, 0x00, 0x16, 0x01, 0x10, 0x00, 0x40, 0x60},
                                                {0x23, 0x00, 0x16, 0x02, 0x20, 0x00, 0x7A, 0x60},
                                                {0x2F, 0x00, 0x16, 0x00, 0x02, 0, 0, 0},
                                                {0x2F, 0x00, 0x14, 0x02, 0x01, 0, 0, 0},
                                                {0x23, 0x00, 0x14, 0x01, r, 0x02, 0x00, 0x00},
                                                {0x23, 0x00, 0x18, 0x01, tp, 0x01, 0x00, 0xC0},
                                                {0x23, 0x00, 0x1A, 0x01, 0x10, 0x00, 0x41, 0x60},
                                                {0x23, 0x00, 0x1A, 0x02, 0x20, 0x00, 0x64, 0x60},
                                                {0x2F, 0x00, 0x1A, 0x00, 0x02, 0, 0, 0},
                                                {0x2F, 0x00, 0x18, 0x02, 0x01, 0, 0, 0},
                                                {0x23, 0x00, 0x18, 0x01, tp, 0x01, 0x00, 0x40},
                                                {0x2F, 0x60, 0x60, 0x00, 0x08, 0, 0, 0}}) {
      out.clear();
      Frame f;
      f.id = sdo;
      f.len = 8;
      std::copy(c.begin(), c.end(), f.data.begin());
      server.receive(f, t, out);
      ASSERT_EQ(out.size(), 1u);
      ASSERT_EQ(out[0].data[0], 0x60) << str(out[0]);
    }
  }
  send(0x000, {0x01, 0x00});
  const int cycles = 10000;
  const auto t0 = std::chrono::steady_clock::now();
  std::size_t tpdos = 0;
  for (int c = 0; c < cycles; ++c) {
    out.clear();
    const std::uint16_t cw = c < 10 ? 0x06 : c < 20 ? 0x07 : 0x0F;
    for (std::uint8_t n = 1; n <= 5; ++n) {
      const auto v = static_cast<std::uint32_t>(kQ0Counts + (c % 200));
      server.receive(
          frame(0x200 + n, {static_cast<std::uint8_t>(cw), 0, static_cast<std::uint8_t>(v),
                            static_cast<std::uint8_t>(v >> 8), 0, 0}),
          t, out);
    }
    server.receive(frame(0x080, {}), t, out);
    tpdos += out.size();
    t += 0.001;
    server.tick(t, out);
    world_step();
  }
  const double us =
      std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count() /
      cycles;
  std::printf(
      "[ figures  ] CAN server: %.2f us per 1 ms cycle (5 RPDOs, SYNC, 5 TPDOs, tick, step)\n", us);
  EXPECT_EQ(tpdos, static_cast<std::size_t>(5 * cycles));
  EXPECT_EQ(server.drive_state(5), State::kOperationEnabled);
}

TEST(CanBusPaced, FramesTakeTheirBitTimeAndTheLowestIdentifierWins) {
  std::string tmp = (fs::temp_directory_path() / "contourd-can-XXXXXX").string();
  ASSERT_TRUE(::mkdtemp(tmp.data()));
  const fs::path dir = tmp;
  {
    contourd::sim::EmulatorOptions o;
    o.sim.part = contourd::sim::load_part(fs::path(CONTOURD_PARTS_DIR) / "square-60.json");
    o.can_bus_path = (dir / "bus").string();
    o.ati_can = true;
    o.can_bitrate = 5000;  // 5 kbit/s: an 8-byte frame is 135 bits (worst-case stuffing) = 27 ms
    contourd::sim::CellEmulator emu(o);
    emu.start();
    Peer a(o.can_bus_path), b(o.can_bus_path);
    // The five power-up boot-ups (1 byte: 65 bits = 13 ms each) go out first.
    EXPECT_EQ(b.receive(60ms, 500ms).size(), 5u);
    a.receive(5ms, 10ms);
    const auto t0 = std::chrono::steady_clock::now();
    a.send(0x700, {1, 2, 3, 4, 5, 6, 7, 8});
    std::this_thread::sleep_for(10ms);  // on the wire before the others are ready
    a.send(0x300, {1, 2, 3, 4, 5, 6, 7, 8});
    a.send(0x100, {1, 2, 3, 4, 5, 6, 7, 8});
    std::vector<std::uint32_t> order;
    std::vector<double> at_ms;
    while (order.size() < 3) {
      const auto id = b.receive_one(500ms);
      if (!id) break;
      order.push_back(*id);
      at_ms.push_back(
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    }
    // 0x700 was on the wire first; of the two waiting, 0x100 wins the arbitration (frames
    // ready at the same time go lowest identifier first too).
    EXPECT_EQ(order, (std::vector<std::uint32_t>{0x700, 0x100, 0x300}));
    ASSERT_EQ(at_ms.size(), 3u);
    EXPECT_GT(at_ms[0], 26.0);  // exact times on manual time: CanBusPacedLockstep below
    EXPECT_GT(at_ms[2], 80.0);
    // ATI request (1 byte: 65 bits) and two 8-byte replies: 67 ms until reply 2.
    const auto t1 = std::chrono::steady_clock::now();
    EXPECT_EQ(a.request(0x010, {0x02}, "016:").substr(0, 4), "016:");
    const double ati_ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t1).count();
    EXPECT_GT(ati_ms, 66.0);
    std::this_thread::sleep_for(20ms);
    EXPECT_NEAR(emu.stats().can_bus_busy_s, 5 * 0.013 + 3 * 0.027 + 0.013 + 2 * 0.027, 1e-6);
  }
  fs::remove_all(dir);
}

// Wall-time throughput of this machine: run and reported by scripts/bench (ctest skips it). The
// wire's exact times are CanBusPacedLockstep's and test_can_drivers' OneMegabitBus test.
TEST(CanBusPaced, DISABLED_FiguresFiveDrivesAtOneMegabitPerSecond) {
  std::string tmp = (fs::temp_directory_path() / "contourd-can-XXXXXX").string();
  ASSERT_TRUE(::mkdtemp(tmp.data()));
  const fs::path dir = tmp;
  {
    contourd::sim::EmulatorOptions o;
    o.sim.part = contourd::sim::load_part(fs::path(CONTOURD_PARTS_DIR) / "square-60.json");
    o.can_bus_path = (dir / "bus").string();
    o.can_bitrate = 1000000;
    contourd::sim::CellEmulator emu(o);
    emu.start();
    Peer m(o.can_bus_path);
    std::this_thread::sleep_for(20ms);
    for (std::uint8_t n = 1; n <= 5; ++n) configure_node(m, n);
    std::this_thread::sleep_for(20ms);
    m.receive(5ms, 20ms);
    for (const double rate_hz : {500.0, 800.0, 1000.0}) {
      m.receive(50ms, 3000ms);  // the bus is idle again (the last rate's backlog is gone)
      const auto period = std::chrono::duration<double>(1.0 / rate_hz);
      const int cycles = static_cast<int>(0.4 * rate_hz);
      int complete = 0;
      const double busy0 = emu.stats().can_bus_busy_s;
      const auto w0 = std::chrono::steady_clock::now();
      auto next = w0;
      for (int c = 0; c < cycles; ++c) {
        for (std::uint8_t n = 1; n <= 5; ++n) m.send(0x200 + n, rpdo(0x0006, 0));
        m.send(0x080, {});
        next += std::chrono::duration_cast<std::chrono::steady_clock::duration>(period);
        int got = 0;
        while (std::chrono::steady_clock::now() < next) {
          const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
              next - std::chrono::steady_clock::now());
          const auto id = m.receive_one(std::max(left, 1ms));
          if (id && *id >= 0x181 && *id <= 0x185) ++got;
        }
        complete += got >= 5;
      }
      const double wall_s =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - w0).count();
      const double busy_s = emu.stats().can_bus_busy_s - busy0;
      std::printf(
          "[ figures  ] 1 Mbit/s, 5 drives, 5 RPDOs + SYNC at %.0f Hz: %d of %d periods got all 5 "
          "TPDOs "
          "in time; the bus carried %.0f us per period of %.0f us (over %.2f s)\n",
          rate_hz, complete, cycles, busy_s * 1e6 / cycles, 1e6 / rate_hz, wall_s);
    }
  }
  fs::remove_all(dir);
}

// ---- the CAN side on manual time (ClockedCanCell): exact times and counts -------------------

namespace {

/// A raw node on the lock-step cell's in-memory bus: what it receives, with the clock time.
struct LockstepPeer {
  explicit LockstepPeer(contourd::sim::detail::ClockedCanCell& c) : cell(c) {
    io.start();
    io.run([this] {
      ch = cell.channel_factory()(io.context());
      listen();
    });
  }
  ~LockstepPeer() {
    io.run([this] { ch.reset(); });
    io.stop();
  }
  void listen() {
    ch->async_read([this](std::error_code ec, const contourd::drivers::can::TimedFrame& tf) {
      if (ec) return;
      {
        std::lock_guard lock(mutex);
        got.emplace_back(text(tf.frame), clock_now());
      }
      listen();
    });
  }
  static std::string text(const Frame& f) {
    char buf[64];
    int n = std::snprintf(buf, sizeof buf, "%03X:", static_cast<unsigned>(f.id & 0x7FF));
    for (std::size_t i = 0; i < f.len; ++i)
      n += std::snprintf(buf + n, sizeof buf - static_cast<std::size_t>(n), " %02X", f.data[i]);
    return buf;
  }
  contourd::drivers::Clock::Duration clock_now() const {
    return contourd::drivers::from_seconds(cell.now_s());
  }
  /// Sends and lets the bus settle: the nodes' answers are in (unpaced: at once).
  void send(std::uint32_t id, const std::vector<std::uint8_t>& data) {
    Frame f;
    f.id = id;
    f.len = static_cast<std::uint8_t>(data.size());
    std::copy(data.begin(), data.end(), f.data.begin());
    io.run([&] { (void)ch->try_write(f); });
    cell.settle();
  }
  /// The first frame since the last take() starting with `prefix` ("" if none); clears.
  std::string take(const std::string& prefix) {
    std::lock_guard lock(mutex);
    std::string r;
    for (const auto& [t, at] : got) {
      if (r.empty() && t.rfind(prefix, 0) == 0) r = t;
    }
    got.clear();
    return r;
  }
  std::string request(std::uint32_t id, const std::vector<std::uint8_t>& data,
                      const std::string& prefix) {
    (void)take("");
    send(id, data);
    return take(prefix);
  }
  /// Clock time of the first received frame starting with `prefix`, or -1 ns.
  contourd::drivers::Clock::Duration when(const std::string& prefix) {
    std::lock_guard lock(mutex);
    for (const auto& [t, at] : got) {
      if (t.rfind(prefix, 0) == 0) return at;
    }
    return contourd::drivers::Clock::Duration(-1);
  }

  contourd::sim::detail::ClockedCanCell& cell;
  contourd::drivers::IoExecutor io;
  std::unique_ptr<contourd::drivers::can::CanChannel> ch;
  std::mutex mutex;
  std::vector<std::pair<std::string, contourd::drivers::Clock::Duration>> got;
};

class CanCellLockstep : public ::testing::Test {
 protected:
  explicit CanCellLockstep(std::uint32_t bitrate = 0) {
    contourd::sim::EmulatorOptions o;
    o.can_bitrate = bitrate;
    o.sim.part = contourd::sim::load_part(fs::path(CONTOURD_PARTS_DIR) / "square-60.json");
    o.sim.force_noise_sigma_n = 0.0;
    o.sim.torque_noise_sigma_nm = 0.0;
    o.canopen_arm = true;
    o.ati_can = true;
    cell = std::make_unique<contourd::sim::detail::ClockedCanCell>(o, &clock);
    peer = std::make_unique<LockstepPeer>(*cell);
    cell->start();
    cell->settle();
  }
  ~CanCellLockstep() override { peer.reset(); }
  contourd::drivers::ManualClock clock;
  std::unique_ptr<contourd::sim::detail::ClockedCanCell> cell;
  std::unique_ptr<LockstepPeer> peer;
};

}  // namespace

TEST_F(CanCellLockstep, EverySyncAtOneKilohertzIsAnsweredAndTheTargetsMoveTheOdeJoint) {
  auto& m = *peer;
  ASSERT_EQ(m.request(0x000, {0x82, 0x01}, "701:"), "701: 00");
  // node 1: RPDO1 = controlword + target, TPDO1 = statusword + actual, both on SYNC; CSP.
  const std::vector<std::vector<std::uint8_t>> cmds{
      {0x23, 0x00, 0x14, 0x01, 0x01, 0x02, 0x00, 0x80},
      {0x2F, 0x00, 0x16, 0x00, 0x00, 0, 0, 0},
      {0x23, 0x00, 0x16, 0x01, 0x10, 0x00, 0x40, 0x60},
      {0x23, 0x00, 0x16, 0x02, 0x20, 0x00, 0x7A, 0x60},
      {0x2F, 0x00, 0x16, 0x00, 0x02, 0, 0, 0},
      {0x2F, 0x00, 0x14, 0x02, 0x01, 0, 0, 0},
      {0x23, 0x00, 0x14, 0x01, 0x01, 0x02, 0x00, 0x00},
      {0x23, 0x00, 0x18, 0x01, 0x81, 0x01, 0x00, 0xC0},
      {0x2F, 0x00, 0x1A, 0x00, 0x00, 0, 0, 0},
      {0x23, 0x00, 0x1A, 0x01, 0x10, 0x00, 0x41, 0x60},
      {0x23, 0x00, 0x1A, 0x02, 0x20, 0x00, 0x64, 0x60},
      {0x2F, 0x00, 0x1A, 0x00, 0x02, 0, 0, 0},
      {0x2F, 0x00, 0x18, 0x02, 0x01, 0, 0, 0},
      {0x23, 0x00, 0x18, 0x01, 0x81, 0x01, 0x00, 0x40},
      {0x2F, 0x60, 0x60, 0x00, 0x08, 0, 0, 0}};
  for (const auto& c : cmds) ASSERT_EQ(m.request(0x601, c, "581:").substr(0, 7), "581: 60");
  m.send(0x000, {0x01, 0x01});
  const std::string a = m.request(0x601, {0x40, 0x64, 0x60, 0x00, 0, 0, 0, 0}, "581: 43 64 60");
  ASSERT_FALSE(a.empty());
  unsigned b[4];
  std::sscanf(a.c_str() + 17, "%x %x %x %x", &b[0], &b[1], &b[2], &b[3]);
  const auto start = static_cast<std::int32_t>(b[0] | (b[1] << 8) | (b[2] << 16) | (b[3] << 24));
  const double q0 = cell->joint_positions_rad()[0];
  const std::int32_t delta = 2086;  // 0.1 rad
  int cycles = 0, tpdos = 0;
  std::string last;
  auto cycle = [&](std::uint16_t cw, std::int32_t target) {
    (void)m.take("");
    m.send(0x201, rpdo(cw, target));
    m.send(0x080, {});
    const std::string t = m.take("181:");
    ++cycles;
    if (!t.empty()) {
      ++tpdos;
      last = t;
    }
    cell->step();
  };
  for (std::uint16_t cw : {0x06, 0x07, 0x0F}) {
    for (int i = 0; i < 5; ++i) cycle(cw, start);
  }
  EXPECT_EQ(last.substr(0, 10), "181: 37 12") << last;
  for (int i = 1; i <= 200; ++i) cycle(0x0F, start + delta * i / 200);
  for (int i = 0; i < 300; ++i) cycle(0x0F, start + delta);
  EXPECT_EQ(tpdos, cycles);  // every SYNC answered at its instant
  EXPECT_NEAR(cell->joint_positions_rad()[0] - q0, 0.1, 0.002);
}

TEST_F(CanCellLockstep, BootLateComesItsDelayAfterTheReset) {
  cell->run_on_io([](auto* s, auto*, auto&) { s->set_boot_late(2, 0.3); });
  (void)peer->take("");
  const auto t0 = clock.now();
  peer->send(0x000, {0x82, 0x02});
  EXPECT_TRUE(cell->run_until([&] { return peer->when("702:").count() >= 0; }, 1s));
  EXPECT_EQ(peer->when("702: 00") - t0, 300ms);
}

TEST_F(CanCellLockstep, AtiSampleNumberAdvancesOncePerEmulatedMillisecond) {
  auto sample = [&] {
    const std::string r = peer->request(0x010, {0x02}, "016:");
    unsigned lo = 0, hi = 0;
    std::sscanf(r.c_str() + 23, "%x %x", &lo, &hi);
    return static_cast<std::uint16_t>(lo | (hi << 8));
  };
  const auto s1 = sample();
  cell->run_for(100ms);
  EXPECT_EQ(static_cast<std::uint16_t>(sample() - s1), 100);
}

/// Paced at 5 kbit/s on manual time (200 us per bit): the wire's times are exact. A 1-byte
/// frame is 65 bits (13 ms), an 8-byte one 135 bits (27 ms).
class CanBusPacedLockstep : public CanCellLockstep {
 protected:
  CanBusPacedLockstep() : CanCellLockstep(5000) {}
};

TEST_F(CanBusPacedLockstep, FramesTakeTheirBitTimeAndTheLowestIdentifierWins) {
  // The five power-up boot-ups go out one after the other, 13 ms each.
  cell->run_for(100ms);
  std::vector<contourd::drivers::Clock::Duration> boots;
  for (const auto& r : cell->bus_record()) {
    if (r.from_node) boots.push_back(r.t);
  }
  ASSERT_EQ(boots.size(), 5u);
  for (std::size_t i = 0; i < boots.size(); ++i) EXPECT_EQ(boots[i], (i + 1) * 13ms) << i;
  EXPECT_DOUBLE_EQ(cell->wire_busy_s(), 5 * 0.013);
  // A peer's 8-byte frame goes on the idle wire at once (27 ms); 10 ms later an SDO upload to
  // node 1 (0x601) and the box's request (0x010) are both ready: 0x010 wins when the wire is
  // free (27 -> 40 ms); its replies, ready at 40 ms, win over the waiting 0x601 (40 -> 67 ->
  // 94 ms); then 0x601 (94 -> 121 ms) and the node's answer (121 -> 148 ms).
  (void)peer->take("");
  const auto t0 = clock.now();
  peer->send(0x700, {1, 2, 3, 4, 5, 6, 7, 8});
  cell->run_for(10ms);
  peer->send(0x601, {0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0});
  peer->send(0x010, {0x02});
  cell->run_for(200ms);
  EXPECT_EQ(peer->when("015:") - t0, 67ms);
  EXPECT_EQ(peer->when("016:") - t0, 94ms);
  EXPECT_EQ(peer->when("581: 43 00 10 00") - t0, 148ms);
  EXPECT_DOUBLE_EQ(cell->wire_busy_s(), 5 * 0.013 + 0.027 + 0.013 + 0.027 + 3 * 0.027);
}
