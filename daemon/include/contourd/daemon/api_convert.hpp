#pragma once
/// @file
/// Conversions between the daemon's internal types (SI) and contour.v1 messages (mm at the edge),
/// both ways: outbound status, contours and events; inbound requests, validated.

#include <optional>
#include <string>
#include <string_view>

#include "contour/v1/api.pb.h"
#include "contourd/daemon/config.hpp"
#include "contourd/daemon/device_health.hpp"
#include "contourd/daemon/store.hpp"
#include "contourd/daemon/tracker_thread.hpp"
#include "contourd/tracker/kinematics.hpp"

namespace contourd::daemon {

contour::v1::Phase to_proto(tracker::Phase p) noexcept;
contour::v1::Fault fault_to_proto(int fault) noexcept;
contour::v1::TraceMode to_proto(tracker::Mode m) noexcept;
contour::v1::Direction to_proto(tracker::Direction d) noexcept;
contour::v1::Activity to_proto(Activity a) noexcept;
/// Name of a stored fault code ("jam", "shutdown", "crash").
const char* fault_name(int fault) noexcept;

/// Fills the tracker-thread part of a Status (daemon fields are the caller's).
void fill_status(const StatusSnapshot& s, double period_s, double sim_speed,
                 contour::v1::Status& out);
void fill_info(const ContourMeta& m, contour::v1::ContourInfo& out);
void fill_point(const tracker::ContourPoint& p, contour::v1::ContourPoint& out);
/// A tracker event; `message` is the event's text with what the devices say appended.
void fill_event(const TrackerEvent& e, const std::string& message, contour::v1::Event& out);
/// The fault a status shows for a device fault.
contour::v1::Fault to_proto(DeviceFault f) noexcept;

/// A request refused: what the Error response says.
struct RequestError {
  contour::v1::Error::Code code = contour::v1::Error::INVALID_ARGUMENT;
  std::string field;  ///< "start_trace.params.step_m"; empty: the request as a whole
  std::string message;
};

void set_error(contour::v1::Response& r, contour::v1::Error::Code code, std::string field,
               std::string message);
void set_error(contour::v1::Response& r, RequestError e);

/// A StartTrace converted: the trace's parameters and request, SI.
struct TraceStart {
  tracker::TrackerParams params;
  tracker::TraceRequest request;
  double start_x_mm = 0.0, start_y_mm = 0.0;  ///< for the log
};

/// Converts and validates a StartTrace over the defaults: mode, direction, parameter overrides
/// (checked by tracker::validate), the start point (mm -> m, reachable at the tracing height)
/// and the heading (deg -> rad; default towards the table centre). Parameters and the start
/// point beyond `safety` are refused naming the [safety] limit and the value.
/// @return the first problem found, or nullopt with `out` filled.
std::optional<RequestError> to_trace_start(const contour::v1::StartTrace& m,
                                           const TraceDefaults& defaults,
                                           const tracker::Kinematics& kin, TraceStart& out,
                                           const SafetyConfig& safety = {});

/// A StartReplay's own numbers converted (the contour is looked up by the caller).
struct ReplayStart {
  double speed_scale = 1.0;
  double normal_offset_m = 0.0;
  tracker::ReplayMode mode = tracker::ReplayMode::kPath;
  std::int64_t location_id = 0;  ///< 0: the part where it was traced
  double process_force_n = 0.0;  ///< contact mode; 0: the reference trace's f_touch
};

/// Validates speed_scale (0 means 1; (0, 1]), normal_offset_mm (0..50, mm -> m), the mode
/// (unspecified: path; joints refused with a location) and process_force_n (0: the tracing
/// force; else finite, > 0, contact mode only, at most [safety] f_contact_max_n).
std::optional<RequestError> to_replay_start(const contour::v1::StartReplay& m, ReplayStart& out,
                                            const SafetyConfig& safety = {});

/// A SimMovePart converted: a shift (table frame) and a turn about the part's own origin, SI.
struct SimMove {
  double dx_m = 0.0, dy_m = 0.0, dtheta_rad = 0.0;
};
/// Validates a SimMovePart (each value finite, |dx_mm|, |dy_mm| <= 1000, |dtheta_deg| <= 360)
/// and converts it (mm -> m, deg -> rad).
std::optional<RequestError> to_sim_move(const contour::v1::SimMovePart& m, SimMove& out);

/// The longest client-given name taken, in bytes (a contour's name, a calibration's artefact, a
/// simulated part's source and name, a TakeControl reason).
inline constexpr std::size_t kMaxNameBytes = 256;

/// The longest AcquireControl.client_name taken, in bytes (every client's status shows it).
inline constexpr std::size_t kMaxClientNameBytes = 64;

/// Why `text`, the client-given name in `field` (e.g. "start_trace.name"), is refused: a control
/// character (it would reach the store, exports and logs as it is), or more than `max_bytes`
/// bytes. Nothing when it is printable and short enough.
std::optional<RequestError> check_name(std::string_view text, std::string_view field,
                                       std::size_t max_bytes = kMaxNameBytes);

/// Validates a Subscribe's rate against the configured maximum.
std::optional<RequestError> check_subscribe(const contour::v1::Subscribe& m, double max_rate_hz);

}  // namespace contourd::daemon
