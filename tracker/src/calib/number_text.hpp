#pragma once
// A number as text in the fits' messages: printf's spec, three significant digits by default.
#include <cstdio>
#include <string>

namespace contourd::calib {

inline std::string fmt(double v, const char* spec = "%.3g") {
  char buf[64];
  std::snprintf(buf, sizeof buf, spec, v);
  return buf;
}

}  // namespace contourd::calib
