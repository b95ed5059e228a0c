#pragma once
/// @file
/// Conversions between the daemon's internal types (SI) and contour.v1 messages (mm at the edge).

#include <string>

#include "contour/v1/api.pb.h"
#include "contourd/daemon/store.hpp"
#include "contourd/daemon/tracker_thread.hpp"

namespace contourd::daemon {

contour::v1::Phase to_proto(tracker::Phase p) noexcept;
contour::v1::Fault fault_to_proto(int fault) noexcept;
contour::v1::TraceMode to_proto(tracker::Mode m) noexcept;
contour::v1::Direction to_proto(tracker::Direction d) noexcept;
contour::v1::Activity to_proto(Activity a) noexcept;
/// Name of a stored fault code ("jam", "shutdown", "crash").
const char* fault_name(int fault) noexcept;

/// Fills the tracker-thread part of a Status (daemon fields are the caller's).
void fill_status(const StatusSnapshot& s, double period_s, double sim_speed, contour::v1::Status& out);
void fill_info(const ContourMeta& m, contour::v1::ContourInfo& out);
void fill_point(const tracker::ContourPoint& p, contour::v1::ContourPoint& out);

}  // namespace contourd::daemon
