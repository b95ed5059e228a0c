// The serial drivers' figures over the emulated link (drivers/src/dynamixel/README.md): the
// Dynamixel driver's cycle rate and transaction times with the emulator pacing the line as a wire
// at 1 Mbps and at 57 600 bps, and the FT 300's sample rate, on this machine's clock and load.
// DISABLED_: ctest skips them; scripts/bench (section 8) runs them and reports the
// "[ figures ] realtime serial" lines. They assert no rate: what must hold on any machine is
// tested on given times, exactly — the paced line's cycle takes the wire time and no cycle beats
// it (tests/sim/test_serial_line_pacing.cpp), the driver cycles once per period
// (DynamixelOnManualTime.*), the FT 300 streams at 100 Hz (Ft300OnManualTime.*).
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <thread>
#include <vector>

#include "../drivers/emulated_cell.hpp"
#include "contourd/drivers/dynamixel/timing.hpp"

namespace contourd::testing {
namespace {

struct Figures {
  double rate_hz = 0.0;
  double cycle_p50_ms = 0.0,
         cycle_p99_ms = 0.0;                  ///< between completed cycles (Sync Write + Sync Read)
  double rtt_p50_ms = 0.0, rtt_p99_ms = 0.0;  ///< Sync Read: request written to last status parsed
  double force_rate_hz = 0.0;
  /// The devices' states at the end: a loaded machine can stretch a transaction past its
  /// timeout, which is a figure here, not a failure.
  const char* arm_state = "";
  const char* ft_state = "";
};

double quantile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(q * static_cast<double>(v.size() - 1))];
}

Figures measure(std::uint32_t baud, double cycle_period_s, double seconds) {
  EmulatedCell cell(true, baud, 19200);
  LogLines log;
  auto ac = cell.arm_config(log);
  ac.serial.baud = baud;
  ac.cycle_period_s = cycle_period_s;
  ac.transaction_timeout_s = baud < 100000 ? 0.2 : 0.05;
  drivers::dynamixel::DynamixelArm arm(ac);
  auto fc = cell.force_config(log);
  fc.stale_periods = 100;  // a figure run on a loaded machine must not fault on a stall
  drivers::ft300::Ft300Sensor ft(fc);
  EXPECT_FALSE(arm.configure()) << arm.last_error();
  EXPECT_FALSE(arm.activate()) << arm.last_error();
  EXPECT_FALSE(ft.configure()) << ft.last_error();
  EXPECT_FALSE(ft.activate()) << ft.last_error();
  // Hold the present position, as the tracker does.
  drivers::JointState js;
  EXPECT_TRUE(wait_until([&] { return arm.read(js); }, 2.0));
  drivers::JointCommand cmd{js.position_rad, js.count};
  std::this_thread::sleep_for(std::chrono::milliseconds(300));  // settle
  std::vector<double> cycle_ms, rtt_ms;
  const auto t0 = std::chrono::steady_clock::now();
  const auto s0 = arm.stats();
  const auto f0 = ft.stats();
  auto last_cycles = s0.cycles;
  auto last_t = t0;
  while (std::chrono::steady_clock::now() - t0 < std::chrono::duration<double>(seconds)) {
    (void)arm.write(cmd);
    const auto s = arm.stats();
    if (s.cycles != last_cycles) {
      const auto now = std::chrono::steady_clock::now();
      // Only single-cycle steps give a cycle time (a poll that saw two cycles gives none).
      if (s.cycles == last_cycles + 1) {
        cycle_ms.push_back(std::chrono::duration<double, std::milli>(now - last_t).count());
      }
      rtt_ms.push_back(s.round_trip_s * 1e3);
      last_cycles = s.cycles;
      last_t = now;
    }
    std::this_thread::sleep_for(std::chrono::microseconds(200));
  }
  const double wall_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const auto s1 = arm.stats();
  const auto f1 = ft.stats();
  Figures f;
  f.rate_hz = static_cast<double>(s1.cycles - s0.cycles) / wall_s;
  f.cycle_p50_ms = quantile(cycle_ms, 0.5);
  f.cycle_p99_ms = quantile(cycle_ms, 0.99);
  f.rtt_p50_ms = quantile(rtt_ms, 0.5);
  f.rtt_p99_ms = quantile(rtt_ms, 0.99);
  f.force_rate_hz = static_cast<double>(f1.samples - f0.samples) / wall_s;
  f.arm_state = drivers::to_string(arm.state());
  f.ft_state = drivers::to_string(ft.state());
  (void)ft.deactivate();
  (void)arm.deactivate();
  (void)ft.cleanup();
  (void)arm.cleanup();
  return f;
}

void check(std::uint32_t baud, double cycle_period_s, double seconds) {
  const auto wire = drivers::dynamixel::timing::sync_cycle(5, 4, 10, baud);
  const Figures f = measure(baud, cycle_period_s, seconds);
  std::printf(
      "[ figures ] realtime serial baud=%u rate_hz=%.1f wire_limit_hz=%.1f wire_ms=%.3f "
      "cycle_p50_ms=%.3f cycle_p99_ms=%.3f rtt_p50_ms=%.3f rtt_p99_ms=%.3f ft300_samples_s=%.1f "
      "arm=%s ft300=%s\n",
      baud, f.rate_hz, wire.max_rate_hz(), wire.time_s * 1e3, f.cycle_p50_ms, f.cycle_p99_ms,
      f.rtt_p50_ms, f.rtt_p99_ms, f.force_rate_hz, f.arm_state, f.ft_state);
}

TEST(SerialLinkFigures, DISABLED_DynamixelAtOneMegabitAndTheFt300Stream) {
  check(1'000'000, 0.0, 4.0);
}

TEST(SerialLinkFigures, DISABLED_DynamixelAtTheFactory57600) { check(57'600, 0.0, 4.0); }

}  // namespace
}  // namespace contourd::testing
