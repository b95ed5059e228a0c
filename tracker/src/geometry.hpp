#pragma once
// Small plane-geometry helpers shared by the tracker's parts.
#include <cmath>

#include "contourd/tracker/params.hpp"
#include "contourd/tracker/tracker.hpp"
#include "contourd/tracker/types.hpp"

namespace contourd::tracker::detail {

/// Signed angle from a to b (both unit), rad.
inline double angle_between_rad(Vec2 a, Vec2 b) noexcept {
  return std::atan2(a.cross(b), a.dot(b));
}

inline bool finite(Vec2 v) noexcept { return std::isfinite(v.x) && std::isfinite(v.y); }

/// +1 tracing clockwise (the part on the right), -1 counter-clockwise.
inline double direction_sign(Direction d) noexcept { return d == Direction::kCw ? 1.0 : -1.0; }

/// Inward normal from a walking direction `t` (unit).
inline Vec2 normal_from_tangent(Vec2 t, Direction d) noexcept {
  return d == Direction::kCw ? t.perp_cw() : t.perp_ccw();
}

/// The inward normal: the table-force direction `u` (unit) with the friction tilt `mu` removed
/// when friction is estimated.
inline Vec2 inward_normal(Vec2 u, double mu, const TrackerParams& p) noexcept {
  if (!p.estimate_friction) return u;
  return remove_friction_tilt(u, mu, p.direction);
}

}  // namespace contourd::tracker::detail
