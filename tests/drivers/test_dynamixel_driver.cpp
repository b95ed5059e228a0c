// The Dynamixel arm driver against the emulated servo chain (Protocol 2.0 over a pty, backed by
// the ODE arm): bring-up, cyclic exchange, limits, the stale-command hold, every fault switch,
// reconnect after a hang-up, and the achieved cycle rate.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <future>
#include <memory>
#include <mutex>
#include <numbers>
#include <thread>

#include "contourd/drivers/dynamixel/arm_driver.hpp"
#include "contourd/drivers/dynamixel/protocol.hpp"
#include "contourd/drivers/hardware_backend.hpp"
#include "contourd/drivers/manual_clock.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "emulated_cell.hpp"
#include "pty_peer.hpp"

namespace dxl = contourd::drivers::dynamixel;
using contourd::drivers::DeviceState;
using contourd::drivers::JointCommand;
using contourd::drivers::JointState;
using contourd::testing::EmulatedCell;
using contourd::testing::LogLines;
using contourd::testing::wait_until;

namespace {

constexpr double kCountRad = 2.0 * std::numbers::pi / 4096.0;

/// A driver brought up on the emulated cell.
class DynamixelDriver : public ::testing::Test {
 protected:
  void bring_up(dxl::ArmConfig c) {
    arm = std::make_unique<dxl::DynamixelArm>(std::move(c));
    ASSERT_FALSE(arm->configure()) << arm->last_error();
    ASSERT_FALSE(arm->activate()) << arm->last_error();
    ASSERT_TRUE(wait_until([&] { return arm->read(js); }, 1.0)) << arm->last_error();
  }
  void bring_up() { bring_up(cell.arm_config(log)); }

  JointState measure() {
    (void)arm->read(js);
    return js;
  }
  /// Keeps writing `cmd` for `seconds` (as the tracker would, at 1 kHz).
  void hold_command(const JointCommand& cmd, double seconds) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
    while (std::chrono::steady_clock::now() < end) {
      (void)arm->write(cmd);
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
  }
  /// Writes `cmd` until joint `j` reads `target_rad` (within 1.5 counts) or `timeout_s` passes
  /// (a loaded machine may run the emulated world slower than real time).
  void drive_until(const JointCommand& cmd, std::size_t j, double target_rad,
                   double timeout_s = 3.0) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    while (std::chrono::steady_clock::now() < end) {
      (void)arm->write(cmd);
      if (arm->read(js) && std::abs(js.position_rad[j] - target_rad) < 1.5 * kCountRad) return;
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
  }
  JointCommand command_from(const JointState& s) {
    JointCommand c;
    c.count = s.count;
    c.position_rad = s.position_rad;
    return c;
  }
  bool faults_with(const std::string& text, double timeout_s = 2.0) {
    return wait_until(
        [&] {
          return arm->state() == DeviceState::kFault &&
                 arm->last_error().find(text) != std::string::npos;
        },
        timeout_s);
  }

  EmulatedCell cell;
  LogLines log;
  std::unique_ptr<dxl::DynamixelArm> arm;
  JointState js;
};

}  // namespace

TEST(DynamixelUnits, CountsAndRadiansRoundTripWithOffsetDirectionAndGear) {
  dxl::JointConfig j;
  j.zero_offset_counts = 1000;
  j.direction = -1;
  j.gear_ratio = 2.0;
  EXPECT_EQ(dxl::rad_to_counts(j, 4096, 0.0), 1000);
  // A quarter joint turn is half a motor turn, counted downwards.
  EXPECT_EQ(dxl::rad_to_counts(j, 4096, std::numbers::pi / 2), 1000 - 2048);
  for (const int c : {-3000, -1, 0, 7, 2048, 4095}) {
    EXPECT_EQ(dxl::rad_to_counts(j, 4096, dxl::counts_to_rad(j, 4096, c)), c);
  }
}

TEST(DynamixelConfig, RejectsBadConfigurationsNamingTheField) {
  dxl::ArmConfig c;
  c.serial.path = "/dev/null";
  EXPECT_THROW(dxl::validate(c), std::invalid_argument);  // no joints
  c.joints.resize(2);
  c.joints[1].id = c.joints[0].id;
  try {
    dxl::validate(c);
    FAIL() << "duplicate IDs accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("joints[1].id 1 repeats joints[0]"), std::string::npos)
        << e.what();
  }
  c.joints[1].id = 2;
  c.joints[1].upper_rad = 4.0;  // beyond half a turn from the zero at 2048
  try {
    dxl::validate(c);
    FAIL() << "limits outside position mode accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("joints[1]: limits"), std::string::npos) << e.what();
  }
}

TEST_F(DynamixelDriver, BringsUpEveryServoWithoutMovingAnyJoint) {
  const auto before = cell.emu->joint_positions_rad();
  bring_up();
  const auto info = arm->servo_info();
  ASSERT_EQ(info.size(), 5u);
  EXPECT_EQ(info[2], "servo 3 (joint 3): model 1020, firmware 46");
  // Nothing is commanded: 300 ms later every joint is where it was before torque on.
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  const auto now = measure();
  ASSERT_TRUE(now.ok);
  for (std::size_t i = 0; i < before.size(); ++i) {
    EXPECT_NEAR(now.position_rad[i], before[i], kCountRad) << "joint " << i + 1;
  }
  EXPECT_TRUE(log.contains("active: torque on")) << log.all();
  EXPECT_EQ(cell.emu->stats().reboots, 0u);
}

TEST_F(DynamixelDriver, TheJointsFollowTheCommands) {
  bring_up();
  const JointState start = measure();
  JointCommand cmd = command_from(start);
  cmd.position_rad[0] += 0.10;
  cmd.position_rad[3] -= 0.05;
  drive_until(cmd, 0, cmd.position_rad[0]);
  drive_until(cmd, 3, cmd.position_rad[3]);
  hold_command(cmd, 0.05);
  const JointState end = measure();
  ASSERT_TRUE(end.ok);
  EXPECT_GT(end.seq, start.seq);
  EXPECT_GT(end.t_s, start.t_s);
  for (std::size_t i = 0; i < 5; ++i) {
    EXPECT_NEAR(end.position_rad[i], cmd.position_rad[i], 1.5 * kCountRad) << "joint " << i + 1;
  }
  // The ODE arm itself moved there (the reading is not an echo of the command).
  const auto q = cell.emu->joint_positions_rad();
  EXPECT_NEAR(q[0], cmd.position_rad[0], 1.5 * kCountRad);
  EXPECT_NEAR(q[3], cmd.position_rad[3], 1.5 * kCountRad);
  EXPECT_GT(arm->stats().cycles, 10u);
}

