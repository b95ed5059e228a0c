#pragma once
/// @file
/// The SDO part of a CiA 402 drive's boot (docs/canopen-bring-up.md): what the master checks in
/// the object dictionary, and the writes that map the PDOs, set the heartbeats, the
/// interpolation period, the profile parameters and the mode of operation, in the order they
/// go out. Pure code: the arm driver sends them; tests read them without a bus.

#include <cstdint>
#include <string>
#include <vector>

#include "contourd/drivers/canopen/arm_driver.hpp"
#include "contourd/drivers/canopen/cia402.hpp"

namespace contourd::drivers::canopen {

/// One expedited SDO download: `size` bytes of `value`, little-endian.
struct SdoWrite {
  std::uint16_t index = 0;
  std::uint8_t sub = 0;
  std::uint8_t size = 0;
  std::uint32_t value = 0;
};

/// The mode of operation the driver's mode selects.
cia402::Mode drive_mode(CanopenMode mode) noexcept;

/// "" when 0x1000 `device_type` is a CiA 402 drive's; otherwise why not, naming the node.
std::string check_device_type(std::uint8_t node, std::uint32_t device_type);
/// "" when 0x6502 `supported_modes` include `mode`; otherwise why not, naming the node.
std::string check_drive_modes(std::uint8_t node, std::uint32_t supported_modes, cia402::Mode mode);
/// "" when 0x6061 (the low byte of `display`) shows `mode`; otherwise what it shows.
std::string check_mode_display(std::uint8_t node, std::uint32_t display, cia402::Mode mode);

/// The boot writes for node `node` under `config`, in order: RPDO1 (controlword, target
/// position) and TPDO1 (statusword, position actual) mapped while invalid and then made valid,
/// both synchronous; heartbeat producer 0x1017 and consumer 0x1016 of the master; 0x60C2
/// interpolation period (ms); the following-error window when set; the profile parameters in
/// profile position; last the mode 0x6060.
std::vector<SdoWrite> drive_setup_writes(const CanopenArmConfig& config, std::uint8_t node);

}  // namespace contourd::drivers::canopen
