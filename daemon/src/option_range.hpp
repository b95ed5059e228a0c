#pragma once
// The range check LocatePart's and Calibrate's options share (locate_options.cpp,
// calibrate_options.cpp): one wording for each way a value can miss its option's range.
#include <fmt/format.h>

#include <cmath>
#include <string>
#include <string_view>

namespace contourd::daemon::detail {

/// An option's accepted range, in the option's API units.
struct OptionRange {
  double min, max;     ///< min exclusive unless min_inclusive
  bool min_inclusive;  ///< also: the message gives the range as "in min .. max"
  bool integral;
};

/// "" when `value` fits `r`, else "NAME must be ..., got VALUE".
inline std::string option_range_issue(std::string_view name, const OptionRange& r, double value) {
  const bool low_ok = r.min_inclusive ? value >= r.min : value > r.min;
  if (std::isfinite(value) && low_ok && value <= r.max &&
      (!r.integral || value == std::floor(value)))
    return {};
  if (r.min_inclusive)
    return fmt::format("{} must be {}in {:g} .. {:g}, got {:g}", name,
                       r.integral ? "an integer " : "", r.min, r.max, value);
  return fmt::format("{} must be above {:g} and at most {:g}, got {:g}", name, r.min, r.max, value);
}

}  // namespace contourd::daemon::detail