TEST_F(DynamixelDriver, ClampsCommandsIntoTheJointLimitsBeforeSending) {
  auto c = cell.arm_config(log);
  const auto q0 = cell.emu->joint_positions_rad();
  c.joints[0].lower_rad = q0[0] - 0.05;
  c.joints[0].upper_rad = q0[0] + 0.05;
  bring_up(c);
  JointCommand cmd = command_from(measure());
  cmd.position_rad[0] = q0[0] + 0.5;
  drive_until(cmd, 0, q0[0] + 0.05);
  hold_command(cmd, 0.2);
  EXPECT_NEAR(measure().position_rad[0], q0[0] + 0.05, 1.5 * kCountRad);
  EXPECT_NEAR(cell.emu->joint_positions_rad()[0], q0[0] + 0.05, 1.5 * kCountRad);
  EXPECT_GT(arm->stats().clamped_commands, 0u);
}

// On the wall clock over the emulated ODE arm, so a loaded machine can stretch its sleeps past
// the move: DISABLED_ (ctest skips it), run by scripts/bench (section 8), which reports its
// "[ figures ] realtime dynamixel_stale_hold" line. The same properties, exactly, on given
// times: DynamixelOnManualTime.HoldsTheMeasuredPositionExactlyAfterTheStaleCommandTimeout and
// .HoldsWhereTheMoveHadGotKeepsItAndFollowsAFreshCommand.
TEST_F(DynamixelDriver, DISABLED_HoldsTheLastMeasuredPositionWhenTheCommandsStop) {
  bring_up();
  const JointState start = measure();
  JointCommand cmd = command_from(start);
  cmd.position_rad[0] += 0.4;  // a move of about 0.4 s at the joint's speed
  // Under way, then the tracker goes quiet.
  ASSERT_TRUE(wait_until(
      [&] {
        return arm->write(cmd) && arm->read(js) &&
               js.position_rad[0] > start.position_rad[0] + 0.03;
      },
      3.0));
  std::this_thread::sleep_for(std::chrono::milliseconds(600));
  const JointState held = measure();
  EXPECT_EQ(arm->stats().stale_holds, 1u);
  EXPECT_TRUE(log.contains("holding the last measured position")) << log.all();
  // It stopped short of the target, near where it was when the watchdog fired...
  EXPECT_LT(held.position_rad[0], cmd.position_rad[0] - 0.15);
  EXPECT_GT(held.position_rad[0], start.position_rad[0] + 0.02);
  // ...and stays there.
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  const JointState later = measure();
  EXPECT_NEAR(later.position_rad[0], held.position_rad[0], 1.5 * kCountRad);
  std::printf(
      "[ figures ] realtime dynamixel_stale_hold start_rad=%.4f target_rad=%.4f held_rad=%.4f "
      "drift_counts=%.1f stale_holds=%llu\n",
      start.position_rad[0], cmd.position_rad[0], held.position_rad[0],
      (later.position_rad[0] - held.position_rad[0]) / kCountRad,
      static_cast<unsigned long long>(arm->stats().stale_holds));
  // A fresh command is followed again.
  drive_until(cmd, 0, cmd.position_rad[0]);
  EXPECT_NEAR(measure().position_rad[0], cmd.position_rad[0], 1.5 * kCountRad);
}

TEST_F(DynamixelDriver, NamesEveryHardwareErrorBit) {
  bring_up();
  cell.emu->apply_fault("servo-error=1:overheating");
  cell.emu->apply_fault("servo-error=5:voltage");
  ASSERT_TRUE(faults_with("servo 1 (joint 1): hardware error: overheating")) << arm->last_error();
  EXPECT_NE(arm->last_error().find("servo 5 (joint 5): hardware error: input voltage"),
            std::string::npos)
      << arm->last_error();
  ASSERT_FALSE(arm->reset()) << arm->last_error();
  cell.emu->apply_fault("servo-error=2:encoder");
  ASSERT_TRUE(faults_with("servo 2 (joint 2): hardware error: motor encoder")) << arm->last_error();
  ASSERT_FALSE(arm->reset()) << arm->last_error();
  cell.emu->apply_fault("servo-error=4:shock");
  ASSERT_TRUE(faults_with("servo 4 (joint 4): hardware error: electrical shock"))
      << arm->last_error();
}

TEST_F(DynamixelDriver, ReportsAStatusErrorByMeaning) {
  bring_up();
  cell.emu->apply_fault("servo-status-error=2:4");
  ASSERT_TRUE(faults_with("servo 2 (joint 2): status error: data range error"))
      << arm->last_error();
  // The servo keeps answering with the error: reset fails and says why.
  EXPECT_TRUE(arm->reset());
  EXPECT_NE(arm->last_error().find("servo 2 (joint 2): status error"), std::string::npos)
      << arm->last_error();
  cell.emu->apply_fault("servo-status-error=2:0");
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  // A failed reset leaves the driver configured (inactive): activate again.
  if (arm->state() == DeviceState::kFault) {
    ASSERT_FALSE(arm->reset()) << arm->last_error();
  }
  if (arm->state() == DeviceState::kInactive) {
    ASSERT_FALSE(arm->activate()) << arm->last_error();
  }
  EXPECT_EQ(arm->state(), DeviceState::kActive) << arm->last_error();
}

TEST_F(DynamixelDriver, ReportsALostServo) {
  bring_up();
  cell.emu->apply_fault("arm-silent=4");
  ASSERT_TRUE(faults_with("servo 4 (joint 4): lost: no status after 3 tries (sync read"))
      << arm->last_error();
  EXPECT_TRUE(arm->reset());  // still silent
  cell.emu->apply_fault("arm-silent=off");
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  ASSERT_FALSE(arm->reset()) << arm->last_error();
  EXPECT_EQ(arm->state(), DeviceState::kActive);
}

TEST_F(DynamixelDriver, ReportsATimeoutWhenTheLineGoesSilent) {
  bring_up();
  cell.emu->apply_fault("arm-silent");
  ASSERT_TRUE(faults_with("timeout: no status from servos 1,2,3,4,5 after 3 tries (sync read"))
      << arm->last_error();
  cell.emu->apply_fault("arm-silent=off");
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  ASSERT_FALSE(arm->reset()) << arm->last_error();
}

