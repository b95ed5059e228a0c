#pragma once
// Private to the replay planner: the tip-centre path of a replay (offset, corner arcs, smoothing,
// the B-spline) and its sampling in time. replay.cpp plans with it; speed_plan.cpp gives the
// speeds along it.

#include <cstddef>
#include <string>
#include <vector>

#include "contourd/tracker/contour.hpp"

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

/// The tip-centre loop at `offset_m` from the recorded contact points, smoothed.
/// @throws std::invalid_argument (fail()) when fewer than 3 distinct path points remain.
Loop offset_loop(const std::vector<ContourPoint>& points, double offset_m);
/// Curvature at each node of the loop, 1/m.
std::vector<double> loop_curvature(const Loop& loop);
/// Samples the path every period_s with the node speeds v, time stretched by `stretch` >= 1.
Samples sample(const Loop& loop, const std::vector<double>& v, double period_s, double stretch);
/// Signed area of a closed polygon: + when it runs counter-clockwise.
double signed_area_m2(const std::vector<Vec2>& p);

}  // namespace contourd::tracker::replay_detail
