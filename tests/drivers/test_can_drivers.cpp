// The CANopen arm driver and the ATI CAN force driver end to end against the emulated cell's
// CAN side (CiA 402 drives per joint + the ATI box, backed by the ODE cell).
// - CanDrivers.*: lock-step. Emulator (sim::detail::ClockedCanCell on an in-memory bus) and
//   drivers keep one ManualClock; the test moves it one world step (1 ms) at a time and the bus
//   settles in between, so counts, periods, round trips and fault ages are exact, whatever the
//   machine's load: boot of 5 nodes, PDO exchange at 1 kHz SYNC, every CAN fault of the contract
//   and recovery with reset().
// - CanDriversOverTheHub.*: the drivers over the emulator's Unix hub on wall time (CellEmulator):
//   the hub going away and coming back.
// - CanDriversRealTime.DISABLED_*: the real machine's throughput on wall time, printed as
//   "[ figures ]" lines and reported by scripts/bench; they assert no rate (ctest skips them).
#include <gtest/gtest.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <future>
#include <mutex>
#include <thread>

#include "contourd/drivers/ati/force_driver.hpp"
#include "contourd/drivers/canopen/arm_driver.hpp"
#include "contourd/drivers/canopen/master.hpp"
#include "contourd/drivers/io_executor.hpp"
#include "contourd/drivers/manual_clock.hpp"
#include "contourd/emulators/emulator.hpp"
#include "contourd/part/part.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "emulate_can.hpp"
#include "emulated_cell.hpp"

namespace contourd::drivers {
namespace {

using namespace std::chrono_literals;
using contourd::testing::LogLines;
using contourd::testing::TempDir;
using contourd::testing::wait_until;
using sim::detail::AtiServer;
using sim::detail::CanopenServer;
using sim::detail::ClockedCanCell;

constexpr Clock::Duration kStep = ClockedCanCell::kWorldStep;

sim::EmulatorOptions cell_options() {
  sim::EmulatorOptions o;
  o.sim.part = sim::load_part(std::filesystem::path(CONTOURD_PARTS_DIR) / "square-60.json");
  o.canopen_arm = true;
  o.ati_can = true;
  o.fault_seed = 11;
  o.sim.seed = 11;
  return o;
}

canopen::CanopenArmConfig arm_defaults(const std::string& bus, LogLines& log) {
  canopen::CanopenArmConfig c;
  c.bus = bus;
  const auto spec = tracker::default_arm();
  c.joints = canopen::default_canopen_joints(spec.joints.size());
  for (std::size_t i = 0; i < spec.joints.size(); ++i) {
    c.joints[i].lower_rad = spec.joints[i].lower_rad;
    c.joints[i].upper_rad = spec.joints[i].upper_rad;
  }
  c.log = log.sink();
  return c;
}

// ---- lock-step ---------------------------------------------------------------------------------

/// The emulated CAN side on a ManualClock.
struct LockstepCell {
  explicit LockstepCell(std::uint32_t bitrate = 0,
                        const std::vector<std::function<void(CanopenServer*)>>& before = {}) {
    auto o = cell_options();
    o.can_bitrate = bitrate;
    cell = std::make_unique<ClockedCanCell>(o, &clock);
    for (const auto& f : before) {
      cell->run_on_io([&](CanopenServer* s, AtiServer*, auto&) { f(s); });
    }
    cell->start();
  }

  /// Clock times of the frames with identifier `id` on the bus since `from`.
  std::vector<Clock::Duration> times_of(std::uint32_t id, Clock::Duration from = {}) const {
    std::vector<Clock::Duration> t;
    for (const auto& r : cell->bus_record()) {
      if (r.f.id == id && !r.f.is_error() && r.t >= from) t.push_back(r.t);
    }
    return t;
  }

  canopen::CanopenArmConfig arm_config(LogLines& log) {
    auto c = arm_defaults(kBus, log);
    c.clock = &clock;
    c.open_channel = cell->channel_factory();
    return c;
  }
  ati::AtiCanConfig force_config(LogLines& log) {
    ati::AtiCanConfig c;
    c.bus = kBus;
    c.clock = &clock;
    c.open_channel = cell->channel_factory();
    c.log = log.sink();
    return c;
  }

  /// Runs a blocking lifecycle call on a thread of its own while the clock moves (its SDOs,
  /// boot-up and state-machine waits need the bus and the clock); at most 10 s of clock time.
  /// The clock moves only while that thread sleeps with the bus at rest: it then waits for the
  /// clock (a timeout, the walk's look interval), so however late the machine runs it, the call
  /// sees the same clock times.
  template <class F>
  auto during(F f) {
    std::atomic<pid_t> tid{0};
    auto result = std::async(std::launch::async, [&tid, f = std::move(f)]() mutable {
      tid = static_cast<pid_t>(::syscall(SYS_gettid));
      return f();
    });
    while (tid.load() == 0) std::this_thread::yield();
    const auto end = clock.now() + 10s;
    const auto done = [&] { return result.wait_for(0s) == std::future_status::ready; };
    while (!done() && clock.now() < end) {
      // Asleep, then asleep again after everything posted to the bus's I/O threads has run
      // without a frame moving: the call waits for the clock, not for work it handed over.
      cell->settle();
      if (sleeping(tid) && !cell->settle() && sleeping(tid) && !cell->settle() && !done()) {
        cell->step();
      } else {
        std::this_thread::sleep_for(50us);
      }
    }
    return result.get();
  }
  /// The thread is blocked (state S in /proc), not running or waiting for a CPU.
  static bool sleeping(pid_t tid) {
    std::ifstream in("/proc/self/task/" + std::to_string(tid) + "/stat");
    std::string line;
    std::getline(in, line);
    const auto close = line.rfind(')');
    return close != std::string::npos && close + 2 < line.size() && line[close + 2] == 'S';
  }

