#pragma once
/// @file
/// Replay of a stored contour: a joint-space trajectory with a velocity- and
/// acceleration-limited time law along the tip path.

#include <vector>

#include "contourd/tracker/contour.hpp"
#include "contourd/tracker/kinematics.hpp"

namespace contourd::tracker {

struct ReplayOptions {
  double speed_scale = 1.0;      ///< multiplies the speed limit (0 < s <= 1)
  double normal_offset_m = 0.0;  ///< tool radius: offset of the path away from the part
  /// Gap kept between the probe tip and the recorded outline on top of the offsets. A rigid part
  /// turns any outline error into force (about 0.1 N per micrometre of overlap on the
  /// simulated part), so a replay that must not push keeps this margin.
  double clearance_m = 0.0005;
  double max_speed_m_s = 0.25;  ///< tip speed limit along the path
  /// Tangential and centripetal acceleration limit. The arm is compliant: accelerating it bends
  /// its joint springs, and on the simulated default arm 1-2 m/s^2 moved the tip by ~1 mm, into
  /// the part at corners; 0.5 m/s^2 kept every replay of the sample parts clear.
  double max_accel_m_s2 = 0.5;
  double tracing_height_m = 0.010;  ///< tip-centre height of the path
  double tip_radius_m = 0.002;      ///< probe tip radius (the path keeps the tip just touching)
  double f_abort_n = 10.0;          ///< replay stops with a fault above this force
};

/// A sampled trajectory, one set-point per tracker period.
struct ReplayPlan {
  double period_s = 0.001;
  std::vector<JointVector> q_rad;  ///< set-points, first = approach-free start on the path
  std::vector<Vec2> p_tip_m;       ///< tip centre of each set-point (for monitoring)
  double duration_s = 0.0;
  double path_length_m = 0.0;
  double f_abort_n = 10.0;
};

/// Makes a plan from recorded points (compensated positions and inward normals).
/// @throws std::invalid_argument if there are fewer than 3 points, an option is out of range,
/// or a path point is unreachable (naming the point's seq).
ReplayPlan plan_replay(const std::vector<ContourPoint>& points, const Kinematics& arm,
                       const ReplayOptions& options, double period_s);

}  // namespace contourd::tracker
