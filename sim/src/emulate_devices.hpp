#pragma once
// Private to sim/: the protocol servers behind CellEmulator. Each takes the bytes a driver sent
// and appends the bytes the device would answer; the cell moves the bytes over the ptys, applies
// the wire faults and steps the world. One thread owns each server.

#include <array>
#include <cstdint>
#include <span>
#include <vector>

#include "contourd/drivers/device.hpp"
#include "contourd/drivers/dynamixel/protocol.hpp"
#include "contourd/emulators/emulator.hpp"

namespace contourd::sim::detail {

/// A chain of X-series servos (XM430 control table) speaking Protocol 2.0.
class DynamixelServer {
 public:
  DynamixelServer(std::vector<EmulatedServo> servos, std::int32_t counts_per_revolution,
                  std::span<const tracker::JointSpec> joints);

  /// Bytes from the master (the driver); replies are appended to `out`.
  void receive(std::span<const std::uint8_t> in, std::vector<std::uint8_t>& out);

  /// World side: present position/velocity from the ODE arm's motor angles.
  void update_present(const drivers::JointState& s) noexcept;
  /// World side: the set-points (torque on: the goal; torque off: where the motor is).
  void goals(drivers::JointCommand& cmd) const noexcept;
  /// World side: `dt_s` passed; a servo whose Bus Watchdog (98) is armed and that heard no
  /// instruction for that long trips it: it stops where it is (goal = present position, torque
  /// stays on), reads -1 and refuses goal writes until 0 is written.
  void advance(double dt_s) noexcept;

  // Fault switches.
  void set_silent_all(bool on) noexcept { silent_all_ = on; }
  /// Servo `id` stops answering (lost servo); false brings it back.
  void set_silent(std::uint8_t id, bool on) noexcept;
  /// Raises Hardware Error Status bits on servo `id` (a shutdown: torque off, alert bit in every
  /// status until REBOOT).
  void raise_hardware_error(std::uint8_t id, std::uint8_t bits) noexcept;
  /// Every status of servo `id` carries error number `number` (0: off).
  void set_status_error(std::uint8_t id, std::uint8_t number) noexcept;
  void clear_faults() noexcept;
  /// Sum of the Return Delay Times of the status packets sent since the last call, s.
  double take_return_delay_s() noexcept {
    const double d = return_delay_s_;
    return_delay_s_ = 0.0;
    return d;
  }

  std::uint64_t instructions = 0;
  std::uint64_t status_packets = 0;
  std::uint64_t sync_writes = 0;
  std::uint64_t reboots = 0;
  std::uint64_t torque_offs = 0;            ///< writes that turned a servo's torque off
  std::uint64_t bus_watchdog_trips = 0;     ///< servos that stopped on their bus watchdog
  std::uint32_t bus_watchdog_armed = 0;     ///< servos whose bus watchdog is armed now
  std::uint8_t bus_watchdog_units_min = 0;  ///< smallest armed value (20 ms units); 0: none

 private:
  struct Servo {
    EmulatedServo cfg;
    std::array<std::uint8_t, 256> table{};
    bool silent = false;
    std::uint8_t status_error = 0;
    double present_rad = 0.0;
    double unheard_s = 0.0;  ///< since the last instruction addressed to it
  };
  /// An instruction reached servo `id` (kBroadcastId: all of them).
  void heard(std::uint8_t id) noexcept;
  void count_watchdogs() noexcept;
  Servo* find(std::uint8_t id) noexcept;
  void status(Servo& s, std::uint8_t error, std::span<const std::uint8_t> params,
              std::vector<std::uint8_t>& out);
  std::uint8_t error_byte(const Servo& s, std::uint8_t number) const noexcept;
  /// Applies a write; returns the error number (0 ok).
  std::uint8_t write(Servo& s, std::uint16_t address, std::span<const std::uint8_t> data) noexcept;
  void reboot(Servo& s) noexcept;
  void handle(const drivers::dynamixel::Packet& p, std::vector<std::uint8_t>& out);

  std::vector<Servo> servos_;
  std::int32_t cpr_;
  std::vector<double> lower_rad_, upper_rad_;
  drivers::dynamixel::PacketParser parser_{drivers::dynamixel::PacketParser::Mode::kInstruction};
  bool silent_all_ = false;
  double return_delay_s_ = 0.0;
};

/// A Robotiq FT 300: Modbus RTU registers, the stream (start by FC16 0x0200 into 410, stop by a
/// run of 0xFF bytes).
class Ft300Server {
 public:
  Ft300Server(bool stream_at_power_up, double rate_hz)
      : streaming_(stream_at_power_up), period_s_(1.0 / rate_hz) {}

  void receive(std::span<const std::uint8_t> in, std::vector<std::uint8_t>& out);
  /// Emits the stream frames due by `now_s` into `out`.
  void tick(double now_s, std::vector<std::uint8_t>& out);
  /// The reading the registers and the stream report (table frame = sensor frame).
  void set_reading(const drivers::ForceReading& r) noexcept { reading_ = r; }

  void set_silent(bool on) noexcept { silent_ = on; }
  void set_stream_stopped(bool on) noexcept { stream_stopped_ = on; }
  void set_offset(double fx_n, double fy_n, double fz_n) noexcept { offset_ = {fx_n, fy_n, fz_n}; }
  /// Power cycle (after a hang-up): the stream restarts if it does at power-up.
  void power_up(bool stream) noexcept {
    streaming_ = stream;
    buf_len_ = 0;
    ff_run_ = 0;
  }
  [[nodiscard]] bool streaming() const noexcept { return streaming_; }

  std::uint64_t requests = 0;
  std::uint64_t frames = 0;
  std::uint64_t starts = 0;
  std::uint64_t stops = 0;

 private:
  std::array<std::int16_t, 6> counts() const noexcept;
  void handle(std::span<const std::uint8_t> frame, std::vector<std::uint8_t>& out);

  bool streaming_;
  double period_s_;
  double next_frame_s_ = 0.0;
  drivers::ForceReading reading_{};
  std::array<double, 3> offset_{};
  bool silent_ = false;
  bool stream_stopped_ = false;
  std::array<std::uint8_t, 512> buf_{};
  std::size_t buf_len_ = 0;
  std::size_t ff_run_ = 0;
};

}  // namespace contourd::sim::detail
