#pragma once
// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
/// @file
/// The devices' health as the daemon reports it: which device is down and what its driver
/// says, the fault a status shows for it, a monitor that logs changes, and the reset of faulted
/// devices (run off the I/O thread).

#include <boost/asio/awaitable.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/steady_timer.hpp>
#include <cstdint>
#include <string>

#include "contourd/drivers/device.hpp"

namespace contourd::daemon {

/// Why the devices are not both active, as the status reports it.
enum class DeviceFault : std::uint8_t {
  kNone,        ///< both active
  kArm,         ///< the arm is not active
  kForceRange,  ///< the force table is not active: a reading beyond its range
  kForceStale,  ///< the force table is not active for another reason
};

/// What a reset of the faulted devices did.
struct DeviceResetReport {
  std::string text;     ///< "arm reset: active; force table reset failed: ..." (empty: none reset)
  bool failed = false;  ///< a device's reset() returned an error
};

class DeviceHealth {
 public:
  /// `backend` must outlive this object. The descriptions name the devices in texts
  /// ("dynamixel arm on /dev/ttyUSB0"); empty: "<backend name> arm" / "... force table".
  DeviceHealth(boost::asio::io_context& io, drivers::Backend& backend, std::string arm_description,
               std::string force_description);

  /// "arm (dynamixel arm on PATH): <what the driver says>" for each device in fault or not
  /// active, joined by "; "; empty when both are active.
  [[nodiscard]] std::string describe() const;
  /// The fault to show while the tracker has none of its own.
  [[nodiscard]] DeviceFault fault() const;

  /// Logs every change of describe() (checked every 50 ms) until stop().
  boost::asio::awaitable<void> monitor();
  void stop();

  /// Resets the devices in fault (a Dynamixel reboot and bring-up takes most of a second: it
  /// runs on a thread of its own while the I/O thread goes on).
  boost::asio::awaitable<DeviceResetReport> reset_faulted();

 private:
  boost::asio::io_context& io_;
  drivers::Backend& backend_;
  std::string arm_description_;
  std::string force_description_;
  boost::asio::steady_timer timer_;
  bool stopped_ = false;
};

}  // namespace contourd::daemon
