#pragma once
// The wall-clock time stored with records (contours, locations, calibrations): ms since 1970.
#include <chrono>
#include <cstdint>

namespace contourd::daemon {

inline std::int64_t now_unix_ms() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

}  // namespace contourd::daemon
