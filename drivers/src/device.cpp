#include "contourd/drivers/device.hpp"

namespace contourd::drivers {

const char* to_string(DeviceState s) noexcept {
  switch (s) {
    case DeviceState::kUnconfigured:
      return "unconfigured";
    case DeviceState::kInactive:
      return "inactive";
    case DeviceState::kActive:
      return "active";
    case DeviceState::kFault:
      return "fault";
  }
  return "unknown";
}

}  // namespace contourd::drivers
