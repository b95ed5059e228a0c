#include "contourd/daemon/api/location_pose.hpp"

#include <fmt/format.h>

namespace contourd::daemon::api {

namespace v1 = contour::v1;

std::optional<RequestError> location_pose(Store& store, std::int64_t reference_id,
                                          std::int64_t location_id, const std::string& field,
                                          fit::Pose2& pose) {
  const auto loc = store.get_location(location_id);
  if (!loc) {
    return RequestError{
        v1::Error::NOT_FOUND, field,
        fmt::format("no location {}: locate the part first (contourctl locate)", location_id)};
  }
  if (loc->reference_id != reference_id) {
    return RequestError{v1::Error::INVALID_ARGUMENT, field,
                        fmt::format("location {} is of contour {}, not of contour {}: locate "
                                    "the part against contour {}",
                                    location_id, loc->reference_id, reference_id, reference_id)};
  }
  if (!loc->done) {
    return RequestError{
        v1::Error::INVALID_ARGUMENT, field,
        fmt::format("location {} is still touching the part: wait for it to end", location_id)};
  }
  if (!loc->ok) {
    return RequestError{v1::Error::INVALID_ARGUMENT, field,
                        fmt::format("location {} did not locate the part ({}): nothing is done "
                                    "on a part that failed to locate",
                                    location_id, loc->message)};
  }
  pose = {loc->pose.x_m, loc->pose.y_m, loc->pose.theta_rad};
  return std::nullopt;
}

}  // namespace contourd::daemon::api
