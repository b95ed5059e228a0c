// The CANopen arm driver and the ATI CAN force driver end to end against the emulated cell's
// CAN bus (CiA 402 drives per joint + the ATI box on one Unix SOCK_SEQPACKET hub, backed by the
// ODE cell): boot of 5 nodes, PDO exchange at 1 kHz SYNC (rates and round trips printed as
// "[ figures ]" lines), every CAN fault switch of the contract and recovery with reset().
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <thread>

#include "contourd/drivers/ati/force_driver.hpp"
#include "contourd/drivers/canopen/arm_driver.hpp"
#include "contourd/emulators/emulator.hpp"
#include "contourd/part/part.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "emulated_cell.hpp"

namespace contourd::drivers {
namespace {

using contourd::testing::LogLines;
using contourd::testing::TempDir;
using contourd::testing::wait_until;

struct CanCell {
  explicit CanCell(const std::vector<std::string>& faults_before_start = {},
                   std::uint32_t bitrate = 0) {
    sim::EmulatorOptions o;
    o.can_bitrate = bitrate;
    o.sim.part = sim::load_part(std::filesystem::path(CONTOURD_PARTS_DIR) / "square-60.json");
    o.can_bus_path = (dir.path() / "bus.sock").string();
    o.canopen_arm = true;
    o.ati_can = true;
    o.fault_seed = 11;
    o.sim.seed = 11;
    options = o;
    emu = std::make_unique<sim::CellEmulator>(o);
    for (const auto& f : faults_before_start) emu->apply_fault(f);
    emu->start();
  }
  ~CanCell() { emu->stop(); }

  [[nodiscard]] std::string bus() const { return "unix:" + (dir.path() / "bus.sock").string(); }

  canopen::CanopenArmConfig arm_config(LogLines& log) const {
    canopen::CanopenArmConfig c;
    c.bus = bus();
    const auto spec = tracker::default_arm();
    c.joints = canopen::default_canopen_joints(spec.joints.size());
    for (std::size_t i = 0; i < spec.joints.size(); ++i) {
      c.joints[i].lower_rad = spec.joints[i].lower_rad;
      c.joints[i].upper_rad = spec.joints[i].upper_rad;
    }
    c.sdo_timeout_s = 0.3;  // generous for a loaded 2-core machine
    c.log = log.sink();
    return c;
  }
  ati::AtiCanConfig force_config(LogLines& log) const {
    ati::AtiCanConfig c;
    c.bus = bus();
    // Generous for a loaded 2-core test machine (a descheduled emulator must not look dead).
    c.stale_timeout_s = 0.2;
    c.log = log.sink();
    return c;
  }

