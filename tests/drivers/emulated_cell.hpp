#pragma once
// Test helpers for the serial drivers: the emulated cell (Dynamixel chain + FT 300 on ptys,
// backed by the ODE cell) in a temporary directory, driver configs pointing at it, and waits.
#include <gtest/gtest.h>
#include <stdlib.h>

#include <chrono>
#include <filesystem>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "../support/process.hpp"
#include "contourd/drivers/dynamixel/arm_driver.hpp"
#include "contourd/drivers/ft300/force_driver.hpp"
#include "contourd/emulators/emulator.hpp"
#include "contourd/part/part.hpp"

namespace contourd::testing {

/// Collects log lines (driver log sinks are called from their I/O threads).
class LogLines {
 public:
  drivers::LogSink sink() {
    return [this](int, std::string line) {
      std::lock_guard lock(mutex_);
      lines_.push_back(std::move(line));
    };
  }
  bool contains(const std::string& s) const {
    std::lock_guard lock(mutex_);
    for (const auto& l : lines_) {
      if (l.find(s) != std::string::npos) return true;
    }
    return false;
  }
  std::string all() const {
    std::lock_guard lock(mutex_);
    std::string s;
    for (const auto& l : lines_) s += l + "\n";
    return s;
  }

 private:
  mutable std::mutex mutex_;
  std::vector<std::string> lines_;
};

/// Polls `pred` every millisecond for up to `timeout_s`.
inline bool wait_until(const std::function<bool()>& pred, double timeout_s) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  while (std::chrono::steady_clock::now() < end) {
    if (pred()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  return pred();
}

/// A temporary directory removed at the end.
using TempDir = contourd::test::TempDir;

/// The emulated cell serving on its own thread.
struct EmulatedCell {
  explicit EmulatedCell(bool power_up_stream = true, std::uint32_t arm_baud = 0,
                        std::uint32_t force_baud = 0) {
    sim::EmulatorOptions o;
    o.sim.part = sim::load_part(std::filesystem::path(CONTOURD_PARTS_DIR) / "square-60.json");
    o.arm_link = (dir.path() / "dxl").string();
    o.force_link = (dir.path() / "ft300").string();
    o.force_power_up_stream = power_up_stream;
    o.arm_baud = arm_baud;
    o.force_baud = force_baud;
    o.hangup_default_s = 0.2;
    o.fault_seed = 7;
    o.sim.seed = 7;
    emu = std::make_unique<sim::CellEmulator>(o);
    emu->start();
  }
  ~EmulatedCell() { emu->stop(); }

  [[nodiscard]] std::string arm_path() const { return (dir.path() / "dxl").string(); }
  [[nodiscard]] std::string force_path() const { return (dir.path() / "ft300").string(); }

  /// Driver config for the default arm's joints, IDs 1..n, the emulator's conversions.
  drivers::dynamixel::ArmConfig arm_config(LogLines& log) const {
    drivers::dynamixel::ArmConfig c;
    c.serial.path = arm_path();
    c.serial.baud = 1'000'000;
    const auto spec = tracker::default_arm();
    for (std::size_t i = 0; i < spec.joints.size(); ++i) {
      drivers::dynamixel::JointConfig j;
      j.id = static_cast<std::uint8_t>(i + 1);
      j.lower_rad = spec.joints[i].lower_rad;
      j.upper_rad = spec.joints[i].upper_rad;
      c.joints.push_back(j);
    }
    // Generous for a loaded 2-core test machine (a descheduled emulator must not look dead).
    c.transaction_timeout_s = 0.050;
    c.retries = 2;
    c.stale_command_timeout_s = 0.050;
    c.reconnect_initial_s = 0.020;
    c.reconnect_max_s = 0.200;
    c.reboot_wait_s = 0.010;
    c.log = log.sink();
    return c;
  }

  drivers::ft300::ForceConfig force_config(LogLines& log) const {
    drivers::ft300::ForceConfig c;
    c.serial.path = force_path();
    c.quiet_s = 0.040;
    c.settle_s = 0.020;
    c.transaction_timeout_s = 0.100;
    c.stale_periods = 20;  // 200 ms: see above
    c.reconnect_initial_s = 0.020;
    c.reconnect_max_s = 0.200;
    c.log = log.sink();
    return c;
  }

  TempDir dir;
  std::unique_ptr<sim::CellEmulator> emu;
};

}  // namespace contourd::testing
