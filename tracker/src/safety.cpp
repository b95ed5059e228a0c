// The safety envelope's command limiter (safety.hpp). Tracker thread: noexcept, no allocation.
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
  return nullptr;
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
