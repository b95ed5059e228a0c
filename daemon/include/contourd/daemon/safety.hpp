#pragma once
/// @file
/// [safety]: the envelope the cell owns. No request can lift it: trace parameters, replay,
/// locate and calibrate options beyond it are refused (INVALID_ARGUMENT naming the limit and
/// the value), and the tracker thread applies its part (the safety force, the command limiter)
/// in every phase. GetConfig reports it (Config.safety_limits).

#include <map>
#include <optional>
#include <string>
#include <string_view>

#include "contourd/tracker/params.hpp"
#include "contourd/tracker/safety.hpp"

namespace contourd::daemon {

/// [safety]. Defaults: today's trace defaults with room (jam 10 N, touch 3 N, band 4.5 N; the
/// fastest motion the procedures command is a replay's 0.25 m/s at 0.5 m/s^2; stale 50 ms;
/// frozen 0.3 s) and the table the default arm reaches (|x|, |y| <= 150 mm) with a margin.
struct SafetyConfig {
  double f_jam_max_n = 20.0;          ///< highest f_jam_n a request may set
  double f_contact_max_n = 8.0;       ///< highest contact force: f_touch_n, f_band_max_n, process
                                      ///< and loading forces
  double speed_max_m_s = 0.25;        ///< highest tip speed of any motion parameter
  double accel_max_m_s2 = 1.0;        ///< highest tip acceleration of any motion parameter
  double sensor_stale_max_s = 0.20;   ///< highest sensor_stale_s
  double sensor_frozen_max_s = 0.50;  ///< highest sensor_frozen_s
  /// The tracker thread's own: f_safety_n, joint_speed_max_rad_s, joint_step_max_rad, and the
  /// workspace box (table frame, tip centre): start points and heights are checked against it
  /// here, every command's tip on the tracker thread. z: tracing height at least, safe height
  /// at most.
  tracker::SafetyLimits tracker{.x_min_m = -0.25,
                                .x_max_m = 0.25,
                                .y_min_m = -0.25,
                                .y_max_m = 0.25,
                                .z_min_m = 0.002,
                                .z_max_m = 0.150};
};

/// Every limit by its [safety] key (the names carry the units).
std::map<std::string, double> safety_to_map(const SafetyConfig& s);

/// Sets one [safety] key. Returns "" or what is wrong (unknown key, not positive, not finite).
std::string set_safety_key(SafetyConfig& s, std::string_view name, double value);

/// The envelope's own consistency (f_safety_n above f_jam_max_n, the box with min < max on each
/// axis, the tracker's limits usable). "" when fine.
std::string safety_config_issue(const SafetyConfig& s);

/// A value beyond the envelope: the field of the request (or config key) and the message.
struct EnvelopeIssue {
  std::string parameter;  ///< the TrackerParams name, e.g. "f_jam_n"
  std::string message;    ///< "f_jam_n = 1e+06 N is beyond [safety] f_jam_max_n = 20 N: ..."
};

/// The trace parameters against the envelope (forces, speeds, accelerations, stale time,
/// heights); the first beyond it, or nullopt.
std::optional<EnvelopeIssue> check_envelope(const tracker::TrackerParams& p, const SafetyConfig& s);

/// "" when `value` (of `what`, in `unit`) is at most the [safety] limit `limit_name` = `limit`,
/// else the message naming both and the fix.
std::string beyond_limit(std::string_view what, double value, std::string_view unit,
                         std::string_view limit_name, double limit);

/// "" when the table point (x, y) m lies in the workspace box, else the message (in mm).
std::string outside_box(std::string_view what, double x_m, double y_m, const SafetyConfig& s);

}  // namespace contourd::daemon
