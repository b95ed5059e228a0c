#pragma once
/// @file
/// A Robotiq FT 300 style 6-axis sensor on RS-485 as the force table's `ForceSensor`.
///
/// Bring-up (configure): listen for a power-up stream and jam it (bursts of 0xFF until the line
/// is quiet), read the identification registers (firmware 500..502, "FTS" + version; serial
/// number 510..513; production year 514). activate(): stream mode writes 0x0200 into register
/// 410 and the I/O thread parses the 100 Hz frames (resynchronising after garbage); polled mode
/// (the fallback) reads registers 180..185 every poll period instead. Samples are scaled to N and
/// N·m, mapped from the sensor's frame to the table's, stamped on the driver's clock.
/// Faults: no frame for `stale_periods` periods, a reading at or beyond the sensor's range
/// (saturation), Modbus timeouts and exceptions, a hang-up (reconnected with back-off, not
/// latched). deactivate() stops the stream (0xFF bursts).

#include <array>
#include <cstdint>
#include <memory>
#include <string>

#include "contourd/drivers/device.hpp"
#include "contourd/drivers/ft300/stream.hpp"
#include "contourd/drivers/mailbox.hpp"
#include "contourd/drivers/serial/serial_port.hpp"

namespace contourd::drivers::ft300 {

/// 19200 baud 8N1, the FT 300's line.
serial::SerialConfig default_serial_config();

enum class AcquisitionMode : std::uint8_t {
  kStream,  ///< raw 16-byte frames at 100 Hz after the start command
  kPolled,  ///< FC03 reads of registers 180..185 every poll_period_s
};

struct ForceConfig {
  serial::SerialConfig serial = default_serial_config();
  std::uint8_t slave_id = kSlaveId;
  AcquisitionMode mode = AcquisitionMode::kStream;
  /// Polled mode: one read of 180..185 every this, s.
  double poll_period_s = 0.010;
  /// The stream's nominal rate, Hz (stale detection uses its period).
  double stream_rate_hz = 100.0;
  /// No sample for this many periods: fault.
  int stale_periods = 5;
  /// The sensor's range; a reading at or beyond it (or a count at the int16 extremes) is a
  /// saturation fault. FT 300: ±300 N, ±30 N·m.
  double force_range_n = 300.0;
  double moment_range_nm = 30.0;
  /// Sensor frame to table frame in the x-y plane, row-major 2×2 (applied to the force and the
  /// moment x, y): table = R · sensor. Identity: the sensor's axes are the table's. A sensor
  /// mounted upside down would be {1, 0, 0, -1} with z_sign = -1.
  std::array<double, 4> xy_matrix{1.0, 0.0, 0.0, 1.0};
  double z_sign = 1.0;
  /// Longest wait for a Modbus reply, s, and extra attempts after a timeout or bad CRC.
  double transaction_timeout_s = 0.100;
  int retries = 2;
  /// Jamming: the line counts as quiet after this long without a byte, s; then wait settle_s
  /// before any Modbus request; give up after jam_timeout_s.
  double quiet_s = 0.080;
  double settle_s = 0.100;
  double jam_timeout_s = 3.0;
  /// Require 'F' in the high byte of register 500 (what the vendor driver checks).
  bool check_identity = true;
  /// Reconnect back-off after a hang-up, s.
  double reconnect_initial_s = 0.05;
  double reconnect_max_s = 2.0;
  /// The clock samples are stamped with and every wait (timeouts, periods, back-off, settle)
  /// runs on; nullptr: SteadyClock::instance().
  const Clock* clock = nullptr;
  LogSink log;
};

/// Throws std::invalid_argument naming the field.
void validate(const ForceConfig& config);

/// Counts to the table frame: scaling (÷100 N, ÷1000 N·m) then the frame mapping.
ForceReading to_table_frame(const ForceConfig& config,
                            const std::array<std::int16_t, 6>& counts) noexcept;

struct ForceStats {
  std::uint64_t samples = 0;
  std::uint64_t crc_errors = 0;
  std::uint64_t dropped_bytes = 0;
  std::uint64_t modbus_retries = 0;
  std::uint64_t reconnects = 0;
  double rate_hz = 0.0;            ///< measured over the last second
  double poll_round_trip_s = 0.0;  ///< polled mode: request written to reply decoded
};

class Ft300Sensor final : public ForceSensor {
 public:
  /// @throws std::invalid_argument (validate()).
  explicit Ft300Sensor(ForceConfig config);
  ~Ft300Sensor() override;
  Ft300Sensor(const Ft300Sensor&) = delete;
  Ft300Sensor& operator=(const Ft300Sensor&) = delete;

  std::error_code configure() override;
  std::error_code activate() override;
  std::error_code deactivate() override;
  std::error_code cleanup() override;
  std::error_code reset() override;
  [[nodiscard]] DeviceState state() const noexcept override;
  [[nodiscard]] std::string last_error() const override;
  [[nodiscard]] ForceFault force_fault() const override;
  [[nodiscard]] bool read(ForceReading& out) noexcept override;

  [[nodiscard]] ForceStats stats() const noexcept;
  /// "FTS 1.2.3, serial 4A52..., 2014" after configure().
  [[nodiscard]] std::string identity() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Factory: an Ft300Sensor behind the ForceSensor interface.
std::unique_ptr<ForceSensor> make_ft300_sensor(ForceConfig config);

}  // namespace contourd::drivers::ft300