TEST_F(DynamixelDriver, RetriesThroughOccasionalCorruptedBytesAndFaultsOnACorruptLine) {
  bring_up();
  cell.emu->apply_fault("arm-corrupt=0.0001");
  // Waits for a corruption seen, not only a retry: on a busy machine a late reply is retried
  // before any corrupted byte has come.
  EXPECT_TRUE(wait_until(
      [&] {
        const auto st = arm->stats();
        return (st.retries > 0 && st.crc_errors + st.dropped_bytes > 0) ||
               arm->state() != DeviceState::kActive;
      },
      5.0));
  cell.emu->apply_fault("arm-corrupt=0");
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  EXPECT_EQ(arm->state(), DeviceState::kActive) << arm->last_error();
  const auto st = arm->stats();
  EXPECT_GT(st.crc_errors + st.dropped_bytes, 0u);
  EXPECT_GT(st.retries, 0u);
  // Every byte corrupted: nothing valid comes back, the fault says so.
  cell.emu->apply_fault("arm-corrupt=1");
  ASSERT_TRUE(faults_with("after 3 tries (sync read")) << arm->last_error();
  EXPECT_NE(arm->last_error().find("bytes dropped so far"), std::string::npos) << arm->last_error();
}

TEST_F(DynamixelDriver, DroppedBytesAreRetriedAndALineDroppingEverythingTimesOut) {
  bring_up();
  cell.emu->apply_fault("arm-drop=0.0001");
  EXPECT_TRUE(wait_until(
      [&] { return arm->stats().retries > 0 || arm->state() != DeviceState::kActive; }, 5.0));
  cell.emu->apply_fault("arm-drop=0");
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  EXPECT_EQ(arm->state(), DeviceState::kActive) << arm->last_error();
  EXPECT_GT(arm->stats().retries, 0u);
  cell.emu->apply_fault("arm-drop=1");
  ASSERT_TRUE(faults_with("timeout: no status from servos 1,2,3,4,5")) << arm->last_error();
}

TEST_F(DynamixelDriver, ReconnectsAfterAHangUpAndHoldsThePresentPosition) {
  bring_up();
  const JointState before = measure();
  cell.emu->apply_fault("arm-hangup=0.2");
  ASSERT_TRUE(faults_with("serial device hung up", 1.0)) << arm->last_error();
  EXPECT_NE(arm->last_error().find("reconnecting"), std::string::npos);
  ASSERT_TRUE(wait_until([&] { return arm->state() == DeviceState::kActive; }, 3.0))
      << arm->last_error();
  EXPECT_EQ(arm->stats().reconnects, 1u);
  EXPECT_TRUE(log.contains("link lost")) << log.all();
  EXPECT_TRUE(log.contains("reconnected")) << log.all();
  ASSERT_TRUE(wait_until([&] { return arm->read(js); }, 1.0));
  EXPECT_NEAR(js.position_rad[1], before.position_rad[1], 1.5 * kCountRad);
  JointCommand cmd = command_from(js);
  cmd.position_rad[1] += 0.05;
  drive_until(cmd, 1, cmd.position_rad[1]);
  EXPECT_NEAR(measure().position_rad[1], cmd.position_rad[1], 1.5 * kCountRad);
}

TEST_F(DynamixelDriver, RunsBackToBackCyclesAsFastAsThePtyCarries) {
  auto c = cell.arm_config(log);
  c.cycle_period_s = 0.0;
  bring_up(c);
  std::this_thread::sleep_for(std::chrono::milliseconds(1300));
  const auto st = arm->stats();
  RecordProperty("cycle_rate_hz", std::to_string(st.cycle_rate_hz));
  RecordProperty("round_trip_ms", std::to_string(st.round_trip_s * 1e3));
  RecordProperty("mean_round_trip_ms", std::to_string(st.mean_round_trip_s * 1e3));
  std::printf(
      "dynamixel over pty: %.0f cycles/s (sync write + sync read of 5 servos), sync-read round "
      "trip mean %.3f ms, max %.3f ms\n",
      st.cycle_rate_hz, st.mean_round_trip_s * 1e3, st.max_round_trip_s * 1e3);
  EXPECT_GT(st.cycle_rate_hz, 100.0);
  EXPECT_EQ(arm->state(), DeviceState::kActive) << arm->last_error();
}

/// The emulator paces the line as a half-duplex wire at `baud`: the driver's cycle rate must
/// come out near the computed one (drivers/src/dynamixel/README.md), never above it.
void expect_paced_rate(std::uint32_t baud, double computed_hz) {
  EmulatedCell cell(true, baud);
  LogLines log;
  auto c = cell.arm_config(log);
  c.serial.baud = baud;
  c.cycle_period_s = 0.0;
  dxl::DynamixelArm arm(c);
  ASSERT_FALSE(arm.configure()) << arm.last_error();
  ASSERT_FALSE(arm.activate()) << arm.last_error();
  std::this_thread::sleep_for(std::chrono::milliseconds(2300));
  const auto st = arm.stats();
  std::printf(
      "dynamixel over a pty paced at %u baud: %.1f cycles/s (computed %.1f), sync-read round trip "
      "mean %.3f ms\n",
      baud, st.cycle_rate_hz, computed_hz, st.mean_round_trip_s * 1e3);
  ::testing::Test::RecordProperty("paced_cycle_rate_hz_" + std::to_string(baud),
                                  std::to_string(st.cycle_rate_hz));
  EXPECT_EQ(arm.state(), DeviceState::kActive) << arm.last_error();
  EXPECT_LT(st.cycle_rate_hz, computed_hz * 1.03);
  // Scheduling on a loaded machine only slows it down (2 shared cores at a load average of 15
  // gave 19-46 % of the computed rate at 1 Mbps and 82-94 % at 57 600 bps).
  EXPECT_GT(st.cycle_rate_hz, computed_hz * 0.1);
}

TEST(DynamixelPacedLink, OneMegabitCarriesTheComputedCycleRate) {
  // 163 bytes per cycle, return delay 0: 1630 bits / 1 Mbps = 1.63 ms.
  expect_paced_rate(1'000'000, 1e6 / 1630.0);
}

