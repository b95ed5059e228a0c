#pragma once
// Private to the replay planner: the tip-centre path of a replay (offset, corner arcs, smoothing,
// the B-spline) and its sampling in time. replay.cpp plans with it; speed_plan.cpp gives the
// speeds along it.

#include <cstddef>
#include <string>
#include <vector>

#include "contourd/tracker/contour.hpp"
#include "replay_dynamics.hpp"

namespace contourd::tracker::replay_detail {

/// Arc-length spacing of the path's nodes.
inline constexpr double kNodeSpacing_m = 0.25e-3;

[[noreturn]] void fail(const std::string& what);
/// A number as the planner's messages print it.
std::string num(double v);

/// A closed polygon resampled at equal arc-length steps; src[i] is the index of the recorded
/// point the node came from (nearest polygon vertex).
struct Loop {
  std::vector<Vec2> p;
  std::vector<std::size_t> src;
  double ds_m = 0.0;
};

struct Samples {
  std::vector<Vec2> p;
  std::vector<Vec2> tangent;  ///< unit direction of travel
  std::vector<double> v_m_s;  ///< speed
  std::vector<std::size_t> src;
  double duration_s = 0.0;
};

/// Smoothing of the contact mode's path (replay_path.cpp says why).
inline constexpr double kSmoothingSigma_m = 0.5e-3;

/// The tip-centre loop at `offset_m` from the recorded contact points, smoothed by a Gaussian
/// of `sigma_m` along the path.
/// @throws std::invalid_argument (fail()) when fewer than 3 distinct path points remain.
Loop offset_loop(const std::vector<ContourPoint>& points, double offset_m,
                 double sigma_m = kSmoothingSigma_m);
/// Curvature at each node of the loop, 1/m.
std::vector<double> loop_curvature(const Loop& loop);
/// Samples the path every period_s with the node speeds v, time stretched by `stretch` >= 1,
/// the arc length along it in time convolved with `shaper` (the path itself is kept; the
/// duration grows by the shaper's). The duration is a whole number of periods: time is stretched
/// uniformly by less than one period over the whole.
Samples sample(const Loop& loop, const std::vector<double>& v, double period_s, double stretch,
               const Shaper& shaper = {});

/// Limits of a path replay's time law (already scaled by the speed scale).
struct PathLimits {
  double v_max_m_s = 0.0;
  double a_tangential_m_s2 = 0.0;  ///< and of the tip's total acceleration
  double a_normal_m_s2 = 0.0;
  double joint_accel_rad_s2 = 0.0;
  std::vector<double> joint_speed_rad_s;  ///< per joint
};

/// Time-optimal node speeds along a closed loop of m nodes ds apart, from rest to rest (m+1
/// entries, the last node 0 again), under `lim`: the tip's speed, centripetal (curvature
/// `kappa`) and whole acceleration (centripetal and tangential), and each joint's speed |q' v|
/// and acceleration |q' a + q'' v^2|, with q', q'' the joints' first and second derivatives
/// along the path at each node. See speed_plan.cpp.
std::vector<double> plan_path_speeds(const std::vector<double>& kappa, double ds,
                                     const std::vector<JointVector>& dq_ds,
                                     const std::vector<JointVector>& d2q_ds2,
                                     const PathLimits& lim);
/// Signed area of a closed polygon: + when it runs counter-clockwise.
double signed_area_m2(const std::vector<Vec2>& p);

}  // namespace contourd::tracker::replay_detail
