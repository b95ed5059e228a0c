// The safety envelope's command limiter and workspace box (safety.hpp). Tracker thread: noexcept,
// no allocation.
#include "contourd/tracker/safety.hpp"

#include <algorithm>
#include <cmath>

namespace contourd::tracker {

const char* safety_limits_issue(const SafetyLimits& s) noexcept {
  if (!(std::isfinite(s.f_safety_n) && s.f_safety_n > 0.0))
    return "f_safety_n must be a positive force in N: give the force above which the arm stops "
           "and backs off in any phase";
  if (!(std::isfinite(s.joint_speed_max_rad_s) && s.joint_speed_max_rad_s > 0.0))
    return "joint_speed_max_rad_s must be a positive speed in rad/s: give one above the arm's "
           "joint velocity limits";
  if (!(std::isfinite(s.joint_step_max_rad) && s.joint_step_max_rad > 0.0))
    return "joint_step_max_rad must be a positive angle in rad: give the largest command change "
           "one cycle may make";
  // The box's edges may be infinite (no box that way), never NaN or inverted.
  if (!(s.x_min_m < s.x_max_m))
    return "x_min_m must be below x_max_m (the workspace box, table frame, m): give the box's "
           "edges in order, or leave them infinite for no box";
  if (!(s.y_min_m < s.y_max_m))
    return "y_min_m must be below y_max_m (the workspace box, table frame, m): give the box's "
           "edges in order, or leave them infinite for no box";
  if (!(s.z_min_m < s.z_max_m))
    return "z_min_m must be below z_max_m (the workspace box, table frame, m): give the box's "
           "edges in order, or leave them infinite for no box";
  if (!(std::isfinite(s.box_margin_m) && s.box_margin_m >= 0.0))
    return "box_margin_m must be a distance of 0 m or more: give how far the measured tip may lie "
           "beyond the commanded one outside the workspace box";
  return nullptr;
}

const char* to_string(BoxEdge e) noexcept {
  switch (e) {
    case BoxEdge::kNone:
      return "";
    case BoxEdge::kXMin:
      return "x_min_m";
    case BoxEdge::kXMax:
      return "x_max_m";
    case BoxEdge::kYMin:
      return "y_min_m";
    case BoxEdge::kYMax:
      return "y_max_m";
    case BoxEdge::kZMin:
      return "z_min_m";
    case BoxEdge::kZMax:
      return "z_max_m";
  }
  return "?";
}

double box_edge_m(const SafetyLimits& s, BoxEdge e) noexcept {
  switch (e) {
    case BoxEdge::kNone:
      break;
    case BoxEdge::kXMin:
      return s.x_min_m;
    case BoxEdge::kXMax:
      return s.x_max_m;
    case BoxEdge::kYMin:
      return s.y_min_m;
    case BoxEdge::kYMax:
      return s.y_max_m;
    case BoxEdge::kZMin:
      return s.z_min_m;
    case BoxEdge::kZMax:
      return s.z_max_m;
  }
  return std::numeric_limits<double>::quiet_NaN();
}

BoxExcess box_excess(const SafetyLimits& s, Vec3 p) noexcept {
  BoxExcess r;
  if (!(std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.z))) {
    r.edge = BoxEdge::kXMax;
    r.beyond_m = r.distance_m = std::numeric_limits<double>::infinity();
    return r;
  }
  const struct {
    double beyond_m;
    BoxEdge edge;
  } edges[] = {{s.x_min_m - p.x, BoxEdge::kXMin}, {p.x - s.x_max_m, BoxEdge::kXMax},
               {s.y_min_m - p.y, BoxEdge::kYMin}, {p.y - s.y_max_m, BoxEdge::kYMax},
               {s.z_min_m - p.z, BoxEdge::kZMin}, {p.z - s.z_max_m, BoxEdge::kZMax}};
  double sum_sq = 0.0;
  for (const auto& e : edges) {
    if (!(e.beyond_m > 0.0)) continue;
    sum_sq += e.beyond_m * e.beyond_m;
    if (e.beyond_m > r.beyond_m) {
      r.beyond_m = e.beyond_m;
      r.edge = e.edge;
    }
  }
  r.distance_m = std::sqrt(sum_sq);
  return r;
}

Vec3 clamp_to_box(const SafetyLimits& s, Vec3 p) noexcept {
  return {std::clamp(p.x, s.x_min_m, s.x_max_m), std::clamp(p.y, s.y_min_m, s.y_max_m),
          std::clamp(p.z, s.z_min_m, s.z_max_m)};
}

bool CommandLimiter::limit(const JointVector& q_cmd_rad, const JointVector& q_meas_rad, double dt_s,
                           const SafetyLimits& s, JointVector& out) noexcept {
  const std::size_t n = std::min(q_cmd_rad.n, kMaxJoints);
  out.n = n;
  if (!have_prev_ || prev_.n != n) {
    prev_ = q_meas_rad;
    prev_.n = n;
    have_prev_ = true;
  }
  const double dt = std::isfinite(dt_s) ? std::max(0.0, dt_s) : 0.0;
  const double bound_rad = std::min(s.joint_step_max_rad, s.joint_speed_max_rad_s * dt);
  bool clamped = false;
  for (std::size_t i = 0; i < n; ++i) {
    const double prev = prev_[i];
    const double meas = i < q_meas_rad.n && std::isfinite(q_meas_rad[i]) ? q_meas_rad[i] : prev;
    const double lo = std::min(prev - bound_rad, meas);
    const double hi = std::max(prev + bound_rad, meas);
    const double want = std::isfinite(q_cmd_rad[i]) ? q_cmd_rad[i] : prev;
    const double q = std::clamp(want, lo, hi);
    if (q != q_cmd_rad[i]) clamped = true;
    out[i] = q;
  }
  prev_ = out;
  return clamped;
}

}  // namespace contourd::tracker
