#pragma once
/// @file
/// The backend factory: the simulated cell (`--sim`, the default) or the hardware drivers
/// (`backend.type = "hardware"`, [hardware.arm] and [hardware.force]).

#include <memory>
#include <string>

#include "contourd/daemon/config.hpp"
#include "contourd/drivers/device.hpp"
#include "contourd/tracker/kinematics.hpp"

namespace contourd::daemon {

struct BackendSetup {
  std::unique_ptr<drivers::Backend> backend;
  std::string object_name;        ///< sim: the part's name
  std::string object_path;        ///< sim: the part file
  std::string arm_description;    ///< hardware: "dynamixel arm on /dev/ttyUSB0"
  std::string force_description;  ///< hardware: "ft300 force table on /dev/ttyUSB1"
  /// hardware: the coarsest joint's encoder step, rad (one count); 0: continuous (sim).
  double position_resolution_rad = 0.0;
};

/// The shipped sample part square-60.json: next to the executable
/// (../share/contourd/parts/), else in the source tree's sim/parts/.
/// @throws std::runtime_error if neither exists.
std::string default_part_path();

/// Builds, configures and activates the backend the config asks for.
/// @throws ConfigError for a hardware setting the drivers refuse (joint count, limits outside
/// the encoder's range ...), std::runtime_error naming the device, its path and what its driver
/// said when a bring-up fails (nothing is left half-started), std::invalid_argument from the
/// part reader.
BackendSetup make_backend(const Config& config, const tracker::ArmSpec& arm);

}  // namespace contourd::daemon