  TempDir dir;
  sim::EmulatorOptions options;
  std::unique_ptr<sim::CellEmulator> emu;
};

/// An arm brought up to Active on the cell.
struct ActiveArm {
  ActiveArm(CanCell& cell, LogLines& log) : arm(cell.arm_config(log)) {
    const auto ec = arm.configure();
    EXPECT_FALSE(ec) << arm.last_error() << "\n" << log.all();
    if (!ec) {
      const auto ea = arm.activate();
      EXPECT_FALSE(ea) << arm.last_error() << "\n" << log.all();
    }
  }
  ~ActiveArm() { (void)arm.cleanup(); }
  canopen::CanopenArm arm;
};

/// Keeps writing the arm's measured position as its command (what the tracker does when idle).
void hold_for(canopen::CanopenArm& arm, double seconds) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  JointState js;
  while (std::chrono::steady_clock::now() < end) {
    if (arm.read(js)) {
      JointCommand c;
      c.count = js.count;
      c.position_rad = js.position_rad;
      (void)arm.write(c);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
}

TEST(CanDrivers, FiveNodesBootAndEnableWithoutMoving) {
  CanCell cell;
  LogLines log;
  const auto q0 = cell.emu->joint_positions_rad();
  ActiveArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  ASSERT_EQ(a.arm.joint_count(), 5U);
  JointState js;
  ASSERT_TRUE(wait_until([&] { return a.arm.read(js); }, 1.0));
  for (std::size_t j = 0; j < js.count; ++j)
    EXPECT_NEAR(js.position_rad[j], q0[j], 2e-3) << "joint " << j;
  hold_for(a.arm, 0.2);
  const auto q1 = cell.emu->joint_positions_rad();
  for (std::size_t j = 0; j < q1.size(); ++j)
    EXPECT_NEAR(q1[j], q0[j], 2e-3) << "joint " << j << " jumped";
  const auto info = a.arm.node_info();
  EXPECT_NE(info[4].find("node 5: vendor 0x00000C0D product 0x00000402 device type 0x00020192"),
            std::string::npos)
      << info[4];
  const auto st = a.arm.stats();
  std::printf(
      "[ figures ] boot of 5 nodes (reset communication .. mode read back): %.1f ms; "
      "NMT start .. all Operation enabled: %.1f ms; %llu SDO transfers\n",
      st.boot_time_s * 1e3, st.enable_time_s * 1e3,
      static_cast<unsigned long long>(st.sdo_transfers));
}

/// The PDO exchange with the I/O thread at normal scheduling (0) or SCHED_FIFO (priority).
class PdoExchange : public ::testing::TestWithParam<int> {};

TEST_P(PdoExchange, HoldsOneKilohertzAndFollowsACommand) {
  CanCell cell;
  LogLines log;
  auto cfg = cell.arm_config(log);
  cfg.sync_period_s = 0.001;  // the emulated bus is unpaced: 1 kHz fits
  cfg.io_thread_rt_priority = GetParam();
  struct Arm {
    explicit Arm(canopen::CanopenArmConfig c) : arm(std::move(c)) {
      EXPECT_FALSE(arm.configure()) << arm.last_error();
      EXPECT_FALSE(arm.activate()) << arm.last_error();
    }
    ~Arm() { (void)arm.cleanup(); }
    canopen::CanopenArm arm;
  } a(cfg);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  hold_for(a.arm, 0.3);
  const auto s0 = a.arm.stats();
  // Move joint 1 by 0.05 rad in a 0.5 s ramp while measuring.
  JointState js;
  ASSERT_TRUE(wait_until([&] { return a.arm.read(js); }, 1.0));
  const double start = js.position_rad[0];
  const auto t0 = std::chrono::steady_clock::now();
  while (true) {
    const double t = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (t > 2.0) break;
    JointCommand c;
    c.count = js.count;
    c.position_rad = js.position_rad;
    (void)a.arm.read(js);
    c.position_rad = js.position_rad;
    c.position_rad[0] = start + 0.05 * std::min(1.0, t / 0.5);
    ASSERT_TRUE(a.arm.write(c));
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  const auto s = a.arm.stats();
  EXPECT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  ASSERT_TRUE(wait_until([&] { return a.arm.read(js); }, 1.0));
  EXPECT_NEAR(js.position_rad[0], start + 0.05, 5e-3);
  EXPECT_NEAR(cell.emu->joint_positions_rad()[0], start + 0.05, 5e-3);
  const double syncs = static_cast<double>(s.syncs - s0.syncs);
  const double sets = static_cast<double>(s.tpdo_sets - s0.tpdo_sets);
  EXPECT_GT(syncs, 1000);  // 2000 nominal in 2 s; a loaded machine skips deadlines (counted)
  // With SCHED_FIFO the SYNC thread can starve the (normally scheduled) emulator when both cores
  // are busy, so only the SYNC timing is checked there.
  if (GetParam() == 0) {
    EXPECT_GT(sets, 0.7 * syncs);
  }
  EXPECT_NEAR(s.sync_period_p50_s, 0.001, 0.0002);
  EXPECT_LT(s.round_trip_p50_s, 0.001);
  std::printf(
      "[ figures ] I/O thread %s: SYNC at 1 kHz with 5 drives over the emulator: %.0f SYNCs in 2 s "
      "(%.1f Hz), "
      "period p50 %.1f us p99 %.1f us max %.1f us, jitter p99 %.1f us, overruns %llu; "
      "complete TPDO sets %.1f %%; RPDO+SYNC -> last TPDO1 p50 %.1f us p99 %.1f us max %.1f us\n",
      GetParam() ? "SCHED_FIFO" : "SCHED_OTHER", syncs, syncs / 2.0, s.sync_period_p50_s * 1e6,
      s.sync_period_p99_s * 1e6, s.sync_period_max_s * 1e6, s.sync_jitter_p99_s * 1e6,
      static_cast<unsigned long long>(s.sync_overruns - s0.sync_overruns), 100.0 * sets / syncs,
      s.round_trip_p50_s * 1e6, s.round_trip_p99_s * 1e6, s.round_trip_max_s * 1e6);
}

INSTANTIATE_TEST_SUITE_P(CanDrivers, PdoExchange, ::testing::Values(0, 20),
                         [](const ::testing::TestParamInfo<int>& i) {
                           return i.param ? std::string("RealtimeIoThread")
                                          : std::string("NormalIoThread");
                         });

TEST(CanDrivers, StoppedHeartbeatIsReportedAndResetBootsTheNodeAgain) {
  CanCell cell;
  LogLines log;
  ActiveArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  cell.emu->apply_fault("can-heartbeat-stop=2");
  ASSERT_TRUE(wait_until([&] { return a.arm.state() == DeviceState::kFault; }, 2.0));
  EXPECT_NE(a.arm.last_error().find("node 2 (joint 2): heartbeat lost"), std::string::npos)
      << a.arm.last_error();
  cell.emu->apply_fault("clear");
  ASSERT_FALSE(a.arm.reset()) << a.arm.last_error() << "\n" << log.all();
  EXPECT_EQ(a.arm.state(), DeviceState::kActive);
  EXPECT_TRUE(log.contains("reset done: 1 node(s) booted again")) << log.all();
  hold_for(a.arm, 0.5);
  EXPECT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
}

TEST(CanDrivers, DriveFaultIsReportedWithItsEmcyAndResetClearsIt) {
  CanCell cell;
  LogLines log;
  ActiveArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  cell.emu->apply_fault("can-drive-fault=3:0x8611");
  ASSERT_TRUE(wait_until([&] { return a.arm.state() == DeviceState::kFault; }, 1.0));
  EXPECT_NE(
      a.arm.last_error().find("node 3 (joint 3): EMCY 0x8611 following error (error register:"),
      std::string::npos)
      << a.arm.last_error();
  JointState js;
  EXPECT_FALSE(a.arm.read(js));
  ASSERT_FALSE(a.arm.reset()) << a.arm.last_error() << "\n" << log.all();
  EXPECT_EQ(a.arm.state(), DeviceState::kActive);
  EXPECT_TRUE(log.contains("node 3 (joint 3): EMCY 0x0000")) << log.all();
  hold_for(a.arm, 0.3);
  EXPECT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
}

TEST(CanDrivers, BusOffIsReportedAndResetRecoversAfterTheRestart) {
  CanCell cell;
  LogLines log, flog;
  ActiveArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  ati::AtiCanSensor force(cell.force_config(flog));
  ASSERT_FALSE(force.configure()) << force.last_error();
  ASSERT_FALSE(force.activate());
  cell.emu->apply_fault("can-bus-off=0.5");
  ASSERT_TRUE(wait_until([&] { return a.arm.state() == DeviceState::kFault; }, 1.0));
  EXPECT_NE(a.arm.last_error().find("bus " + cell.bus() + ": bus-off"), std::string::npos)
      << a.arm.last_error();
  ASSERT_TRUE(wait_until([&] { return force.state() == DeviceState::kFault; }, 1.0));
  EXPECT_NE(force.last_error().find("bus-off"), std::string::npos) << force.last_error();
  ASSERT_TRUE(wait_until([&] { return log.contains("controller restarted"); }, 2.0)) << log.all();
  std::printf("[ figures ] after a 0.5 s bus-off the arm reports: %s\n",
              a.arm.last_error().c_str());
  ASSERT_FALSE(a.arm.reset()) << a.arm.last_error() << "\n" << log.all();
  EXPECT_EQ(a.arm.state(), DeviceState::kActive);
  ASSERT_FALSE(force.reset()) << force.last_error();
  EXPECT_EQ(force.state(), DeviceState::kActive);
  hold_for(a.arm, 0.3);
  EXPECT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  (void)force.cleanup();
}

TEST(CanDrivers, DroppedFramesAreCountedNotFatal) {
  CanCell cell;
  LogLines log;
  ActiveArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  const auto s0 = a.arm.stats();
  cell.emu->apply_fault("can-drop=0.02");
  hold_for(a.arm, 1.0);
  cell.emu->apply_fault("clear");
  const auto s = a.arm.stats();
  EXPECT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  EXPECT_GT(s.incomplete_sets, s0.incomplete_sets);
  std::printf(
      "[ figures ] can-drop=0.02 for 1 s: %llu of %llu SYNC periods without a complete TPDO set\n",
      static_cast<unsigned long long>(s.incomplete_sets - s0.incomplete_sets),
      static_cast<unsigned long long>(s.syncs - s0.syncs));
}

TEST(CanDrivers, LateBootUpWithinTheTimeoutOnlySlowsTheBoot) {
  CanCell cell({"can-boot-late=4:0.4"});
  LogLines log;
  ActiveArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  EXPECT_GE(a.arm.stats().boot_time_s, 0.35);
}

TEST(CanDrivers, BootUpLaterThanTheRetriesIsReported) {
  CanCell cell({"can-boot-late=4:5"});
  LogLines log;
  auto cfg = cell.arm_config(log);
  cfg.boot_timeout_s = 0.2;
  canopen::CanopenArm arm(cfg);
  EXPECT_TRUE(arm.configure());
  EXPECT_EQ(arm.last_error(), "node 4: no boot-up after 3 attempts");
  EXPECT_TRUE(log.contains("node 4 (joint 4): no boot-up within 0.200 s (attempt 1 of 3)"))
      << log.all();
}

TEST(CanDrivers, SilentNodeIsReportedAndResetBootsItWhenItIsBack) {
  CanCell cell;
  LogLines log;
  ActiveArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  cell.emu->apply_fault("can-silent=5");
  ASSERT_TRUE(wait_until([&] { return a.arm.state() == DeviceState::kFault; }, 2.0));
  EXPECT_NE(a.arm.last_error().find("node 5 (joint 5): heartbeat lost"), std::string::npos)
      << a.arm.last_error();
  JointState js;
  EXPECT_FALSE(a.arm.read(js));
  cell.emu->apply_fault("can-silent=off");
  ASSERT_FALSE(a.arm.reset()) << a.arm.last_error() << "\n" << log.all();
  EXPECT_EQ(a.arm.state(), DeviceState::kActive);
  EXPECT_TRUE(wait_until([&] { return a.arm.read(js); }, 1.0));
}

TEST(CanDrivers, HubGoneIsALinkLossAndResetReconnectsAndBootsAgain) {
  CanCell cell;
  LogLines log, flog;
  ActiveArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  ati::AtiCanSensor force(cell.force_config(flog));
  ASSERT_FALSE(force.configure()) << force.last_error();
  ASSERT_FALSE(force.activate());
  cell.emu->stop();
  cell.emu.reset();  // closes every peer: EOF on the seqpacket sockets
  ASSERT_TRUE(wait_until([&] { return a.arm.state() == DeviceState::kFault; }, 1.0));
  EXPECT_NE(a.arm.last_error().find("bus " + cell.bus() + ": link lost"), std::string::npos)
      << a.arm.last_error();
  ASSERT_TRUE(wait_until([&] { return force.state() == DeviceState::kFault; }, 1.0));
  EXPECT_NE(force.last_error().find("link lost"), std::string::npos) << force.last_error();
  EXPECT_TRUE(a.arm.reset());  // nobody listens yet: the reconnect fails and says so
  EXPECT_NE(a.arm.last_error().find("connect failed"), std::string::npos) << a.arm.last_error();
  cell.emu = std::make_unique<sim::CellEmulator>(cell.options);
  cell.emu->start();
  ASSERT_FALSE(a.arm.reset()) << a.arm.last_error() << "\n" << log.all();
  EXPECT_EQ(a.arm.state(), DeviceState::kActive);
  EXPECT_TRUE(log.contains("reset done: 5 node(s) booted again")) << log.all();
  ASSERT_FALSE(force.reset()) << force.last_error();
  ForceReading r;
  EXPECT_TRUE(wait_until([&] { return force.read(r); }, 1.0));
  hold_for(a.arm, 0.2);
  EXPECT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  (void)force.cleanup();
}

TEST(CanDrivers, ForceTableOnTheArmsBusReadsTheCell) {
  CanCell cell;
  LogLines log, flog;
  ActiveArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  ati::AtiCanSensor force(cell.force_config(flog));
  ASSERT_FALSE(force.configure()) << force.last_error();
  ASSERT_FALSE(force.activate());
  ForceReading r;
  ASSERT_TRUE(wait_until([&] { return force.read(r); }, 1.0)) << force.last_error();
  const auto st0 = force.stats();
  hold_for(a.arm, 1.0);
  const auto st = force.stats();
  ASSERT_TRUE(force.read(r)) << force.last_error();
  const auto f = cell.emu->table_force_n();
  EXPECT_NEAR(r.fx_n, f.x, 0.5);  // the cell adds noise to every sample
  EXPECT_NEAR(r.fz_n, f.z, 0.5);
  EXPECT_GT(st.samples - st0.samples, 250U);  // 500 nominal at 2 ms (a loaded machine delays polls)
  EXPECT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  std::printf(
      "[ figures ] ATI poll at 2 ms beside 5 drives at 1 kHz: %.1f samples/s, request -> reply 2 "
      "p50 %.1f us max %.1f us, sample gaps %llu\n",
      st.rate_hz, st.round_trip_p50_s * 1e6, st.round_trip_max_s * 1e6,
      static_cast<unsigned long long>(st.sample_gaps));

  // ati-offset adds a force; ati-status marks the reading not ok; ati-silent latches a fault.
  cell.emu->apply_fault("ati-offset=0,0,5");
  EXPECT_TRUE(wait_until(
      [&] { return force.read(r) && std::abs(r.fz_n - (cell.emu->table_force_n().z + 5.0)) < 0.5; },
      1.0));
  cell.emu->apply_fault("ati-status=0x8001");
  EXPECT_TRUE(
      wait_until([&] { return !force.read(r) && force.state() == DeviceState::kActive; }, 1.0));
  EXPECT_EQ(force.last_error(), "ATI 0x010: status 0x8001: bit 15 any error, bit 0");
  cell.emu->apply_fault("ati-status=0");
  EXPECT_TRUE(wait_until([&] { return force.read(r); }, 1.0));
  cell.emu->apply_fault("ati-silent");
  ASSERT_TRUE(wait_until([&] { return force.state() == DeviceState::kFault; }, 1.0));
  EXPECT_EQ(force.last_error(), "ATI 0x010 on " + cell.bus() + ": no reply for 0.200 s");
  cell.emu->apply_fault("ati-silent=off");
  ASSERT_FALSE(force.reset()) << force.last_error();
  EXPECT_TRUE(wait_until([&] { return force.read(r); }, 1.0));
  EXPECT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  (void)force.cleanup();
}

/// On a bus paced at 1 Mbit/s (the emulator gives each frame its worst-case bit time): 5 drives
/// with SYNC at 500 Hz leave room for the ATI box polled every 1 ms; the contract's defaults
/// (SYNC 1 kHz, poll 2 ms) overload the wire (drivers/src/canopen/README.md, bus budget).
TEST(CanDrivers, OneMegabitBusCarriesFiveDrivesAt500HzAndTheBoxAt1kHz) {
  for (const double sync_s : {0.002, 0.001}) {
    CanCell cell({}, 1'000'000);
    LogLines log, flog;
    auto cfg = cell.arm_config(log);
    cfg.sync_period_s = sync_s;
    cfg.stale_state_timeout_s = 0.05;
    canopen::CanopenArm arm(cfg);
    ASSERT_FALSE(arm.configure()) << arm.last_error();
    ASSERT_FALSE(arm.activate()) << arm.last_error();
    auto fc = cell.force_config(flog);
    fc.poll_period_s = sync_s == 0.002 ? 0.001 : 0.002;
    ati::AtiCanSensor force(fc);
    ASSERT_FALSE(force.configure()) << force.last_error();
    ASSERT_FALSE(force.activate());
    hold_for(arm, 0.3);
    const auto s0 = arm.stats();
    const auto f0 = force.stats();
    hold_for(arm, 1.0);
    const auto s = arm.stats();
    const auto f = force.stats();
    const double syncs = static_cast<double>(s.syncs - s0.syncs);
    const double complete = static_cast<double>(s.tpdo_sets - s0.tpdo_sets) / std::max(1.0, syncs);
    const double samples = static_cast<double>(f.samples - f0.samples);
    std::printf(
        "[ figures ] paced 1 Mbit/s, SYNC %.0f Hz, ATI poll %.0f ms: %.0f SYNCs/s, complete TPDO "
        "sets "
        "%.1f %%, RPDO+SYNC -> last TPDO1 p50 %.0f us p99 %.0f us, ATI %.0f samples/s (reply p50 "
        "%.0f us); "
        "arm %s%s%s, force %s\n",
        1.0 / sync_s, fc.poll_period_s * 1e3, syncs, 100.0 * complete, s.round_trip_p50_s * 1e6,
        s.round_trip_p99_s * 1e6, samples, f.round_trip_p50_s * 1e6, to_string(arm.state()),
        arm.last_error().empty() ? "" : ": ", arm.last_error().substr(0, 120).c_str(),
        to_string(force.state()));
    if (sync_s == 0.002) {
      EXPECT_EQ(arm.state(), DeviceState::kActive) << arm.last_error();
      EXPECT_EQ(force.state(), DeviceState::kActive) << force.last_error();
      EXPECT_GT(complete, 0.5);   // 93-96 % on a quiet machine
      EXPECT_GT(samples, 600.0);  // 1000 nominal
    } else {
      // 1205 bits of drive traffic per 1000 us: the wire cannot carry every TPDO set.
      EXPECT_LT(complete, 0.95);
    }
    (void)force.cleanup();
    (void)arm.cleanup();
  }
}

TEST(CanDrivers, ProfilePositionReachesTheTarget) {
  CanCell cell;
  LogLines log;
  auto cfg = cell.arm_config(log);
  cfg.mode = canopen::CanopenMode::kProfilePosition;
  canopen::CanopenArm arm(cfg);
  ASSERT_FALSE(arm.configure()) << arm.last_error();
  ASSERT_FALSE(arm.activate()) << arm.last_error();
  JointState js;
  ASSERT_TRUE(wait_until([&] { return arm.read(js); }, 1.0));
  JointCommand c;
  c.count = js.count;
  c.position_rad = js.position_rad;
  c.position_rad[1] += 0.03;
  const double goal = c.position_rad[1];
  ASSERT_TRUE(wait_until(
      [&] {
        (void)arm.write(c);
        const auto s = arm.drive_status();
        return arm.read(js) && std::abs(js.position_rad[1] - goal) < 2e-3 && s[1].target_reached;
      },
      3.0))
      << arm.last_error() << " at " << js.position_rad[1] << " for " << goal;
  (void)arm.cleanup();
}

}  // namespace
}  // namespace contourd::drivers