TEST(DynamixelPacedLink, FactoryBaudCarriesTheComputedCycleRate) {
  expect_paced_rate(57'600, 57600.0 / 1630.0);
}

TEST_F(DynamixelDriver, RefusesASecondDriverOnTheSamePort) {
  bring_up();
  LogLines other_log;
  dxl::DynamixelArm other(cell.arm_config(other_log));
  EXPECT_TRUE(other.configure());
  EXPECT_NE(other.last_error().find("in use by another process"), std::string::npos)
      << other.last_error();
}

TEST(HardwareBackend, RunsBothSerialDriversOnTheEmulatedCell) {
  EmulatedCell cell;
  LogLines log;
  contourd::drivers::HardwareBackend hw(
      dxl::make_dynamixel_arm(cell.arm_config(log)),
      contourd::drivers::ft300::make_ft300_sensor(cell.force_config(log)));
  EXPECT_EQ(hw.name(), "hardware");
  EXPECT_FALSE(hw.lockstep());
  for (contourd::drivers::Device* d :
       {static_cast<contourd::drivers::Device*>(&hw.arm()),
        static_cast<contourd::drivers::Device*>(&hw.force_sensor())}) {
    ASSERT_FALSE(d->configure()) << d->last_error();
    ASSERT_FALSE(d->activate()) << d->last_error();
  }
  JointState js;
  contourd::drivers::ForceReading f;
  ASSERT_TRUE(wait_until([&] { return hw.arm().read(js) && hw.force_sensor().read(f); }, 2.0));
  EXPECT_EQ(js.count, 5u);
  // Both stamped on the backend's clock, within the last moments.
  EXPECT_NEAR(js.t_s, contourd::drivers::to_seconds(hw.clock().now()), 0.2);
  EXPECT_NEAR(f.t_s, contourd::drivers::to_seconds(hw.clock().now()), 0.2);
  EXPECT_LT(f.fz_n, -1.0);  // the part's weight
  for (contourd::drivers::Device* d :
       {static_cast<contourd::drivers::Device*>(&hw.arm()),
        static_cast<contourd::drivers::Device*>(&hw.force_sensor())}) {
    EXPECT_FALSE(d->deactivate());
    EXPECT_FALSE(d->cleanup());
    EXPECT_EQ(d->state(), DeviceState::kUnconfigured);
  }
}

// ---- On manual time: the chain played by the test -------------------------------------------
// The driver runs on a ManualClock; a servo chain played here (XM430 e-manual, Protocol 2.0
// instructions PING 0x01, READ 0x02, WRITE 0x03, REBOOT 0x08, SYNC READ 0x82, SYNC WRITE 0x83)
// answers every instruction on its own thread, a Sync Read kReplyDelay after the request. The
// test moves the clock only while the driver sleeps to its next cycle or waits for a reply that
// will not come, so cycle times, stamps, timeouts and waits are exact.

namespace {

using contourd::drivers::from_seconds;
using contourd::drivers::ManualClock;
using contourd::drivers::to_seconds;
using contourd::testing::driver_waits;
using contourd::testing::eventually;
using contourd::testing::PtyPeer;
using std::chrono::microseconds;
using std::chrono::milliseconds;
using std::chrono::nanoseconds;

constexpr auto kReplyDelay = microseconds(300);  // Sync Read request to the last status
constexpr auto kCycle = milliseconds(1);         // ArmConfig's cycle_period_s

class TestChain {
 public:
  struct Servo {
    std::uint8_t id = 1;
    std::int32_t position_counts = 2048;
    std::uint8_t error = 0;           // ERR byte of its status packets
    std::uint8_t hardware_error = 0;  // Hardware Error Status (70)
    bool silent = false;
    std::int32_t goal_counts = 0;  // the last Sync Write
    std::uint8_t torque = 0;       // Torque Enable (64)
    std::uint8_t mode = 3;         // Operating Mode (11)
    std::uint8_t watchdog = 0;     // Bus Watchdog (98): 0xFF (-1) once tripped
  };

  TestChain(PtyPeer& pty, ManualClock& clock, std::vector<Servo> servos)
      : pty_(pty), clock_(clock), servos_(std::move(servos)), thread_([this] { run(); }) {}
  ~TestChain() {
    done_ = true;
    thread_.join();
  }

  template <typename F>
  auto with(F f) {
    std::lock_guard l(mutex_);
    return f(servos_);
  }
  /// Instructions `inst` received (for servo `id`, or any).
  int received(std::uint8_t inst, int id = -1) const {
    std::lock_guard l(mutex_);
    int n = 0;
    for (const auto& [i, to] : log_) n += i == inst && (id < 0 || to == id);
    return n;
  }
  /// The register writes in the order they came: "write ID ADDRESS VALUE" (WRITE, value little
  /// endian) and "sync write ADDRESS" (SYNC WRITE).
  std::vector<std::string> writes() const {
    std::lock_guard l(mutex_);
    return writes_;
  }
  /// Sync Reads answered (the replies written to the line).
  int sync_reads_answered() const { return sync_reads_answered_.load(); }
  /// Sync Reads of Bus Watchdog (98) received.
  int watchdog_reads() const { return watchdog_reads_.load(); }

 private:
  void run() {
    dxl::PacketParser parser(dxl::PacketParser::Mode::kInstruction);
    while (!done_) {
      auto in = pty_.read_some(0.005);
      std::span<const std::uint8_t> rest(in);
      while (!rest.empty()) {
        rest = rest.subspan(parser.feed(rest));
        dxl::Packet p;
        while (parser.next(p)) answer(p);
      }
    }
  }

  Servo* servo(std::uint8_t id) {
    for (auto& s : servos_) {
      if (s.id == id) return &s;
    }
    return nullptr;
  }

  void status(std::vector<std::uint8_t>& out, const Servo& s, std::vector<std::uint8_t> data) {
    std::array<std::uint8_t, dxl::kMaxPacketBytes> pkt{};
    const auto n = dxl::build_status(s.id, s.error, data, pkt);
    out.insert(out.end(), pkt.begin(), pkt.begin() + static_cast<std::ptrdiff_t>(n));
  }

  static void put_le(std::vector<std::uint8_t>& d, std::size_t at, std::int32_t v) {
    for (int k = 0; k < 4; ++k) d[at + k] = static_cast<std::uint8_t>(v >> (8 * k));
  }

  void answer(const dxl::Packet& p) {
    std::vector<std::uint8_t> out;
    const auto u16 = [&](std::size_t at) {
      return static_cast<std::uint16_t>(p.params[at] | (p.params[at + 1] << 8));
    };
    bool sync_read = false;
    {
      std::lock_guard l(mutex_);
      log_.emplace_back(p.instruction, p.id);
      Servo* s = servo(p.id);
      switch (p.instruction) {
        case 0x01:  // PING: model number 1020 (0x03FC), firmware 46
          if (s && !s->silent) status(out, *s, {0xFC, 0x03, 46});
          break;
        case 0x02: {  // READ address, length
          if (!s || s->silent) break;
          std::vector<std::uint8_t> d(u16(2), 0);
          if (u16(0) == 70 && !d.empty()) d[0] = s->hardware_error;
          if (u16(0) == 64 && !d.empty()) d[0] = s->torque;
          if (u16(0) == 11 && !d.empty()) d[0] = s->mode;
          if (u16(0) == 98 && !d.empty()) d[0] = s->watchdog;
          status(out, *s, d);
          break;
        }
        case 0x03: {  // WRITE address, data
          if (!s || s->silent || p.params.size() < 3) break;
          std::uint32_t v = 0;
          for (std::size_t k = 2; k < p.params.size() && k < 6; ++k)
            v |= static_cast<std::uint32_t>(p.params[k]) << (8 * (k - 2));
          writes_.push_back("write " + std::to_string(s->id) + " " + std::to_string(u16(0)) + " " +
                            std::to_string(v));
          if (u16(0) == 64) s->torque = p.params[2];
          if (u16(0) == 11) s->mode = p.params[2];
          if (u16(0) == 98) s->watchdog = p.params[2];
          status(out, *s, {});
          break;
        }
        case 0x08:  // REBOOT clears the shutdown
          if (s && !s->silent) {
            s->error = 0;
            s->hardware_error = 0;
            status(out, *s, {});
          }
          break;
        case 0x82: {  // SYNC READ address, length, IDs
          sync_read = true;
          const std::uint16_t address = u16(0), length = u16(2);
          if (address == 98) ++watchdog_reads_;
          for (std::size_t k = 4; k < p.params.size(); ++k) {
            Servo* t = servo(p.params[k]);
            if (!t || t->silent) continue;
            std::vector<std::uint8_t> d(length, 0);
            // 126: current (2), velocity (4), position (4); 132: position (4).
            if (address == 126 && length == 10) put_le(d, 6, t->position_counts);
            if (address == 132 && length == 4) put_le(d, 0, t->position_counts);
            if (address == 98 && length == 1) d[0] = t->watchdog;
            status(out, *t, d);
          }
          break;
        }
        case 0x83: {  // SYNC WRITE address, length, then ID + data per servo
          const std::uint16_t length = u16(2);
          writes_.push_back("sync write " + std::to_string(u16(0)));
          for (std::size_t k = 4; k + length < p.params.size() + 1; k += 1 + length) {
            // A tripped servo refuses goals (and Sync Write has no reply to say so).
            if (Servo* t = servo(p.params[k]); t && length == 4 && t->watchdog != 0xFF) {
              t->goal_counts = static_cast<std::int32_t>(
                  p.params[k + 1] | (p.params[k + 2] << 8) | (p.params[k + 3] << 16) |
                  (static_cast<std::uint32_t>(p.params[k + 4]) << 24));
            }
          }
          break;
        }
        default:
          break;
      }
    }
    if (sync_read) clock_.advance(kReplyDelay);
    if (!out.empty()) pty_.write(out);
    if (sync_read) ++sync_reads_answered_;
  }

  PtyPeer& pty_;
  ManualClock& clock_;
  mutable std::mutex mutex_;
  std::vector<Servo> servos_;
  std::vector<std::pair<std::uint8_t, std::uint8_t>> log_;
  std::vector<std::string> writes_;
  std::atomic<int> sync_reads_answered_{0};
  std::atomic<int> watchdog_reads_{0};
  std::atomic<bool> done_{false};
  std::thread thread_;
};

class DynamixelOnManualTime : public ::testing::Test {
 protected:
  DynamixelOnManualTime() : chain(pty, clock, {{1, 2048}, {2, 3000}}) {}

  dxl::ArmConfig config() {
    dxl::ArmConfig c;
    c.serial.path = pty.path();
    c.serial.baud = 1'000'000;
    for (std::uint8_t id : {1, 2}) {
      dxl::JointConfig j;
      j.id = id;
      c.joints.push_back(j);
    }
    c.clock = &clock;
    c.log = log.sink();
    return c;
  }
  void bring_up(const dxl::ArmConfig& c) {
    arm = std::make_unique<dxl::DynamixelArm>(c);
    ASSERT_FALSE(arm->configure()) << arm->last_error();
    ASSERT_FALSE(arm->activate()) << arm->last_error();
    ASSERT_TRUE(at_rest(0));
  }
  /// The cycle after `cycles_before` is done: measured, published, asleep to the next one.
  bool at_rest(std::uint64_t cycles_before) {
    return eventually([&] { return arm->stats().cycles > cycles_before; }) && driver_waits(clock);
  }
  /// Moves the clock on to the next cycle and waits for that cycle to be done.
  void next_cycle() {
    const auto before = arm->stats().cycles;
    clock.advance(kCycle - kReplyDelay);
    ASSERT_TRUE(at_rest(before)) << arm->last_error();
  }
  static JointCommand command_from(const JointState& s) {
    JointCommand c;
    c.count = s.count;
    c.position_rad = s.position_rad;
    return c;
  }
  bool faults_with(const std::string& text) {
    return eventually([&] {
      return arm->state() == DeviceState::kFault &&
             arm->last_error().find(text) != std::string::npos;
    });
  }

  ManualClock clock;
  PtyPeer pty;
  TestChain chain;
  LogLines log;
  std::unique_ptr<dxl::DynamixelArm> arm;
  JointState js;
};

}  // namespace

TEST_F(DynamixelOnManualTime, CyclesOnThePeriodWithExactStampsAndRoundTrips) {
  bring_up(config());
  // Bring-up's Sync Read took kReplyDelay; the first cycle starts there and reads at 2x.
  ASSERT_TRUE(arm->read(js));
  EXPECT_DOUBLE_EQ(js.t_s, to_seconds(2 * kReplyDelay));
  EXPECT_NEAR(js.position_rad[1], (3000 - 2048) * kCountRad, 1e-12);
  constexpr int kCycles = 200;
  for (int k = 1; k <= kCycles; ++k) {
    next_cycle();
    ASSERT_TRUE(arm->read(js));
    // One cycle per period on absolute times: cycle k starts at kReplyDelay + k periods.
    ASSERT_DOUBLE_EQ(js.t_s, to_seconds(2 * kReplyDelay + k * kCycle)) << "cycle " << k;
  }
  const auto st = arm->stats();
  EXPECT_EQ(st.cycles, static_cast<std::uint64_t>(kCycles + 1));
  EXPECT_EQ(st.retries, 0U);
  EXPECT_DOUBLE_EQ(st.round_trip_s, to_seconds(kReplyDelay));
  EXPECT_DOUBLE_EQ(st.max_round_trip_s, to_seconds(kReplyDelay));
  EXPECT_NEAR(st.mean_round_trip_s, to_seconds(kReplyDelay), 1e-15);  // a sum of doubles
  // Bring-up's Sync Read and Sync Write, then one of each per cycle: nothing in between.
  EXPECT_EQ(chain.received(0x82), kCycles + 2);
  EXPECT_EQ(chain.received(0x83), kCycles + 2);
}

TEST_F(DynamixelOnManualTime, HoldsTheMeasuredPositionExactlyAfterTheStaleCommandTimeout) {
  bring_up(config());
  ASSERT_TRUE(arm->read(js));
  JointCommand cmd = command_from(js);
  cmd.position_rad[0] += 100 * kCountRad;
  ASSERT_TRUE(arm->write(cmd));  // at the clock's present time, between two cycles
  const auto written = clock.now();
  const auto stale = from_seconds(dxl::ArmConfig{}.stale_command_timeout_s);
  int commanded = 0;
  while (clock.now() + kCycle - kReplyDelay - written <= stale) {
    next_cycle();
    ++commanded;
    ASSERT_EQ(chain.with([](auto& s) { return s[0].goal_counts; }), 2048 + 100)
        << "cycle " << commanded << " after the command";
  }
  EXPECT_EQ(commanded, 50);  // cycles at 1, 2, ..., 50 ms after the command
  EXPECT_EQ(arm->stats().stale_holds, 0U);
  next_cycle();  // 51 ms: older than the 50 ms timeout
  EXPECT_EQ(chain.with([](auto& s) { return s[0].goal_counts; }), 2048)
      << "holds the measured position";
  EXPECT_EQ(arm->stats().stale_holds, 1U);
  EXPECT_TRUE(log.contains("no command for 50.000000 ms: holding the last measured position"))
      << log.all();
}

TEST_F(DynamixelOnManualTime, HoldsWhereTheMoveHadGotKeepsItAndFollowsAFreshCommand) {
  bring_up(config());
  ASSERT_TRUE(arm->read(js));
  JointCommand cmd = command_from(js);
  cmd.position_rad[0] += 100 * kCountRad;  // servo 1 from 2048 toward 2148
  ASSERT_TRUE(arm->write(cmd));
  const auto written = clock.now();
  const auto stale = from_seconds(dxl::ArmConfig{}.stale_command_timeout_s);
  // The move under way: servo 1 reports 30 counts along when the tracker goes quiet.
  for (int k = 0; k < 10; ++k) next_cycle();
  chain.with([](auto& s) { s[0].position_counts = 2048 + 30; });
  while (clock.now() + kCycle - kReplyDelay - written <= stale) next_cycle();
  ASSERT_EQ(arm->stats().stale_holds, 0U);
  next_cycle();  // the first cycle with the command older than the timeout
  // Held where it was measured: short of the target, past the start.
  EXPECT_EQ(chain.with([](auto& s) { return s[0].goal_counts; }), 2048 + 30);
  EXPECT_EQ(chain.with([](auto& s) { return s[1].goal_counts; }), 3000);
  EXPECT_EQ(arm->stats().stale_holds, 1U);
  // And kept there, counted and logged once, however long the commands stay away.
  for (int k = 0; k < 200; ++k) {
    next_cycle();
    ASSERT_EQ(chain.with([](auto& s) { return s[0].goal_counts; }), 2048 + 30) << "cycle " << k;
  }
  EXPECT_EQ(arm->stats().stale_holds, 1U);
  const std::string all = log.all();
  const std::string hold = "holding the last measured position";
  const auto first = all.find(hold);
  ASSERT_NE(first, std::string::npos) << all;
  EXPECT_EQ(all.find(hold, first + 1), std::string::npos) << all;
  // A fresh command is followed again on the next cycle.
  ASSERT_TRUE(arm->write(cmd));
  next_cycle();
  EXPECT_EQ(chain.with([](auto& s) { return s[0].goal_counts; }), 2148);
  ASSERT_TRUE(arm->read(js));
  EXPECT_NEAR(js.position_rad[0], 30 * kCountRad, 1e-12);
}

TEST_F(DynamixelOnManualTime, ReportsAnOverloadWithTheServoIdAndRecoversByReboot) {
  auto c = config();
  bring_up(c);
  for (int k = 0; k < 3; ++k) next_cycle();
  // The bring-up's reads (torque, mode, return delay) come before.
  const int reads_1 = chain.received(0x02, 1), reads_2 = chain.received(0x02, 2);
  // Servo 2 shuts down for an overload (Hardware Error Status bit 5) and sets the alert bit.
  chain.with([](auto& s) {
    s[1].error = 0x80;
    s[1].hardware_error = 0x20;
  });
  clock.advance(kCycle - kReplyDelay);
  // The cycle that saw the alert reads servo 2's Hardware Error Status and faults at once.
  ASSERT_TRUE(faults_with("hardware error")) << arm->last_error();
  EXPECT_EQ(arm->last_error(), "servo 2 (joint 2): hardware error: overload");
  EXPECT_EQ(chain.received(0x02, 2), reads_2 + 1);
  EXPECT_EQ(chain.received(0x02, 1), reads_1);
  JointState s;
  EXPECT_FALSE(arm->read(s));
  EXPECT_FALSE(arm->write(command_from(js)));
  const int pings = chain.received(0x01);
  const auto cycles = arm->stats().cycles;
  // reset(): REBOOT to servo 2 only, the reboot wait on the clock, then ping and bring-up.
  auto reset = std::async(std::launch::async, [&] { return arm->reset(); });
  // Logged once the REBOOT's reply is in; the driver's next wait is the reboot wait.
  ASSERT_TRUE(eventually([&] { return log.contains("reboot sent to servo 2 (joint 2)"); }));
  ASSERT_TRUE(driver_waits(clock));
  clock.advance(from_seconds(c.reboot_wait_s) - nanoseconds(1));
  EXPECT_EQ(chain.received(0x01), pings) << "pinged before the reboot wait was over";
  EXPECT_EQ(reset.wait_for(std::chrono::seconds(0)), std::future_status::timeout);
  clock.advance(nanoseconds(1));
  ASSERT_FALSE(reset.get()) << arm->last_error();
  EXPECT_EQ(arm->state(), DeviceState::kActive);
  EXPECT_EQ(chain.received(0x08, 2), 1);
  EXPECT_EQ(chain.received(0x08), 1) << "only the faulted servo is rebooted";
  EXPECT_EQ(chain.received(0x01), pings + 2);
  ASSERT_TRUE(at_rest(cycles));
  EXPECT_TRUE(arm->read(s));
}

TEST_F(DynamixelOnManualTime, ReportsALostServoAfterExactlyThreeTimeouts) {
  // One joint, servo 2: the driver waits for no other status, so nothing here depends on when
  // the pty hands a reply over (the chain's wording with answering servos: DynamixelDriver).
  auto c = config();
  c.joints.erase(c.joints.begin());
  bring_up(c);
  next_cycle();
  chain.with([](auto& s) { s[1].silent = true; });
  const auto timeout = from_seconds(c.transaction_timeout_s);
  int answered = chain.sync_reads_answered();
  clock.advance(kCycle - kReplyDelay);  // the next cycle: servo 2 does not answer
  for (int attempt = 1; attempt <= c.retries + 1; ++attempt) {
    ASSERT_TRUE(eventually([&] { return chain.sync_reads_answered() == answered + 1; }));
    ++answered;
    ASSERT_TRUE(driver_waits(clock));
    clock.advance(timeout - kReplyDelay - nanoseconds(1));
    EXPECT_EQ(arm->state(), DeviceState::kActive) << "attempt " << attempt << " ended early";
    EXPECT_EQ(chain.received(0x82), answered) << "attempt " << attempt << " retried early";
    clock.advance(nanoseconds(1));
  }
  ASSERT_TRUE(faults_with("lost")) << arm->last_error();
  EXPECT_EQ(arm->last_error(), "servo 2 (joint 1): lost: no status after 3 tries (sync read)");
  EXPECT_EQ(arm->stats().retries, 2U);
  EXPECT_EQ(chain.received(0x82), answered);
}

namespace {

/// Where `what` is in `v` (v.size() if absent).
std::size_t index_of(const std::vector<std::string>& v, const std::string& what) {
  return static_cast<std::size_t>(std::find(v.begin(), v.end(), what) - v.begin());
}

}  // namespace

TEST_F(DynamixelOnManualTime,
       BringUpAtPowerUpSetsTheModeSeedsTheGoalsThenTorqueOnAndArmsTheWatchdog) {
  bring_up(config());
  const auto w = chain.writes();
  const std::string all = ::testing::PrintToString(w);
  // Torque off already: nothing to turn off; the goals (116) go out before torque on.
  EXPECT_EQ(index_of(w, "write 1 64 0"), w.size()) << all;
  const auto goals = index_of(w, "sync write 116");
  ASSERT_LT(goals, w.size()) << all;
  EXPECT_LT(goals, index_of(w, "write 1 64 1")) << all;
  EXPECT_LT(index_of(w, "write 2 64 1"), w.size()) << all;
  // Bus Watchdog (98): cleared first, armed last at 0.5 s = 25 units of 20 ms.
  EXPECT_EQ(index_of(w, "write 1 98 0"), 0u) << all;
  EXPECT_GT(index_of(w, "write 1 98 25"), index_of(w, "write 1 64 1")) << all;
  EXPECT_LT(index_of(w, "write 2 98 25"), w.size()) << all;
  chain.with([](auto& servos) {
    EXPECT_EQ(servos[0].goal_counts, 2048);
    EXPECT_EQ(servos[1].goal_counts, 3000);
    return 0;
  });
}

TEST_F(DynamixelOnManualTime, BringUpWithTheTorqueOnNeverTurnsItOffAndHoldsThePresentPosition) {
  // A restart after a crash: the servos still hold, torque on, in position mode, where the
  // last run left them.
  chain.with([](auto& servos) {
    for (auto& s : servos) s.torque = 1;
    servos[0].position_counts = 2100;
    return 0;
  });
  bring_up(config());
  const auto w = chain.writes();
  const std::string all = ::testing::PrintToString(w);
  for (const char* id : {"1", "2"}) {
    EXPECT_EQ(index_of(w, std::string("write ") + id + " 64 0"), w.size()) << all;
    EXPECT_EQ(index_of(w, std::string("write ") + id + " 11 3"), w.size()) << all;  // EEPROM
    EXPECT_LT(index_of(w, std::string("write ") + id + " 98 25"), w.size()) << all;
  }
  chain.with([](auto& servos) {
    EXPECT_EQ(servos[0].torque, 1);
    EXPECT_EQ(servos[0].goal_counts, 2100);
    EXPECT_EQ(servos[1].goal_counts, 3000);
    return 0;
  });
  EXPECT_TRUE(log.contains("servo 1 (joint 1): torque already on: holding its present position"))
      << log.all();
  // And it keeps holding there while no command comes.
  next_cycle();
  next_cycle();
  chain.with([](auto& servos) {
    EXPECT_EQ(servos[0].goal_counts, 2100);
    return 0;
  });
}

TEST_F(DynamixelOnManualTime, TorqueOnInAnotherModeIsTheOneCaseThatTurnsItOff) {
  chain.with([](auto& servos) {
    for (auto& s : servos) s.torque = 1;
    servos[1].mode = 1;  // velocity mode: Operating Mode is EEPROM, writable only torque off
    return 0;
  });
  bring_up(config());
  const auto w = chain.writes();
  const std::string all = ::testing::PrintToString(w);
  EXPECT_EQ(index_of(w, "write 1 64 0"), w.size()) << all;
  const auto off = index_of(w, "write 2 64 0");
  ASSERT_LT(off, w.size()) << all;
  EXPECT_LT(off, index_of(w, "write 2 11 3")) << all;
  EXPECT_LT(index_of(w, "write 2 11 3"), index_of(w, "write 2 64 1")) << all;
  EXPECT_TRUE(log.contains("servo 2 (joint 2): torque on in operating mode 1")) << log.all();
}

TEST_F(DynamixelOnManualTime, DeactivateDisarmsTheWatchdogSoTheHoldIsNotAWatchdogError) {
  bring_up(config());
  ASSERT_FALSE(arm->deactivate());
  const auto w = chain.writes();
  const auto armed = index_of(w, "write 1 98 25");
  ASSERT_LT(armed, w.size());
  EXPECT_EQ(w.back(), "write 2 98 0") << ::testing::PrintToString(w);
}

/// Stalls the driver's I/O thread for as long as a test likes: its log sink blocks on the
/// stale-command line (written at the top of a cycle, before the goals), so manual time can
/// move on with nothing said on the bus, as when the thread is descheduled.
class StallOnStaleHold {
 public:
  contourd::drivers::LogSink wrap(contourd::drivers::LogSink inner) {
    return [gate = gate_, inner = std::move(inner)](int level, std::string line) {
      const bool stall = line.find("holding the last measured position") != std::string::npos;
      inner(level, std::move(line));
      if (!stall) return;
      std::unique_lock l(gate->mutex);
      gate->stalled = true;
      gate->changed.notify_all();
      gate->changed.wait(l, [&] { return gate->released; });
    };
  }
  bool stalled() const {
    std::lock_guard l(gate_->mutex);
    return gate_->stalled;
  }
  void release() {
    std::lock_guard l(gate_->mutex);
    gate_->released = true;
    gate_->changed.notify_all();
  }
  ~StallOnStaleHold() { release(); }

 private:
  struct Gate {
    std::mutex mutex;
    std::condition_variable changed;
    bool stalled = false, released = false;
  };
  std::shared_ptr<Gate> gate_ = std::make_shared<Gate>();
};

// The I/O thread stalls longer than the bus watchdog (0.5 s): a servo that tripped stopped and
// takes no goals, and Sync Write would not say so. After a silence of half the watchdog's time
// the driver asks, and faults naming the servo before it sends another goal.
class DynamixelWatchdogStall : public DynamixelOnManualTime {
 protected:
  /// Brings up with a fresh command, then runs on until the stale hold stalls the thread.
  void stall() {
    auto c = config();
    ASSERT_DOUBLE_EQ(c.bus_watchdog_s, 0.5);
    c.log = staller.wrap(c.log);
    bring_up(c);
    ASSERT_TRUE(arm->read(js));
    ASSERT_TRUE(arm->write(command_from(js)));
    next_cycle();
    // Cycle by cycle (small steps: no reply waits past its deadline) past
    // stale_command_timeout_s (50 ms), until the hold's log line stalls the thread.
    for (int i = 0; i < 100 && !staller.stalled(); ++i) {
      const auto before = arm->stats().cycles;
      clock.advance(kCycle - kReplyDelay);
      ASSERT_TRUE(eventually([&] {
        return staller.stalled() || (arm->stats().cycles > before && clock.waiting() >= 1);
      })) << arm->last_error();
    }
    ASSERT_TRUE(staller.stalled()) << arm->last_error();
  }
  long goal_writes() const {
    const auto w = chain.writes();
    return std::count(w.begin(), w.end(), std::string("sync write 116"));
  }
  StallOnStaleHold staller;
};

TEST_F(DynamixelWatchdogStall, ASilenceOfHalfTheWatchdogIsAskedAboutOnceAndOnItGoes) {
  stall();
  const int asked = chain.watchdog_reads();
  clock.advance(milliseconds(300));  // more than half the watchdog, nothing tripped
  const auto cycles = arm->stats().cycles;
  staller.release();
  ASSERT_TRUE(at_rest(cycles)) << arm->last_error();
  EXPECT_EQ(chain.watchdog_reads(), asked + 1);
  next_cycle();
  next_cycle();
  EXPECT_EQ(chain.watchdog_reads(), asked + 1) << "asked once for one silence";
  EXPECT_EQ(arm->state(), DeviceState::kActive) << arm->last_error();
}

TEST_F(DynamixelWatchdogStall, ATripWhileRunningFaultsNamingTheServoBeforeAnotherGoal) {
  stall();
  EXPECT_EQ(chain.watchdog_reads(), 0) << "on time: no question";
  const auto goals_before = goal_writes();
  chain.with([](auto& servos) {
    servos[1].watchdog = 0xFF;  // what servo 2 does after 0.5 s without an instruction
    return 0;
  });
  clock.advance(milliseconds(600));
  staller.release();
  const std::string said = "servo 2 (joint 2): bus watchdog tripped: no instruction for ";
  ASSERT_TRUE(faults_with(said)) << static_cast<int>(arm->state()) << ": " << arm->last_error();
  // The 600 ms stall and the cycle it came into (at most a period).
  const long silent_ms =
      std::stol(arm->last_error().substr(arm->last_error().find(said) + said.size()));
  EXPECT_GE(silent_ms, 600) << arm->last_error();
  EXPECT_LE(silent_ms, 602) << arm->last_error();
  EXPECT_NE(arm->last_error().find("its limit 500 ms (bus_watchdog_s): it stopped where it was "
                                   "and refuses goals; reset() clears it"),
            std::string::npos)
      << arm->last_error();
  EXPECT_EQ(arm->last_error().find("servo 1"), std::string::npos) << arm->last_error();
  EXPECT_EQ(goal_writes(), goals_before) << "a goal was sent to a tripped servo";
  // The driver sets the fault before it logs it (the state first: it is what stops motion).
  EXPECT_TRUE(eventually([&] { return log.contains("fault: " + said); })) << log.all();
  (void)arm->read(js);
  EXPECT_FALSE(js.ok) << "the measurement is not valid once faulted";
}

TEST(DynamixelConfig, BusWatchdogOutsideTheRegistersRangeIsRefused) {
  dxl::ArmConfig c;
  c.serial.path = "/dev/null";
  c.joints.resize(1);
  c.bus_watchdog_s = 3.0;
  try {
    dxl::validate(c);
    FAIL() << "bus_watchdog_s 3 accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("bus_watchdog_s"), std::string::npos) << e.what();
  }
  c.bus_watchdog_s = 0.0;
  EXPECT_NO_THROW(dxl::validate(c));
}

// On the emulated cell: the daemon dies (the driver goes without cleanup), the servos' watchdog
// stops them, and the next run's bring-up holds them where they stopped, torque never off.
TEST_F(DynamixelDriver, RestartAfterACrashHoldsThePositionWithTheTorqueOnAndRearmsTheWatchdog) {
  bring_up();
  JointCommand cmd = command_from(measure());
  cmd.position_rad[0] += 0.10;
  drive_until(cmd, 0, cmd.position_rad[0]);
  hold_command(cmd, 0.05);
  ASSERT_TRUE(wait_until([&] { return cell.emu->stats().bus_watchdog_armed == 5; }, 2.0));
  EXPECT_EQ(cell.emu->stats().bus_watchdog_units_min, 25u);
  EXPECT_EQ(cell.emu->stats().torque_offs, 0u);
  arm.reset();  // no deactivate, no cleanup: the process died
  ASSERT_TRUE(wait_until([&] { return cell.emu->stats().bus_watchdog_trips == 5; }, 10.0))
      << "trips: " << cell.emu->stats().bus_watchdog_trips;
  const auto stopped = cell.emu->joint_positions_rad();
  EXPECT_NEAR(stopped[0], cmd.position_rad[0], 2 * kCountRad);
  bring_up();
  EXPECT_EQ(cell.emu->stats().torque_offs, 0u);
  EXPECT_TRUE(log.contains("torque already on: holding its present position")) << log.all();
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  const auto held = cell.emu->joint_positions_rad();
  for (std::size_t i = 0; i < held.size(); ++i)
    EXPECT_NEAR(held[i], stopped[i], 2 * kCountRad) << "joint " << i + 1;
  ASSERT_TRUE(wait_until([&] { return cell.emu->stats().bus_watchdog_armed == 5; }, 2.0));
  // The trip was cleared: goals are taken again.
  JointCommand back = command_from(measure());
  back.position_rad[0] -= 0.05;
  drive_until(back, 0, back.position_rad[0]);
  EXPECT_NEAR(measure().position_rad[0], back.position_rad[0], 1.5 * kCountRad);
}
