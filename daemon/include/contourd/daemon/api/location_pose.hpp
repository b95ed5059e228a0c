#pragma once
/// @file
/// The pose of a stored location, for the requests that work on a located part (StartReplay,
/// CompareContours). Thread: the I/O thread.

#include <cstdint>
#include <optional>
#include <string>

#include "contourd/daemon/api_convert.hpp"
#include "contourd/daemon/store.hpp"
#include "contourd/fit/outline.hpp"

namespace contourd::daemon::api {

/// The pose location `location_id` found for a part like `reference_id` (it carries the
/// reference onto the placed part), or why it cannot be used: no such location (NOT_FOUND), a
/// location of another reference, one still running, or one that did not locate the part
/// (INVALID_ARGUMENT). `field` names the request's field in the error.
std::optional<RequestError> location_pose(Store& store, std::int64_t reference_id,
                                          std::int64_t location_id, const std::string& field,
                                          fit::Pose2& pose);

}  // namespace contourd::daemon::api
