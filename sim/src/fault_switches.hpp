#pragma once
// Private to sim/: the emulated cell's fault-switch language ("arm-drop=0.1",
// "can-drive-fault=3:0x8611", "clear"; names in sim/README.md "Fault switches") parsed into a
// value the serving thread applies, and the control FIFO that carries such lines. Parsing is pure:
// what the cell runs comes in as FaultTargets, so every refusal can be tested without a cell.

#include <array>
#include <cstdint>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "contourd/emulators/emulator.hpp"

namespace contourd::sim::detail {

/// A fault line refused; what() names the switch and the reason.
struct FaultError : std::invalid_argument {
  using std::invalid_argument::invalid_argument;
};

/// What the cell emulates: a switch for a device that is not there is refused.
struct FaultTargets {
  bool arm_line = false;    ///< the Dynamixel chain's pty
  bool force_line = false;  ///< the FT 300's pty
  bool can_bus = false;
  bool canopen = false;  ///< CiA 402 drives on the bus
  bool ati = false;      ///< the ATI box on the bus
  std::vector<EmulatedDrive> can_drives;
  /// arm-hangup / force-hangup without seconds, s.
  double hangup_default_s = 0.5;
};

enum class FaultSwitch : std::uint8_t {
  kClear,
  kArmDrop,           ///< value: probability
  kArmCorrupt,        ///< value: probability
  kForceDrop,         ///< value: probability
  kForceCorrupt,      ///< value: probability
  kArmSilent,         ///< on: every servo (off also ends the per-servo form)
  kServoSilent,       ///< id: one servo
  kArmHangup,         ///< value: seconds until the link comes back
  kForceHangup,       ///< value: seconds
  kServoError,        ///< id, code: Hardware Error Status bits
  kServoStatusError,  ///< id, code: error number (0 = off)
  kForceSilent,       ///< on
  kForceStreamStop,   ///< on
  kForceOffset,       ///< offset_n
  kCanDrop,           ///< value: probability
  kCanBusOff,         ///< value: seconds
  kCanHeartbeatStop,  ///< id: node
  kCanHeartbeatResume,
  kCanSilentAll,   ///< on
  kCanSilent,      ///< id: node
  kCanDriveFault,  ///< id: node, code: EMCY code
  kCanBootLate,    ///< id: node, value: seconds
  kAtiSilent,      ///< on
  kAtiStatus,      ///< code: status bits
  kAtiOffset,      ///< offset_n
};

/// One parsed fault line; which fields count depends on `what` (see FaultSwitch).
struct FaultCommand {
  FaultSwitch what = FaultSwitch::kClear;
  bool on = false;
  double value = 0.0;
  std::uint8_t id = 0;
  std::uint32_t code = 0;
  std::array<double, 3> offset_n{};
};

/// Parses one fault line (surrounding blanks and a line end are ignored).
/// @throws FaultError naming the unknown switch or the bad value.
FaultCommand parse_fault(std::string_view line, const FaultTargets& targets);

/// The control FIFO: created at `path` (a stale one is replaced), read without blocking, removed
/// by the destructor. It holds a writer of its own so it never reports a hang-up between writers.
class ControlFifo {
 public:
  /// @throws std::runtime_error naming the path.
  explicit ControlFifo(std::string path);
  ~ControlFifo();
  ControlFifo(const ControlFifo&) = delete;
  ControlFifo& operator=(const ControlFifo&) = delete;

  /// The descriptor to poll for input.
  [[nodiscard]] int fd() const noexcept { return fd_; }
  /// Reads what is there and returns the complete non-empty lines (a partial line waits).
  std::vector<std::string> read_lines();

 private:
  std::string path_;
  int fd_ = -1;
  int keep_fd_ = -1;
  std::string text_;
};

}  // namespace contourd::sim::detail
