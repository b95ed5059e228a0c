#pragma once
/// @file
/// A stored calibration as the API carries it (mm and degrees at the API, SI in the record).

#include "contour/v1/api.pb.h"
#include "contourd/daemon/store.hpp"

namespace contourd::daemon::api {

/// Fills every field of `out` from `r`; `active`: it is the model in use.
void fill_calibration(const CalibrationRecord& r, bool active, contour::v1::Calibration& out);

}  // namespace contourd::daemon::api
