#pragma once
/// @file
/// CompareContours: two stored closed contours aligned (by a location of the reference, or by
/// registering the reference onto the other) and the other's deviation along the reference's
/// normal. Reads the store only. Thread: the I/O thread.

#include <cstdint>
#include <optional>

#include "contour/v1/api.pb.h"
#include "contourd/daemon/api_convert.hpp"
#include "contourd/daemon/store.hpp"
#include "contourd/fit/outline.hpp"

namespace contourd::daemon::api {

/// Answers a CompareContours with a Comparison, or an Error naming the field at fault.
void compare_contours(Store& store, const contour::v1::CompareContours& m,
                      contour::v1::Response& r);

}  // namespace contourd::daemon::api
