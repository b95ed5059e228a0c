#pragma once
/// @file
/// A chain of Dynamixel Protocol 2.0 servos (X-series control table) on one serial line, as an
/// `Arm`: one servo per joint, position mode, Sync Write of the goals and Sync Read of present
/// current, velocity and position every cycle on the driver's own I/O thread.
///
/// Bring-up (activate): ping every ID, check the model number, read the firmware; read each
/// servo's Torque Enable: a servo already holding (torque on, the settings right: a restart
/// after a crash) is never turned off, one with the torque off gets the return delay (optional)
/// and operating mode 3 (position); then the profile, the goals seeded from the present
/// positions, torque on, and the Bus Watchdog (98) armed: nothing jumps, nothing goes limp, and
/// if the driver stops talking (the daemon died) the servos stop where they are.
/// Faults: a status packet with the alert bit (the servo's Hardware Error Status is then read and
/// named: overload, overheating, input voltage, motor encoder, electrical shock), a status error
/// number, no reply after the retries (timeout, lost servo), a hang-up. reset() reboots the
/// faulted servos (REBOOT clears a shutdown) and runs the bring-up again.
/// A hang-up (USB adapter unplugged) is not a latched fault: the I/O thread reconnects with
/// back-off, runs the bring-up again (seeded from the present positions) and resumes.

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "contourd/drivers/device.hpp"
#include "contourd/drivers/mailbox.hpp"
#include "contourd/drivers/serial/serial_port.hpp"

