#pragma once
/// @file
/// The hardware backend's configuration: `[hardware.arm]` and `[hardware.force]`, each naming
/// its driver (`driver = "dynamixel"` or `"canopen"`, `driver = "ft300"` or `"ati-can"`) and
/// that driver's settings (every key documented in systemd/contourd.toml).
///
/// Adding a driver (e.g. `driver = "canopen"` for the arm): add its config type to the
/// `settings` variant below, write one parse function in daemon/src/hardware_config.cpp and
/// list it in that file's driver table (or put it in a file of its own, as
/// daemon/src/hardware_config_can.cpp does, declared in daemon/src/hardware_keys.hpp), write
/// one build function in daemon/src/backend.cpp (the std::visit there does not compile until
/// it exists), and document the keys in
/// systemd/contourd.toml (a test checks that every key the parser accepts is documented).

#include <map>
#include <string>
#include <variant>
#include <vector>

#include "contourd/drivers/ati/force_driver.hpp"
#include "contourd/drivers/canopen/arm_driver.hpp"
#include "contourd/drivers/dynamixel/arm_driver.hpp"
#include "contourd/drivers/ft300/force_driver.hpp"

namespace contourd::daemon {

/// `[hardware.arm]`.
struct HardwareArmConfig {
  std::string driver;  ///< "dynamixel", "canopen"; empty: no [hardware.arm] given
  std::string where;   ///< "FILE:LINE:COL" of the section, for later errors
  std::map<std::string, std::string> key_where;  ///< key -> "FILE:LINE:COL" where it was set
  /// Joint limit overrides, rad, one entry per joint (or empty: the arm model's limits).
  std::vector<double> lower_rad;
  std::vector<double> upper_rad;
  /// The driver's own configuration; joints' limits, clock and log are filled in by the
  /// backend factory (limits from the arm model unless overridden).
  std::variant<std::monostate, drivers::dynamixel::ArmConfig, drivers::canopen::CanopenArmConfig>
      settings;
  /// The device for messages: "dynamixel arm on /dev/ttyUSB0", "canopen arm on can0".
  [[nodiscard]] std::string describe() const;
  /// Where `key` was set, else the section.
  [[nodiscard]] std::string at(const std::string& key) const;
};

/// `[hardware.force]`.
struct HardwareForceConfig {
  std::string driver;  ///< "ft300", "ati-can"; empty: no [hardware.force] given
  std::string where;
  std::map<std::string, std::string> key_where;
  std::variant<std::monostate, drivers::ft300::ForceConfig, drivers::ati::AtiCanConfig> settings;
  [[nodiscard]] std::string describe() const;
  [[nodiscard]] std::string at(const std::string& key) const;
};

/// `[hardware]`.
struct HardwareConfig {
  HardwareArmConfig arm;
  HardwareForceConfig force;
  std::string toml;  ///< the [hardware] table as given (for to_toml())
};

/// The drivers the parser knows, for messages and the documentation test.
std::vector<std::string> arm_driver_names();
std::vector<std::string> force_driver_names();
/// Every key the parser accepts for a driver (besides `driver`), for the documentation test.
std::vector<std::string> arm_driver_keys(const std::string& driver);
std::vector<std::string> force_driver_keys(const std::string& driver);

}  // namespace contourd::daemon
