#pragma once
// A CANopen word as text in the drivers' messages: 0x followed by `digits` upper-case hex digits.
#include <cstdint>
#include <cstdio>
#include <string>

namespace contourd::drivers::canopen {

inline std::string hex(std::uint32_t v, int digits) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "0x%0*X", digits, v);
  return buf;
}

}  // namespace contourd::drivers::canopen