namespace contourd::drivers::dynamixel {

/// One joint = one servo.
struct JointConfig {
  std::uint8_t id = 1;                     ///< Dynamixel ID, 0..252
  std::int32_t zero_offset_counts = 2048;  ///< encoder counts at joint angle 0
  int direction = 1;                       ///< +1: joint angle grows with the counts (CCW), -1
  double gear_ratio = 1.0;                 ///< motor revolutions per joint revolution (> 0)
  double lower_rad = -3.0;                 ///< joint limits; commands are clamped into them
  double upper_rad = 3.0;
};

struct ArmConfig {
  /// Line settings. The X-series factory baud is 57600 (SerialConfig's default); a chain
  /// run at 1 Mbps carries about 17 times the cycle rate (drivers/src/dynamixel/README.md).
  serial::SerialConfig serial;
  std::vector<JointConfig> joints;
  std::int32_t counts_per_revolution = 4096;
  /// Operating Mode 4 (extended position: multi-turn, goals in ±1,048,575 counts) instead of 3
  /// (position: 0..counts_per_revolution-1, one motor revolution). A joint geared down
  /// (gear_ratio > 1) needs it once its range spans more than one motor revolution; it also
  /// multiplies the joint's resolution by the gear ratio (4096 counts of a direct-drive joint
  /// are 1.5 mrad, which a force-controlled trace cannot regulate finely:
  /// drivers/src/dynamixel/README.md).
  bool extended_position = false;
  /// Model number every servo must report (XM430-W350: 1020); 0 accepts any.
  std::uint16_t expected_model = 1020;
  /// Profile Velocity (112) and Acceleration (108) in the servo's units (0.229 rpm,
  /// 214.577 rev/min^2); 0 = no profile (the servo moves as fast as it can).
  std::uint32_t profile_velocity = 0;
  std::uint32_t profile_acceleration = 0;
  /// Return Delay Time (9) to write at bring-up, µs (2 µs units; the factory value is 500 µs,
  /// which costs 0.5 ms per servo per Sync Read); negative leaves it alone.
  int return_delay_us = 0;
  /// Longest wait for one reply (a Sync Read's last status), s.
  double transaction_timeout_s = 0.010;
  /// Extra attempts of a transaction that timed out or came back corrupted.
  int retries = 2;
  /// If write() has not been called for this long, the goals hold the last measured position, s.
  double stale_command_timeout_s = 0.050;
  /// Shortest cycle, s (0: back to back, as fast as the link carries).
  double cycle_period_s = 0.001;
  /// Read Present Current (126) and Velocity (128) with the position (one 10-byte Sync Read
  /// instead of 4 bytes).
  bool read_current_and_velocity = true;
  /// Reconnect back-off after a hang-up: first wait, doubling up to the maximum, s.
  double reconnect_initial_s = 0.05;
  double reconnect_max_s = 2.0;
  /// Wait after REBOOT before pinging again, s (a real servo restarts its firmware).
  double reboot_wait_s = 0.6;
  /// Torque off on cleanup() (the arm goes limp).
  bool torque_off_on_cleanup = true;
  /// Bus Watchdog armed at bring-up, s (20 ms units, 0.02..2.54 s; 0: off): a servo that hears
  /// no instruction for this long stops and refuses goals until the next bring-up clears it.
  /// Disarmed by deactivate() and cleanup(), so a clean stop holds without a watchdog error.
  double bus_watchdog_s = 0.500;
  /// The clock samples are stamped with (the backend's) and every wait (timeouts, the cycle
  /// period, back-off, the reboot wait) runs on; nullptr: SteadyClock::instance().
  const Clock* clock = nullptr;
  /// Log lines (state changes, reconnects, faults). May be empty.
  LogSink log;
};

/// Checks a configuration; throws std::invalid_argument naming the field ("joints[2].id ...").
void validate(const ArmConfig& config);

/// Encoder counts of joint angle `q_rad` (rounded), and back.
std::int32_t rad_to_counts(const JointConfig& j, std::int32_t counts_per_rev,
                           double q_rad) noexcept;
double counts_to_rad(const JointConfig& j, std::int32_t counts_per_rev,
                     std::int32_t counts) noexcept;

/// Counters of the cyclic exchange (any thread).
struct ArmStats {
  std::uint64_t cycles = 0;            ///< completed Sync Write + Sync Read cycles
  std::uint64_t retries = 0;           ///< transactions repeated after a timeout or a bad CRC
  std::uint64_t crc_errors = 0;        ///< status packets dropped for a bad CRC
  std::uint64_t dropped_bytes = 0;     ///< bytes not part of a valid status packet
  std::uint64_t clamped_commands = 0;  ///< set-points clamped into the joint limits
  std::uint64_t stale_holds = 0;       ///< times the stale-command watchdog took over
  std::uint64_t reconnects = 0;        ///< successful reconnects after a hang-up
  double cycle_rate_hz = 0.0;          ///< over the last second
  double round_trip_s = 0.0;           ///< last Sync Read: request written to last status parsed
  double max_round_trip_s = 0.0;
  double mean_round_trip_s = 0.0;  ///< since activation
};

class DynamixelArm final : public Arm {
 public:
  /// @throws std::invalid_argument (validate()).
  explicit DynamixelArm(ArmConfig config);
  ~DynamixelArm() override;
  DynamixelArm(const DynamixelArm&) = delete;
  DynamixelArm& operator=(const DynamixelArm&) = delete;

  /// Opens the port, pings every servo, checks the model, reads the firmware.
  std::error_code configure() override;
  /// Bring-up (hold what holds, mode, profile, seed, torque on, watchdog) and start of the I/O
  /// thread.
  std::error_code activate() override;
  /// Stops the I/O thread and disarms the bus watchdog; the servos hold their last goal (torque
  /// stays on).
  std::error_code deactivate() override;
  /// Torque off (if configured) and close the port.
  std::error_code cleanup() override;
  /// REBOOT to the faulted servos, then configure and (if it was active) activate again.
  std::error_code reset() override;
  [[nodiscard]] DeviceState state() const noexcept override;
  [[nodiscard]] std::string last_error() const override;

  [[nodiscard]] std::size_t joint_count() const noexcept override;
  [[nodiscard]] bool read(JointState& out) noexcept override;
  [[nodiscard]] bool write(const JointCommand& cmd) noexcept override;

  [[nodiscard]] ArmStats stats() const noexcept;
  /// "XM430 model 1020 firmware 38" per servo, after configure().
  [[nodiscard]] std::vector<std::string> servo_info() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Factory: a DynamixelArm behind the Arm interface.
std::unique_ptr<Arm> make_dynamixel_arm(ArmConfig config);

}  // namespace contourd::drivers::dynamixel
