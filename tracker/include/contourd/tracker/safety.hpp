#pragma once
/// @file
/// The cell's own safety envelope as the tracker thread applies it, whatever the procedure: a
/// force above which the arm stops and backs off in every phase, a limiter of each joint's
/// command step per cycle, and the workspace box no command's tip may leave. They are not trace
/// parameters: a request cannot change them (the daemon reads them from its [safety]
/// configuration).

#include <cstddef>
#include <cstdint>
#include <limits>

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
  /// The workspace box, in the table frame of the arm model's FK (tip centre, m): no command
  /// whose tip lies outside it is sent, in any phase. Infinite edges (the default): no box.
  double x_min_m = -std::numeric_limits<double>::infinity();
  double x_max_m = std::numeric_limits<double>::infinity();
  double y_min_m = -std::numeric_limits<double>::infinity();
  double y_max_m = std::numeric_limits<double>::infinity();
  double z_min_m = -std::numeric_limits<double>::infinity();
  double z_max_m = std::numeric_limits<double>::infinity();
  /// The measured tip farther outside the box than the command sent by more than this (pushed
  /// out, or not following): the procedure stops.
  double box_margin_m = 0.005;
};

/// Why `s` is unusable (a sentence naming the field and the fix; static storage), or nullptr.
[[nodiscard]] const char* safety_limits_issue(const SafetyLimits& s) noexcept;

/// An edge of the workspace box; the [safety] key's name by to_string().
enum class BoxEdge : std::uint8_t { kNone, kXMin, kXMax, kYMin, kYMax, kZMin, kZMax };

/// "x_min_m" .. "z_max_m" ("" for kNone). Static storage.
[[nodiscard]] const char* to_string(BoxEdge e) noexcept;
/// The edge's value in `s`, m (NaN for kNone).
[[nodiscard]] double box_edge_m(const SafetyLimits& s, BoxEdge e) noexcept;

/// Where a point lies against the box.
struct BoxExcess {
  BoxEdge edge = BoxEdge::kNone;  ///< the edge it is farthest beyond (kNone: inside)
  double beyond_m = 0.0;          ///< how far beyond that edge
  double distance_m = 0.0;        ///< distance to the box (0 inside or on it)
};

/// `p` (table frame, m) against the box of `s`. A non-finite point is beyond every edge
/// (infinitely far). RT-safe.
[[nodiscard]] BoxExcess box_excess(const SafetyLimits& s, Vec3 p) noexcept;
/// The point of the box nearest `p` (each coordinate clamped to its edges).
[[nodiscard]] Vec3 clamp_to_box(const SafetyLimits& s, Vec3 p) noexcept;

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
  [[nodiscard]] bool has_previous() const noexcept { return have_prev_; }
  /// Takes `q` as the command sent instead of the one limit() produced (a command refused after
  /// it, e.g. outside the workspace box: the next is bounded from `q`).
  void replace_previous(const JointVector& q) noexcept {
    prev_ = q;
    have_prev_ = true;
  }

 private:
  JointVector prev_;
  bool have_prev_ = false;
};

}  // namespace contourd::tracker
