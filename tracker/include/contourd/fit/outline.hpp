#pragma once
/// @file
/// A part's outline as a closed polyline, and the planar rigid pose that moves it: the geometry
/// the touch fitting, the locate planner, the registration and the comparison share. Pure: no
/// I/O, no threads; not for the tracker thread (it allocates).

#include <cstddef>
#include <vector>

#include "contourd/tracker/types.hpp"

namespace contourd::fit {

using tracker::Vec2;

/// A rigid planar transform: rotation by `theta_rad` about the table origin, then translation.
/// p' = R(theta) p + t. The pose of a placed part is the one that carries the reference
/// outline onto it.
struct Pose2 {
  double x_m = 0.0;
  double y_m = 0.0;
  double theta_rad = 0.0;

  [[nodiscard]] Vec2 apply(Vec2 p) const noexcept { return p.rotated(theta_rad) + Vec2{x_m, y_m}; }
  /// Turns a direction (no translation).
  [[nodiscard]] Vec2 rotate(Vec2 v) const noexcept { return v.rotated(theta_rad); }
  [[nodiscard]] Pose2 inverse() const noexcept;
  /// This pose after `first`: (a * b).apply(p) == a.apply(b.apply(p)).
  [[nodiscard]] Pose2 operator*(const Pose2& first) const noexcept;
};

/// theta wrapped into (-pi, pi].
[[nodiscard]] double wrap_angle_rad(double theta_rad) noexcept;

/// The closed polyline through `points()` (the last joined to the first), in the given order.
/// Normals point out of the enclosed area whichever way the points run.
class Outline {
 public:
  /// @throws std::invalid_argument with fewer than 3 distinct points, a non-finite coordinate,
  /// or no enclosed area (all points on a line). Consecutive duplicate points are dropped.
  explicit Outline(std::vector<Vec2> points_m);

  struct Closest {
    Vec2 point_m;             ///< nearest point on the polyline
    Vec2 normal_out;          ///< unit outward normal there (at a vertex: of the nearer edge)
    double s_m = 0.0;         ///< arc length of point_m from points()[0], in the points' order
    double distance_m = 0.0;  ///< signed: + outside the enclosed area, - inside
    std::size_t segment = 0;  ///< edge index: from points()[segment] to the next point
  };
  /// Nearest point of the polyline to `p`. O(points).
  [[nodiscard]] Closest closest(Vec2 p) const noexcept;
  /// Point and outward normal at arc length `s_m` (wrapped onto [0, perimeter)).
  [[nodiscard]] Vec2 at(double s_m) const noexcept;
  [[nodiscard]] Vec2 normal_out_at(double s_m) const noexcept;
  /// Whether `p` lies inside the enclosed area (even-odd rule).
  [[nodiscard]] bool contains(Vec2 p) const noexcept;

  [[nodiscard]] const std::vector<Vec2>& points() const noexcept { return points_; }
  /// Arc length at each point; cumulative()[i] is the length from point 0 to point i.
  [[nodiscard]] const std::vector<double>& cumulative() const noexcept { return cum_; }
  [[nodiscard]] double perimeter_m() const noexcept { return perimeter_m_; }
  /// Signed area: + when the points run counter-clockwise.
  [[nodiscard]] double signed_area_m2() const noexcept { return area_m2_; }
  [[nodiscard]] bool counter_clockwise() const noexcept { return area_m2_ > 0.0; }
  [[nodiscard]] Vec2 centroid_m() const noexcept { return centroid_m_; }
  /// Outward unit normal of edge i.
  [[nodiscard]] Vec2 edge_normal_out(std::size_t i) const noexcept;
  /// Turning angle at vertex i, + where the outline is convex, - at a concave (re-entrant)
  /// vertex, in (-pi, pi).
  [[nodiscard]] double turn_rad(std::size_t i) const noexcept;

  [[nodiscard]] Outline transformed(const Pose2& pose) const;

 private:
  std::vector<Vec2> points_;
  std::vector<double> cum_;
  double perimeter_m_ = 0.0;
  double area_m2_ = 0.0;
  Vec2 centroid_m_;
};

}  // namespace contourd::fit
