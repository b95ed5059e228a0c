#pragma once
/// @file
/// The cell's own safety envelope as the tracker thread applies it, whatever the procedure: a
/// force above which the arm stops and backs off in every phase, and a limiter of each joint's
/// command step per cycle. They are not trace parameters: a request cannot change them (the
/// daemon reads them from its [safety] configuration).

#include <cstddef>

#include "contourd/tracker/types.hpp"

namespace contourd::tracker {

/// The limits every cycle checks. Defaults: above anything today's procedures command on the
/// default arm (jam 10 N, a [safety] f_jam_max_n of 20 N; joint speeds up to its URDF limits of
/// 1.5-2.0 rad/s), so they only act on what no procedure should do.
struct SafetyLimits {
  /// |F| (bias-corrected, or raw while no bias is known) above this on any fresh sample, in any
  /// phase: stop and back off along the force on the probe, then fault kSafetyForce.
  double f_safety_n = 25.0;
  /// Largest change of one joint's command over one cycle, rad/s times the cycle's time.
  double joint_speed_max_rad_s = 3.0;
  /// Largest change of one joint's command in one cycle whatever its length (a late cycle), rad.
  double joint_step_max_rad = 0.010;
};

/// Why `s` is unusable (a sentence naming the field and the fix; static storage), or nullptr.
[[nodiscard]] const char* safety_limits_issue(const SafetyLimits& s) noexcept;

/// Bounds each joint's command step per cycle to min(joint_step_max_rad,
/// joint_speed_max_rad_s * dt) from the previous command sent. A command toward the measured
/// position is always let through up to it (holding where the arm is never drives it harder).
/// RT-safe: noexcept, no allocation.
class CommandLimiter {
 public:
  /// Forgets the previous command: the next one is bounded from the measured position.
  void reset() noexcept { have_prev_ = false; }
  /// Writes the bounded command to `out` (may alias neither input) and remembers it; returns
  /// true when any joint was clamped.
  bool limit(const JointVector& q_cmd_rad, const JointVector& q_meas_rad, double dt_s,
             const SafetyLimits& s, JointVector& out) noexcept;
  /// The last command sent, valid once limit() ran since reset().
  [[nodiscard]] const JointVector& previous() const noexcept { return prev_; }

 private:
  JointVector prev_;
  bool have_prev_ = false;
};

}  // namespace contourd::tracker
