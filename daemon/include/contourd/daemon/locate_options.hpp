#pragma once
/// @file
/// LocatePart's options: the planner's LocateOptions and the touch speed, set by name from the
/// request's params (API units, as the names say: mm, deg, mm/s) over the defaults.

#include <map>
#include <optional>
#include <string>

#include "contour/v1/api.pb.h"
#include "contourd/daemon/api_convert.hpp"
#include "contourd/fit/locate_plan.hpp"

namespace contourd::daemon {

struct LocateSetup {
  fit::LocateOptions options;
  double touch_speed_m_s = 0.005;
};

/// The defaults by name, in the names' units (what GetConfig lists as locate_params).
std::map<std::string, double> locate_defaults(double tip_radius_m);

/// Converts and validates a LocatePart's touches_max, near pose and params over the defaults; the
/// touch speed at most [safety] speed_max_m_s, the near pose inside the workspace box.
/// @return the first problem found (field "locate_part.params.<name>" and the range or the
/// limit), or nullopt with `out` filled.
std::optional<RequestError> to_locate_setup(const contour::v1::LocatePart& m, double tip_radius_m,
                                            LocateSetup& out, const SafetyConfig& safety = {});

}  // namespace contourd::daemon