  static constexpr const char* kBus = "memory:emulated-cell";
  ManualClock clock;
  std::unique_ptr<ClockedCanCell> cell;
};

/// The arm configured and active on the lock-step cell.
struct LockstepArm {
  LockstepArm(LockstepCell& c, canopen::CanopenArmConfig cfg) : cell(c), arm(std::move(cfg)) {
    const auto ec = cell.during([&] { return arm.configure(); });
    EXPECT_FALSE(ec) << arm.last_error();
    if (!ec) {
      const auto ea = cell.during([&] { return arm.activate(); });
      EXPECT_FALSE(ea) << arm.last_error();
    }
  }
  LockstepArm(LockstepCell& c, LogLines& log) : LockstepArm(c, c.arm_config(log)) {}
  ~LockstepArm() {
    (void)cell.during([&] { return arm.cleanup(); });
  }
  LockstepCell& cell;
  canopen::CanopenArm arm;
};

/// For `periods` world steps: the arm's measured position back as its command (what the
/// tracker does when idle), then one step; false as soon as the arm is not Active.
bool hold_for(LockstepCell& c, canopen::CanopenArm& arm, int periods) {
  JointState js;
  for (int i = 0; i < periods; ++i) {
    if (arm.read(js)) {
      JointCommand cmd;
      cmd.count = js.count;
      cmd.position_rad = js.position_rad;
      (void)arm.write(cmd);
    }
    c.cell->step();
    if (arm.state() != DeviceState::kActive) return false;
  }
  return true;
}

/// Steps until `pred`, at most `limit` of clock time; returns the clock time it took.
Clock::Duration step_until(LockstepCell& c, const std::function<bool()>& pred,
                           Clock::Duration limit) {
  const auto t0 = c.clock.now();
  EXPECT_TRUE(c.cell->run_until(pred, limit)) << "not within " << to_seconds(limit) << " s";
  return c.clock.now() - t0;
}

/// The master checks the heartbeats every heartbeat_check_period (10 ms) and faults at the
/// first check at which the last one is older than heartbeat_timeout_s (0.350 s, the default).
void expect_heartbeat_lost_age(Clock::Duration age) {
  const auto timeout = from_seconds(canopen::CanopenArmConfig{}.heartbeat_timeout_s);
  const auto check = canopen::MasterConfig{}.heartbeat_check_period;
  EXPECT_GT(age, timeout);
  EXPECT_LE(age, timeout + check);
}

TEST(CanDrivers, FiveNodesBootAndEnableWithoutMoving) {
  LockstepCell cell;
  LogLines log;
  cell.cell->step();
  const auto q0 = cell.cell->joint_positions_rad();
  LockstepArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  ASSERT_EQ(a.arm.joint_count(), 5U);
  cell.cell->step();
  JointState js;
  ASSERT_TRUE(a.arm.read(js));
  for (std::size_t j = 0; j < js.count; ++j)
    EXPECT_NEAR(js.position_rad[j], q0[j], 2e-3) << "joint " << j;
  ASSERT_TRUE(hold_for(cell, a.arm, 200)) << a.arm.last_error();
  const auto q1 = cell.cell->joint_positions_rad();
  for (std::size_t j = 0; j < q1.size(); ++j)
    EXPECT_NEAR(q1[j], q0[j], 2e-3) << "joint " << j << " jumped";
  const auto info = a.arm.node_info();
  EXPECT_NE(info[4].find("node 5: vendor 0x00000C0D product 0x00000402 device type 0x00020192"),
            std::string::npos)
      << info[4];
  const auto st = a.arm.stats();
  std::printf(
      "[ figures ] boot of 5 nodes on clock time (reset communication .. mode read back): %.1f ms; "
      "NMT start .. all Operation enabled: %.1f ms; %llu SDO transfers\n",
      st.boot_time_s * 1e3, st.enable_time_s * 1e3,
      static_cast<unsigned long long>(st.sdo_transfers));
}

/// The PDO exchange with the I/O thread at normal scheduling (0) or SCHED_FIFO (priority).
class PdoExchange : public ::testing::TestWithParam<int> {};

TEST_P(PdoExchange, HoldsOneKilohertzAndFollowsACommand) {
  LockstepCell cell;
  LogLines log;
  auto cfg = cell.arm_config(log);
  cfg.sync_period_s = 0.001;  // the emulated bus is unpaced: 1 kHz fits
  cfg.io_thread_rt_priority = GetParam();
  LockstepArm a(cell, cfg);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  ASSERT_TRUE(hold_for(cell, a.arm, 300)) << a.arm.last_error();
  const auto s0 = a.arm.stats();
  const auto from = cell.clock.now();
  // Move joint 1 by 0.05 rad in a 0.5 s ramp, for 2 s of clock time.
  JointState js;
  ASSERT_TRUE(a.arm.read(js));
  const double start = js.position_rad[0];
  constexpr int kPeriods = 2000;
  for (int i = 0; i < kPeriods; ++i) {
    ASSERT_TRUE(a.arm.read(js)) << "period " << i << ": " << a.arm.last_error();
    JointCommand c;
    c.count = js.count;
    c.position_rad = js.position_rad;
    c.position_rad[0] = start + 0.05 * std::min(1.0, i * 0.001 / 0.5);
    ASSERT_TRUE(a.arm.write(c));
    cell.cell->step();
  }
  const auto s = a.arm.stats();
  EXPECT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  cell.cell->run_for(20 * kStep);
  ASSERT_TRUE(a.arm.read(js));
  EXPECT_NEAR(js.position_rad[0], start + 0.05, 5e-3);
  EXPECT_NEAR(cell.cell->joint_positions_rad()[0], start + 0.05, 5e-3);
  // One SYNC per period, every TPDO set complete, none late.
  EXPECT_EQ(s.syncs - s0.syncs, static_cast<std::uint64_t>(kPeriods));
  EXPECT_EQ(s.tpdo_sets - s0.tpdo_sets, static_cast<std::uint64_t>(kPeriods));
  EXPECT_EQ(s.incomplete_sets, s0.incomplete_sets);
  EXPECT_EQ(s.sync_overruns, 0U);
  const auto syncs = cell.times_of(0x080, from);
  ASSERT_GE(syncs.size(), static_cast<std::size_t>(kPeriods));
  for (std::size_t i = 1; i < kPeriods; ++i) ASSERT_EQ(syncs[i] - syncs[i - 1], 1ms) << i;
  EXPECT_DOUBLE_EQ(s.sync_period_p50_s, 0.001);
  EXPECT_DOUBLE_EQ(s.sync_period_max_s, 0.001);
  // The unpaced bus carries a frame in no time: the drives answer the SYNC at its instant.
  EXPECT_EQ(s.round_trip_max_s, 0.0);
  for (std::uint8_t node = 1; node <= 5; ++node) {
    const auto tpdos = cell.times_of(0x180U + node, from);
    ASSERT_GE(tpdos.size(), static_cast<std::size_t>(kPeriods)) << "node " << int(node);
    for (std::size_t i = 0; i < kPeriods; ++i)
      ASSERT_EQ(tpdos[i], syncs[i]) << "node " << int(node);
  }
}

INSTANTIATE_TEST_SUITE_P(CanDrivers, PdoExchange, ::testing::Values(0, 20),
                         [](const ::testing::TestParamInfo<int>& i) {
                           return i.param ? std::string("RealtimeIoThread")
                                          : std::string("NormalIoThread");
                         });

/// The fault that comes when a node's heartbeat stops, at exactly the consumer timeout after
/// its last heartbeat; then reset() boots it again and the arm runs on without a fault.
TEST(CanDrivers, StoppedHeartbeatIsReportedAndResetBootsTheNodeAgain) {
  LockstepCell cell;
  LogLines log;
  LockstepArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  ASSERT_TRUE(hold_for(cell, a.arm, 250));
  cell.cell->run_on_io(
      [](CanopenServer* s, AtiServer*, auto&) { s->set_heartbeat_stopped(2, true); });
  const auto stopped = cell.clock.now();
  (void)step_until(
      cell, [&] { return a.arm.state() == DeviceState::kFault; }, 1s);
  const auto beats = cell.times_of(0x702, stopped - 200ms);
  ASSERT_FALSE(beats.empty());
  EXPECT_LT(beats.back(), stopped);
  expect_heartbeat_lost_age(cell.clock.now() - beats.back());
  EXPECT_NE(a.arm.last_error().find("node 2 (joint 2): heartbeat lost"), std::string::npos)
      << a.arm.last_error();
  cell.cell->run_on_io([](CanopenServer* s, AtiServer*, auto&) { s->clear_switches(); });
  ASSERT_FALSE(cell.during([&] { return a.arm.reset(); })) << a.arm.last_error() << "\n"
                                                           << log.all();
  EXPECT_EQ(a.arm.state(), DeviceState::kActive);
  EXPECT_TRUE(log.contains("reset done: 1 node(s) booted again")) << log.all();
  // No fault in 500 periods of clock time.
  EXPECT_TRUE(hold_for(cell, a.arm, 500)) << a.arm.last_error();
}

/// The daemon dies with the drives enabled (no cleanup: the master just stops). Each drive
/// misses the master's heartbeat for the consumer time the boot wrote (0x1016:01, 300 ms of
/// node 0x7F), stops in Fault with EMCY 0x8130 where it stood, and the next run boots the drives
/// again and holds that position.
TEST(CanDrivers, DrivesStopWhenTheMastersHeartbeatGoesAndTheNextRunHoldsTheirPosition) {
  LockstepCell cell;
  LogLines log;
  auto arm = std::make_unique<canopen::CanopenArm>(cell.arm_config(log));
  ASSERT_FALSE(cell.during([&] { return arm->configure(); })) << arm->last_error();
  ASSERT_FALSE(cell.during([&] { return arm->activate(); })) << arm->last_error();
  ASSERT_TRUE(hold_for(cell, *arm, 200)) << arm->last_error();
  const auto q0 = cell.cell->joint_positions_rad();
  const auto died = cell.clock.now();
  arm.reset();  // the master stops as a killed process's would: nothing is said to the drives
  cell.cell->run_for(500ms);
  const auto beats = cell.times_of(0x77F, died - 200ms);
  ASSERT_FALSE(beats.empty());
  const auto consumer = from_seconds(canopen::CanopenArmConfig{}.node_heartbeat_consumer_s);
  for (std::uint8_t node = 1; node <= 5; ++node) {
    bool seen = false;
    for (const auto& r : cell.cell->bus_record()) {
      if (r.f.id != 0x080U + node || r.t < died || r.f.len < 2) continue;
      if (r.f.data[0] != 0x30 || r.f.data[1] != 0x81) continue;
      seen = true;
      EXPECT_GE(r.t - beats.back(), consumer) << "node " << int(node);
      EXPECT_LE(r.t - beats.back(), consumer + 2 * kStep) << "node " << int(node);
      break;
    }
    EXPECT_TRUE(seen) << "node " << int(node) << ": no EMCY 0x8130 after the master died";
    cia402::State st{};
    cell.cell->run_on_io([&](CanopenServer* s, AtiServer*, auto&) { st = s->drive_state(node); });
    EXPECT_EQ(st, cia402::State::kFault) << "node " << int(node);
  }
  const auto q1 = cell.cell->joint_positions_rad();
  for (std::size_t j = 0; j < q1.size(); ++j) EXPECT_NEAR(q1[j], q0[j], 2e-3) << "joint " << j;
  LockstepArm b(cell, log);
  ASSERT_EQ(b.arm.state(), DeviceState::kActive) << b.arm.last_error() << "\n" << log.all();
  ASSERT_TRUE(hold_for(cell, b.arm, 200)) << b.arm.last_error();
  const auto q2 = cell.cell->joint_positions_rad();
  for (std::size_t j = 0; j < q2.size(); ++j)
    EXPECT_NEAR(q2[j], q0[j], 2e-3) << "joint " << j << " moved on the restart";
}

TEST(CanDrivers, DriveFaultIsReportedWithItsEmcyAndResetClearsIt) {
  LockstepCell cell;
  LogLines log;
  LockstepArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  cell.cell->run_on_io([&](CanopenServer* s, AtiServer*, auto& out) {
    s->raise_fault(3, 0x8611, cell.cell->now_s(), out);
  });
  cell.cell->settle();  // the EMCY is taken in at the instant it was sent
  EXPECT_EQ(a.arm.state(), DeviceState::kFault);
  EXPECT_NE(
      a.arm.last_error().find("node 3 (joint 3): EMCY 0x8611 following error (error register:"),
      std::string::npos)
      << a.arm.last_error();
  JointState js;
  EXPECT_FALSE(a.arm.read(js));
  ASSERT_FALSE(cell.during([&] { return a.arm.reset(); })) << a.arm.last_error() << "\n"
                                                           << log.all();
  EXPECT_EQ(a.arm.state(), DeviceState::kActive);
  EXPECT_TRUE(log.contains("node 3 (joint 3): EMCY 0x0000")) << log.all();
  EXPECT_TRUE(hold_for(cell, a.arm, 300)) << a.arm.last_error();
}

TEST(CanDrivers, BusOffIsReportedAndResetRecoversAfterTheRestart) {
  LockstepCell cell;
  LogLines log, flog;
  LockstepArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  ati::AtiCanSensor force(cell.force_config(flog));
  ASSERT_FALSE(cell.during([&] { return force.configure(); })) << force.last_error();
  ASSERT_FALSE(cell.during([&] { return force.activate(); }));
  cell.cell->bus_off(0.5);
  cell.cell->settle();  // both read the error frame at once
  EXPECT_EQ(a.arm.state(), DeviceState::kFault);
  EXPECT_NE(a.arm.last_error().find(std::string("bus ") + LockstepCell::kBus + ": bus-off"),
            std::string::npos)
      << a.arm.last_error();
  EXPECT_EQ(force.state(), DeviceState::kFault);
  EXPECT_NE(force.last_error().find("bus-off"), std::string::npos) << force.last_error();
  // The controller restarts after exactly 0.5 s of clock time.
  const auto took = step_until(
      cell, [&] { return log.contains("controller restarted"); }, 1s);
  EXPECT_EQ(took, 500ms) << log.all();
  std::printf("[ figures ] after a 0.5 s bus-off the arm reports: %s\n",
              a.arm.last_error().c_str());
  ASSERT_FALSE(cell.during([&] { return a.arm.reset(); })) << a.arm.last_error() << "\n"
                                                           << log.all();
  EXPECT_EQ(a.arm.state(), DeviceState::kActive);
  ASSERT_FALSE(cell.during([&] { return force.reset(); })) << force.last_error();
  EXPECT_EQ(force.state(), DeviceState::kActive);
  EXPECT_TRUE(hold_for(cell, a.arm, 300)) << a.arm.last_error();
  EXPECT_EQ(force.state(), DeviceState::kActive) << force.last_error();
  (void)cell.during([&] { return force.cleanup(); });
}

/// Frames the nodes lose (the seeded drop draw): every SYNC period in which a drive's TPDO1 was
/// lost is counted as an incomplete set, exactly those, and the arm stays Active.
TEST(CanDrivers, DroppedFramesAreCountedNotFatal) {
  LockstepCell cell;
  LogLines log;
  auto cfg = cell.arm_config(log);
  cfg.sync_period_s = 0.001;
  LockstepArm a(cell, cfg);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  ASSERT_TRUE(hold_for(cell, a.arm, 10));
  const auto s0 = a.arm.stats();
  const auto from = cell.clock.now();
  cell.cell->set_node_drop(0.02);
  EXPECT_TRUE(hold_for(cell, a.arm, 1000)) << a.arm.last_error();
  cell.cell->set_node_drop(0.0);
  const auto s = a.arm.stats();
  // Periods (SYNC to SYNC) in which fewer than the five TPDO1s arrived.
  const auto syncs = cell.times_of(0x080, from);
  std::uint64_t short_periods = 0;
  const auto record = cell.cell->bus_record();
  for (std::size_t i = 0; i < syncs.size(); ++i) {
    const auto end = i + 1 < syncs.size() ? syncs[i + 1] : Clock::Duration::max();
    int tpdo1 = 0;
    for (const auto& r : record) {
      if (r.t >= syncs[i] && r.t < end && r.f.id >= 0x181 && r.f.id <= 0x185) ++tpdo1;
    }
    if (tpdo1 < 5) ++short_periods;
  }
  // The last SYNC's set is still open when the stats are read.
  const auto closed = s.incomplete_sets - s0.incomplete_sets;
  EXPECT_GT(closed, 0U);
  EXPECT_GE(short_periods, closed);
  EXPECT_LE(short_periods, closed + 1);
  std::printf(
      "[ figures ] nodes' frames lost at 2 %% for 1000 periods: %llu of %llu SYNC periods without "
      "a complete TPDO set\n",
      static_cast<unsigned long long>(closed), static_cast<unsigned long long>(s.syncs - s0.syncs));
}

TEST(CanDrivers, LateBootUpWithinTheTimeoutOnlySlowsTheBoot) {
  LockstepCell cell(0, {[](CanopenServer* s) { s->set_boot_late(4, 0.4); }});
  LogLines log;
  LockstepArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  // Node 4 boots 0.4 s after the reset (on the world step at that instant), the others at once.
  // configure() stamps the boot on its own thread; the clock moves only while that thread
  // sleeps, but a wake-up it has not yet acted on can still see one step go by (rare: 1 run
  // in 6 shows it in the boot figure of FiveNodesBoot...), so the figure is exact to one step.
  EXPECT_NEAR(a.arm.stats().boot_time_s, 0.4, to_seconds(kStep) + 1e-9);
}

TEST(CanDrivers, BootUpLaterThanTheRetriesIsReported) {
  LockstepCell cell(0, {[](CanopenServer* s) { s->set_boot_late(4, 5.0); }});
  LogLines log;
  auto cfg = cell.arm_config(log);
  cfg.boot_timeout_s = 0.2;
  canopen::CanopenArm arm(cfg);
  EXPECT_TRUE(cell.during([&] { return arm.configure(); }));
  EXPECT_EQ(arm.last_error(), "node 4: no boot-up after 3 attempts");
  EXPECT_TRUE(log.contains("node 4 (joint 4): no boot-up within 0.200 s (attempt 1 of 3)"))
      << log.all();
}

TEST(CanDrivers, SilentNodeIsReportedAndResetBootsItWhenItIsBack) {
  LockstepCell cell;
  LogLines log;
  LockstepArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  ASSERT_TRUE(hold_for(cell, a.arm, 250));
  cell.cell->run_on_io([](CanopenServer* s, AtiServer*, auto&) { s->set_silent(5, true); });
  const auto silent = cell.clock.now();
  (void)step_until(
      cell, [&] { return a.arm.state() == DeviceState::kFault; }, 1s);
  // The heartbeat timeout after the last heartbeat, not the stale TPDO: the arm notices at once
  // that node 5's TPDO1 is missing, but a missing PDO is not a lost node.
  const auto beats = cell.times_of(0x705, silent - 200ms);
  ASSERT_FALSE(beats.empty());
  expect_heartbeat_lost_age(cell.clock.now() - beats.back());
  EXPECT_NE(a.arm.last_error().find("node 5 (joint 5): heartbeat lost"), std::string::npos)
      << a.arm.last_error();
  JointState js;
  EXPECT_FALSE(a.arm.read(js));
  cell.cell->run_on_io([](CanopenServer* s, AtiServer*, auto&) { s->set_silent(5, false); });
  // Back, node 5 answers the next SYNC with its Fault statusword (it missed the master's
  // heartbeat while silent): taken in before the reset, not during it.
  cell.cell->run_for(2 * kStep);
  EXPECT_NE(a.arm.last_error().find("node 5 (joint 5): drive in fault"), std::string::npos)
      << a.arm.last_error();
  ASSERT_FALSE(cell.during([&] { return a.arm.reset(); })) << a.arm.last_error() << "\n"
                                                           << log.all();
  EXPECT_EQ(a.arm.state(), DeviceState::kActive);
  cell.cell->run_for(5 * kStep);
  EXPECT_TRUE(a.arm.read(js)) << a.arm.last_error();
}

TEST(CanDrivers, ForceTableOnTheArmsBusReadsTheCell) {
  LockstepCell cell;
  LogLines log, flog;
  LockstepArm a(cell, log);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  ati::AtiCanSensor force(cell.force_config(flog));
  ASSERT_FALSE(cell.during([&] { return force.configure(); })) << force.last_error();
  ASSERT_FALSE(cell.during([&] { return force.activate(); }));
  ASSERT_TRUE(hold_for(cell, a.arm, 10));
  ForceReading r;
  ASSERT_TRUE(force.read(r)) << force.last_error();
  const auto st0 = force.stats();
  ASSERT_TRUE(hold_for(cell, a.arm, 1000));
  const auto st = force.stats();
  ASSERT_TRUE(force.read(r)) << force.last_error();
  const auto f = cell.cell->table_force_n();
  EXPECT_NEAR(r.fx_n, f.x, 0.5);  // the box's reading is a sample of the noisy table
  EXPECT_NEAR(r.fz_n, f.z, 0.5);
  // One request and one sample per 2 ms poll, answered at once, no gap.
  EXPECT_EQ(st.requests - st0.requests, 500U);
  EXPECT_EQ(st.samples - st0.samples, 500U);
  EXPECT_EQ(st.sample_gaps, st0.sample_gaps);
  EXPECT_EQ(st.round_trip_max_s, 0.0);
  // The meter counts both ends of its one-second window: 500 periods, 501 samples.
  EXPECT_DOUBLE_EQ(st.rate_hz, 501.0);
  EXPECT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();

  // ati-offset adds a force; ati-status marks the reading not ok; ati-silent latches a fault.
  cell.cell->run_on_io([](CanopenServer*, AtiServer* b, auto&) { b->set_offset(0, 0, 5); });
  cell.cell->run_for(3 * kStep);
  ASSERT_TRUE(force.read(r));
  EXPECT_NEAR(r.fz_n, cell.cell->table_force_n().z + 5.0, 0.5);
  cell.cell->run_on_io([](CanopenServer*, AtiServer* b, auto&) { b->set_status(0x8001); });
  cell.cell->run_for(3 * kStep);
  EXPECT_FALSE(force.read(r));
  EXPECT_EQ(force.state(), DeviceState::kActive);
  EXPECT_EQ(force.last_error(), "ATI 0x010: status 0x8001: bit 15 any error, bit 0");
  cell.cell->run_on_io([](CanopenServer*, AtiServer* b, auto&) { b->set_status(0); });
  cell.cell->run_for(3 * kStep);
  EXPECT_TRUE(force.read(r));
  cell.cell->run_on_io([](CanopenServer*, AtiServer* b, auto&) { b->set_silent(true); });
  const auto silent = cell.clock.now();
  (void)step_until(
      cell, [&] { return force.state() == DeviceState::kFault; }, 1s);
  // The fault at exactly the stale age (0.020 s, the default) after the last reply.
  const auto replies = cell.times_of(0x016, silent - 10ms);
  ASSERT_FALSE(replies.empty());
  EXPECT_EQ(cell.clock.now() - replies.back(), 20ms);
  EXPECT_EQ(force.last_error(),
            std::string("ATI 0x010 on ") + LockstepCell::kBus + ": no reply for 0.020 s");
  cell.cell->run_on_io([](CanopenServer*, AtiServer* b, auto&) { b->set_silent(false); });
  ASSERT_FALSE(cell.during([&] { return force.reset(); })) << force.last_error();
  cell.cell->run_for(3 * kStep);
  EXPECT_TRUE(force.read(r));
  EXPECT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  (void)cell.during([&] { return force.cleanup(); });
}

/// On a bus paced at 1 Mbit/s (each frame its worst-case bit time, one at a time, the lowest
/// identifier first): 5 drives with SYNC at 500 Hz leave room for the ATI box polled every 1 ms;
/// the contract's defaults (SYNC 1 kHz, poll 2 ms) overload the wire (drivers/src/canopen/
/// README.md, bus budget).
TEST(CanDrivers, OneMegabitBusCarriesFiveDrivesAt500HzAndTheBoxAt1kHz) {
  for (const double sync_s : {0.002, 0.001}) {
    SCOPED_TRACE("SYNC period " + std::to_string(sync_s) + " s");
    LockstepCell cell(1'000'000);
    LogLines log, flog;
    auto cfg = cell.arm_config(log);
    cfg.sync_period_s = sync_s;
    cfg.stale_state_timeout_s = 0.05;
    canopen::CanopenArm arm(cfg);
    ASSERT_FALSE(cell.during([&] { return arm.configure(); })) << arm.last_error();
    if (sync_s == 0.001) {
      // 1205 bits of drive traffic per 1000 us: the SYNC and the TPDO1s (higher priority) go,
      // the RPDO1s back up until the arm's writes are refused, and the heartbeats (identifiers
      // above all of them) never get on the wire: the arm faults while it enables.
      const double busy0 = cell.cell->wire_busy_s();
      const auto t0 = cell.clock.now();
      EXPECT_TRUE(cell.during([&] { return arm.activate(); }));
      const double busy = (cell.cell->wire_busy_s() - busy0) / to_seconds(cell.clock.now() - t0);
      EXPECT_NE(arm.last_error().find("heartbeat lost"), std::string::npos) << arm.last_error();
      const auto s = arm.stats();
      EXPECT_GT(s.syncs, 300U);
      EXPECT_GT(s.write_refused, 0U);  // the set-points, behind the TPDO1s, back up
      EXPECT_GT(busy, 0.99);
      std::printf(
          "[ figures ] lock-step, paced 1 Mbit/s, SYNC 1000 Hz: %llu SYNCs, complete TPDO sets "
          "%llu, write refused %llu, wire busy %.1f %% while enabling; arm %s: %.120s\n",
          static_cast<unsigned long long>(s.syncs), static_cast<unsigned long long>(s.tpdo_sets),
          static_cast<unsigned long long>(s.write_refused), 100.0 * busy, to_string(arm.state()),
          arm.last_error().c_str());
      (void)cell.during([&] { return arm.cleanup(); });
      continue;
    }
    ASSERT_FALSE(cell.during([&] { return arm.activate(); })) << arm.last_error();
    auto fc = cell.force_config(flog);
    fc.poll_period_s = 0.001;
    ati::AtiCanSensor force(fc);
    ASSERT_FALSE(cell.during([&] { return force.configure(); })) << force.last_error();
    ASSERT_FALSE(cell.during([&] { return force.activate(); }));
    (void)hold_for(cell, arm, 300);
    const auto s0 = arm.stats();
    const auto f0 = force.stats();
    const double busy0 = cell.cell->wire_busy_s();
    const bool active = hold_for(cell, arm, 1000);
    const auto s = arm.stats();
    const auto f = force.stats();
    const auto syncs = s.syncs - s0.syncs;
    const auto sets = s.tpdo_sets - s0.tpdo_sets;
    const auto samples = f.samples - f0.samples;
    const double busy = (cell.cell->wire_busy_s() - busy0) / 1.0;
    // Per SYNC since the start: the clock time from its write to the end of the last TPDO1 of
    // its set on the wire.
    const auto sync_times = cell.times_of(0x080);
    std::vector<double> trips_s;
    for (std::size_t i = 0; i < sync_times.size(); ++i) {
      const auto next = i + 1 < sync_times.size() ? sync_times[i + 1] : Clock::Duration::max();
      Clock::Duration last{};
      int n = 0;
      for (std::uint8_t node = 1; node <= 5; ++node) {
        for (const auto t : cell.times_of(0x180U + node, sync_times[i])) {
          if (t < next) {
            last = std::max(last, t);
            ++n;
          }
          break;
        }
      }
      if (n == 5) trips_s.push_back(to_seconds(last - sync_times[i]));
    }
    std::printf(
        "[ figures ] lock-step, paced 1 Mbit/s, SYNC %.0f Hz, ATI poll %.0f ms: %llu SYNCs in 1 s, "
        "complete TPDO sets %llu, RPDO+SYNC -> last TPDO1 p50 %.0f us max %.0f us, ATI %llu "
        "samples (reply p50 %.0f us), wire busy %.1f %%; arm %s, force %s\n",
        1.0 / sync_s, fc.poll_period_s * 1e3, static_cast<unsigned long long>(syncs),
        static_cast<unsigned long long>(sets), s.round_trip_p50_s * 1e6, s.round_trip_max_s * 1e6,
        static_cast<unsigned long long>(samples), f.round_trip_p50_s * 1e6, 100.0 * busy,
        to_string(arm.state()), to_string(force.state()));
    EXPECT_EQ(syncs, 500U);
    EXPECT_TRUE(active) << arm.last_error();
    EXPECT_EQ(force.state(), DeviceState::kActive) << force.last_error();
    // Every set complete, every poll answered, and the round trips the driver measured are the
    // wire's times: its median and maximum are those of the SYNC -> last TPDO1 times on the
    // bus (which vary by the heartbeats every 100 ms, and by the poll's phase to the SYNC).
    EXPECT_EQ(sets, syncs);
    EXPECT_EQ(s.incomplete_sets, s0.incomplete_sets);
    EXPECT_EQ(samples, 1000U);
    EXPECT_EQ(f.sample_gaps, f0.sample_gaps);
    ASSERT_GE(trips_s.size() + 1, sync_times.size());  // the last set may be under way
    EXPECT_DOUBLE_EQ(s.round_trip_p50_s, canopen::percentile(trips_s, 0.5));
    EXPECT_DOUBLE_EQ(s.round_trip_p99_s, canopen::percentile(trips_s, 0.99));
    EXPECT_DOUBLE_EQ(s.round_trip_max_s, canopen::percentile(trips_s, 1.0));
    // At least the SYNC and five TPDO1s back to back (55 + 5 x 115 bits), and within a period.
    EXPECT_GE(canopen::percentile(trips_s, 0.0), 630e-6);
    EXPECT_LT(s.round_trip_max_s, sync_s);
    (void)cell.during([&] { return force.cleanup(); });
    (void)cell.during([&] { return arm.cleanup(); });
  }
}

TEST(CanDrivers, ProfilePositionReachesTheTarget) {
  LockstepCell cell;
  LogLines log;
  auto cfg = cell.arm_config(log);
  cfg.mode = canopen::CanopenMode::kProfilePosition;
  LockstepArm a(cell, cfg);
  ASSERT_EQ(a.arm.state(), DeviceState::kActive) << a.arm.last_error();
  cell.cell->run_for(5 * kStep);
  JointState js;
  ASSERT_TRUE(a.arm.read(js));
  JointCommand c;
  c.count = js.count;
  c.position_rad = js.position_rad;
  c.position_rad[1] += 0.03;
  const double goal = c.position_rad[1];
  EXPECT_TRUE(cell.cell->run_until(
      [&] {
        (void)a.arm.write(c);
        const auto s = a.arm.drive_status();
        return a.arm.read(js) && std::abs(js.position_rad[1] - goal) < 2e-3 && s[1].target_reached;
      },
      3s))
      << a.arm.last_error() << " at " << js.position_rad[1] << " for " << goal;
}

// ---- over the Unix hub, wall time --------------------------------------------------------------

struct HubCell {
  explicit HubCell(std::uint32_t bitrate = 0) {
    options = cell_options();
    options.can_bitrate = bitrate;
    options.can_bus_path = (dir.path() / "bus.sock").string();
    emu = std::make_unique<sim::CellEmulator>(options);
    emu->start();
  }
  ~HubCell() {
    if (emu) emu->stop();
  }
  [[nodiscard]] std::string bus() const { return "unix:" + options.can_bus_path; }
  canopen::CanopenArmConfig arm_config(LogLines& log) const {
    auto c = arm_defaults(bus(), log);
    c.sdo_timeout_s = 0.3;  // the emulator runs on wall time beside the drivers
    return c;
  }
  ati::AtiCanConfig force_config(LogLines& log) const {
    ati::AtiCanConfig c;
    c.bus = bus();
    c.stale_timeout_s = 0.2;  // as above: a descheduled emulator must not look dead
    c.log = log.sink();
    return c;
  }
  TempDir dir;
  sim::EmulatorOptions options;
  std::unique_ptr<sim::CellEmulator> emu;
};

TEST(CanDriversOverTheHub, HubGoneIsALinkLossAndResetReconnectsAndBootsAgain) {
  HubCell cell;
  LogLines log, flog;
  canopen::CanopenArm arm(cell.arm_config(log));
  ASSERT_FALSE(arm.configure()) << arm.last_error();
  ASSERT_FALSE(arm.activate()) << arm.last_error();
  ati::AtiCanSensor force(cell.force_config(flog));
  ASSERT_FALSE(force.configure()) << force.last_error();
  ASSERT_FALSE(force.activate());
  cell.emu->stop();
  cell.emu.reset();  // closes every peer: EOF on the seqpacket sockets
  ASSERT_TRUE(wait_until([&] { return arm.state() == DeviceState::kFault; }, 1.0));
  EXPECT_NE(arm.last_error().find("bus " + cell.bus() + ": link lost"), std::string::npos)
      << arm.last_error();
  ASSERT_TRUE(wait_until([&] { return force.state() == DeviceState::kFault; }, 1.0));
  EXPECT_NE(force.last_error().find("link lost"), std::string::npos) << force.last_error();
  EXPECT_TRUE(arm.reset());  // nobody listens yet: the reconnect fails and says so
  EXPECT_NE(arm.last_error().find("connect failed"), std::string::npos) << arm.last_error();
  cell.emu = std::make_unique<sim::CellEmulator>(cell.options);
  cell.emu->start();
  ASSERT_FALSE(arm.reset()) << arm.last_error() << "\n" << log.all();
  EXPECT_EQ(arm.state(), DeviceState::kActive);
  EXPECT_TRUE(log.contains("reset done: 5 node(s) booted again")) << log.all();
  ASSERT_FALSE(force.reset()) << force.last_error();
  ForceReading r;
  EXPECT_TRUE(wait_until([&] { return force.read(r); }, 1.0));
  (void)force.cleanup();
  (void)arm.cleanup();
}

// ---- the real machine's throughput (scripts/bench) ---------------------------------------------

/// Keeps writing the arm's measured position as its command for `seconds` of wall time.
void hold_on_wall_time(canopen::CanopenArm& arm, double seconds) {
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

/// SYNC at 1 kHz with 5 drives over the emulator's hub, I/O thread at normal scheduling and at
/// SCHED_FIFO 20: what this machine keeps up, with the ATI box polled at 2 ms beside it.
TEST(CanDriversRealTime, DISABLED_PdoExchangeAtOneKilohertz) {
  for (const int prio : {0, 20}) {
    HubCell cell;
    LogLines log, flog;
    auto cfg = cell.arm_config(log);
    cfg.sync_period_s = 0.001;
    cfg.io_thread_rt_priority = prio;
    canopen::CanopenArm arm(cfg);
    ASSERT_FALSE(arm.configure()) << arm.last_error();
    ASSERT_FALSE(arm.activate()) << arm.last_error();
    ati::AtiCanSensor force(cell.force_config(flog));
    ASSERT_FALSE(force.configure()) << force.last_error();
    ASSERT_FALSE(force.activate());
    hold_on_wall_time(arm, 0.3);
    const auto s0 = arm.stats();
    const auto f0 = force.stats();
    hold_on_wall_time(arm, 2.0);
    const auto s = arm.stats();
    const auto f = force.stats();
    const double syncs = static_cast<double>(s.syncs - s0.syncs);
    const double sets = static_cast<double>(s.tpdo_sets - s0.tpdo_sets);
    std::printf(
        "[ figures ] realtime pdo io=%s sync_hz=%.1f sync_p50_us=%.1f sync_p99_us=%.1f "
        "sync_max_us=%.1f overruns=%llu complete_sets_pct=%.1f rt_p50_us=%.1f rt_p99_us=%.1f "
        "ati_samples_s=%.1f ati_rt_p50_us=%.1f arm=%s\n",
        prio ? "SCHED_FIFO" : "SCHED_OTHER", syncs / 2.0, s.sync_period_p50_s * 1e6,
        s.sync_period_p99_s * 1e6, s.sync_period_max_s * 1e6,
        static_cast<unsigned long long>(s.sync_overruns - s0.sync_overruns),
        syncs > 0 ? 100.0 * sets / syncs : 0.0, s.round_trip_p50_s * 1e6, s.round_trip_p99_s * 1e6,
        static_cast<double>(f.samples - f0.samples) / 2.0, f.round_trip_p50_s * 1e6,
        to_string(arm.state()));
    (void)force.cleanup();
    (void)arm.cleanup();
  }
}

/// On the hub paced at 1 Mbit/s (each frame its worst-case bit time): 5 drives with SYNC at
/// 500 Hz and the box polled every 1 ms, then the contract's defaults at SYNC 1 kHz, which
/// overload the wire (drivers/src/canopen/README.md, bus budget).
TEST(CanDriversRealTime, DISABLED_OneMegabitBus) {
  for (const double sync_s : {0.002, 0.001}) {
    HubCell cell(1'000'000);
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
    hold_on_wall_time(arm, 0.3);
    const auto s0 = arm.stats();
    const auto f0 = force.stats();
    hold_on_wall_time(arm, 1.0);
    const auto s = arm.stats();
    const auto f = force.stats();
    const double syncs = static_cast<double>(s.syncs - s0.syncs);
    std::printf(
        "[ figures ] realtime paced sync_hz_set=%.0f ati_poll_ms=%.0f syncs_s=%.0f "
        "complete_sets_pct=%.1f rt_p50_us=%.0f rt_p99_us=%.0f ati_samples_s=%.0f "
        "ati_rt_p50_us=%.0f arm=%s force=%s\n",
        1.0 / sync_s, fc.poll_period_s * 1e3, syncs,
        syncs > 0 ? 100.0 * static_cast<double>(s.tpdo_sets - s0.tpdo_sets) / syncs : 0.0,
        s.round_trip_p50_s * 1e6, s.round_trip_p99_s * 1e6,
        static_cast<double>(f.samples - f0.samples), f.round_trip_p50_s * 1e6,
        to_string(arm.state()), to_string(force.state()));
    (void)force.cleanup();
    (void)arm.cleanup();
  }
}

}  // namespace
}  // namespace contourd::drivers
