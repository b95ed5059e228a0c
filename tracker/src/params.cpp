// Tracker parameter validation: every rule names the parameter, the values and the fix.
#include "contourd/tracker/params.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <stdexcept>

namespace contourd::tracker {
namespace {

template <typename... Args>
std::string format(const char* fmt, Args... args) {
  char buf[384];
  std::snprintf(buf, sizeof buf, fmt, args...);
  return buf;
}

class Checker {
 public:
  explicit Checker(std::vector<ParamIssue>& out) : out_(out) {}

  void add(const char* parameter, std::string message) {
    out_.push_back({parameter, std::move(message)});
  }

  /// Finite and > 0.
  bool positive(const char* name, double v) {
    if (!std::isfinite(v)) {
      add(name, std::string(name) + " is not a finite number: give a positive value");
      return false;
    }
    if (v <= 0.0) {
      add(name, std::string(name) + format(" = %g must be positive: give a value > 0", v));
      return false;
    }
    return true;
  }

  /// Finite and >= 0.
  bool non_negative(const char* name, double v) {
    if (!std::isfinite(v)) {
      add(name, std::string(name) + " is not a finite number: give a value >= 0");
      return false;
    }
    if (v < 0.0) {
      add(name, std::string(name) + format(" = %g must not be negative: give a value >= 0", v));
      return false;
    }
    return true;
  }

  bool at_least(const char* name, int v, int min) {
    if (v < min) {
      add(name, std::string(name) + format(" = %d is too small: use at least %d", v, min));
      return false;
    }
    return true;
  }

 private:
  std::vector<ParamIssue>& out_;
};

/// Smallest eigenvalue of the symmetric part of a 2x2 matrix.
double min_eigenvalue(const Mat2& c) noexcept {
  const double b = 0.5 * (c.xy + c.yx);
  const double m = 0.5 * (c.xx + c.yy);
  const double d = 0.5 * (c.xx - c.yy);
  return m - std::sqrt(d * d + b * b);
}

}  // namespace

double effective_stiffness_n_per_m(const TrackerParams& p, const Kinematics& arm) {
  if (p.contact_stiffness_n_per_m > 0.0) return p.contact_stiffness_n_per_m;
  // The stiffest direction over a grid of the work area at tracing height: the largest force a
  // minimum move can produce (eq. 7). A rigid part is assumed (its stiffness in series would only
  // make the contact softer, so this is the conservative side).
  double k_max = 0.0;
  JointVector seed = arm.spec().home_rad;
  if (seed.n != arm.joint_count()) {
    seed = JointVector{};
    seed.n = arm.joint_count();
  }
  const double h = std::isfinite(p.tracing_height_m) ? p.tracing_height_m : 0.010;
  for (double x : {0.0, -0.1, 0.1}) {
    for (double y : {0.0, -0.1, 0.1}) {
      JointVector q;
      if (!arm.inverse(Vec3{x, y, h}, seed, q)) continue;
      if (x == 0.0 && y == 0.0) seed = q;  // later points start from the centre's solution
      const double lambda = min_eigenvalue(arm.compliance_xy(q));
      if (lambda > 0.0) k_max = std::max(k_max, 1.0 / lambda);
    }
  }
  if (k_max <= 0.0) {
    // Nothing reachable on the grid: at least the probe is in series.
    k_max = arm.spec().probe_stiffness_n_per_m > 0.0 ? arm.spec().probe_stiffness_n_per_m : 1e5;
  }
  return k_max;
}

std::vector<ParamIssue> validate(const TrackerParams& p, const Kinematics& arm) {
  std::vector<ParamIssue> issues;
  Checker c(issues);

  // Finite, positive values.
  const bool forces_ok =
      c.positive("f_contact_min_n", p.f_contact_min_n) & c.positive("f_touch_n", p.f_touch_n) &
      c.positive("f_band_max_n", p.f_band_max_n) & c.positive("f_jam_n", p.f_jam_n);
  bool band_min_ok = true;
  if (!std::isfinite(p.f_band_min_n)) {
    c.add("f_band_min_n",
          "f_band_min_n is not a finite number: give a value, or < 0 for the "
          "default (f_touch_n + f_contact_min_n) / 2");
    band_min_ok = false;
  }
  c.positive("f_sensor_range_n", p.f_sensor_range_n);
  c.positive("noise_k_sigma", p.noise_k_sigma);
  const bool heights_ok = c.positive("tracing_height_m", p.tracing_height_m) &
                          c.positive("safe_height_m", p.safe_height_m);
  c.non_negative("bias_settle_s", p.bias_settle_s);
  c.positive("transit_speed_m_s", p.transit_speed_m_s);
  c.positive("transit_accel_m_s2", p.transit_accel_m_s2);
  c.positive("approach_step_m", p.approach_step_m);
  c.positive("approach_speed_m_s", p.approach_speed_m_s);
  c.positive("approach_max_distance_m", p.approach_max_distance_m);
  const bool step_ok = c.positive("step_m", p.step_m);
  const bool dx_ok = c.positive("dx_min_m", p.dx_min_m);
  if (!std::isfinite(p.contact_stiffness_n_per_m)) {
    c.add("contact_stiffness_n_per_m",
          "contact_stiffness_n_per_m is not a finite number: give N/m, or <= 0 to derive it from "
          "the arm");
  }
  c.positive("tangential_speed_m_s", p.tangential_speed_m_s);
  c.positive("force_gain_m_per_s_n", p.force_gain_m_per_s_n);
  c.non_negative("force_integral_gain_m_per_s2_n", p.force_integral_gain_m_per_s2_n);
  c.non_negative("settle_time_s", p.settle_time_s);
  c.non_negative("lost_contact_delay_s", p.lost_contact_delay_s);
  c.non_negative("force_lookahead_s", p.force_lookahead_s);
  c.positive("move_timeout_s", p.move_timeout_s);
  c.positive("step_speed_m_s", p.step_speed_m_s);
  c.positive("step_accel_m_s2", p.step_accel_m_s2);
  c.positive("move_tolerance_rad", p.move_tolerance_rad);
  c.at_least("force_read_samples", p.force_read_samples, 1);
  c.positive("tangential_accel_m_s2", p.tangential_accel_m_s2);
  c.positive("normal_speed_max_m_s", p.normal_speed_max_m_s);
  c.positive("corner_turn_rate_rad_s", p.corner_turn_rate_rad_s);
  c.non_negative("start_settle_s", p.start_settle_s);
  c.positive("record_curvature_max_per_m", p.record_curvature_max_per_m);
  if (c.positive("min_speed_scale", p.min_speed_scale) && p.min_speed_scale > 1.0) {
    c.add("min_speed_scale",
          format("min_speed_scale = %g is above 1: use a share in (0, 1]", p.min_speed_scale));
  }
  c.positive("friction_window_m", p.friction_window_m);
  if (c.positive("friction_filter", p.friction_filter) && p.friction_filter > 1.0) {
    c.add("friction_filter",
          format("friction_filter = %g is above 1: use a weight in (0, 1]", p.friction_filter));
  }
  c.non_negative("friction_mu_max", p.friction_mu_max);
  c.positive("retreat_backoff_m", p.retreat_backoff_m);
  const bool stop_ok = c.positive("stop_radius_m", p.stop_radius_m) &
                       c.positive("stop_arm_distance_m", p.stop_arm_distance_m);
  if (c.positive("following_error_max_rad", p.following_error_max_rad) &&
      std::isfinite(p.move_tolerance_rad) && p.following_error_max_rad <= p.move_tolerance_rad) {
    c.add("following_error_max_rad",
          format("following_error_max_rad = %g rad must exceed move_tolerance_rad = %g rad, or an "
                 "arm still settling reads as stalled: raise following_error_max_rad",
                 p.following_error_max_rad, p.move_tolerance_rad));
  }
  c.positive("part_moved_advance_m", p.part_moved_advance_m);
  c.positive("max_path_length_m", p.max_path_length_m);
  c.positive("max_duration_s", p.max_duration_s);
  c.positive("sensor_stale_s", p.sensor_stale_s);
  if (!(std::isfinite(p.sensor_frozen_s) && p.sensor_frozen_s > 0.0 && p.sensor_frozen_s <= 1.0)) {
    c.add("sensor_frozen_s",
          format("sensor_frozen_s = %g s is outside (0, 1] s: readings unchanged this long while "
                 "the probe moves in contact are a frozen sensor, and the trace walks blind "
                 "meanwhile; 0.3 s is the default",
                 p.sensor_frozen_s));
  }
  c.positive("sensor_frozen_travel_m", p.sensor_frozen_travel_m);
  if (!(std::isfinite(p.motion_dt_max_s) && p.motion_dt_max_s >= 0.0001 &&
        p.motion_dt_max_s <= 0.1)) {
    c.add("motion_dt_max_s",
          format("motion_dt_max_s = %g s is outside 0.0001..0.1 s: it bounds how far one late "
                 "tick moves the set-point and must be at least the tracker's period; 0.004 s "
                 "is the default",
                 p.motion_dt_max_s));
  }
  if (!(std::isfinite(p.impact_hold_s) && p.impact_hold_s > 0.0 && p.impact_hold_s <= 0.5)) {
    c.add("impact_hold_s",
          format("impact_hold_s = %g s is outside (0, 0.5] s: a force above f_jam may outlast "
                 "a reflex only briefly; 0.05 s is the default",
                 p.impact_hold_s));
  }
  if (!(std::isfinite(p.impact_backoff_min_m) && std::isfinite(p.impact_backoff_max_m) &&
        p.impact_backoff_min_m >= 0.0 && p.impact_backoff_min_m <= p.impact_backoff_max_m &&
        p.impact_backoff_max_m <= 0.01)) {
    c.add("impact_backoff_max_m",
          format("impact_backoff_min_m = %g m and impact_backoff_max_m = %g m must satisfy "
                 "0 <= min <= max <= 0.01 m; 0.0002 and 0.002 m are the defaults",
                 p.impact_backoff_min_m, p.impact_backoff_max_m));
  }
  if (p.impact_reflex_max < 0 || p.impact_reflex_max > 1000) {
    c.add("impact_reflex_max",
          format("impact_reflex_max = %d is outside 0..1000 (0: no reflex); 20 is the default",
                 p.impact_reflex_max));
  }
  if (!(std::isfinite(p.bias_track_tau_s) &&
        (p.bias_track_tau_s == 0.0 ||
         (p.bias_track_tau_s >= 0.05 && p.bias_track_tau_s <= 60.0)))) {
    c.add(
        "bias_track_tau_s",
        format("bias_track_tau_s = %g s is neither 0 (off) nor within 0.05..60 s: shorter follows "
               "the noise, longer than a minute cannot follow a drifting sensor",
               p.bias_track_tau_s));
  }
  if (!(std::isfinite(p.liftoff_bias_s) && p.liftoff_bias_s >= 0.02 && p.liftoff_bias_s <= 10.0)) {
    c.add("liftoff_bias_s",
          format("liftoff_bias_s = %g s is outside 0.02..10 s: the lift-off bias needs a few "
                 "samples and must not hold the arm for long; 0.2 s is the default",
                 p.liftoff_bias_s));
  }
  c.at_least("max_points", p.max_points, 3);
  c.at_least("max_bisections", p.max_bisections, 1);
  c.at_least("max_acquire_moves", p.max_acquire_moves, 1);
  if (p.bias_samples < 10) {
    c.add("bias_samples", format("bias_samples = %d is too few for a bias and noise estimate: "
                                 "use at least 10 (200 recommended)",
                                 p.bias_samples));
  }

  // Force relations (eq. 1, 2 and 7).
  if (forces_ok && band_min_ok) {
    const double band_min = p.band_min_n();
    if (p.f_band_max_n >= p.f_jam_n) {
      c.add("f_band_max_n", format("f_band_max_n = %g N must be below f_jam_n = %g N: lower "
                                   "f_band_max_n or raise f_jam_n",
                                   p.f_band_max_n, p.f_jam_n));
    }
    if (band_min <= p.f_contact_min_n) {
      c.add("f_band_min_n", format("band lower edge %g N must be above f_contact_min_n = %g N: "
                                   "raise f_band_min_n (or f_touch_n) or lower f_contact_min_n",
                                   band_min, p.f_contact_min_n));
    }
    if (band_min >= p.f_band_max_n) {
      c.add("f_band_max_n", format("band is empty: lower edge %g N >= f_band_max_n = %g N: raise "
                                   "f_band_max_n or lower f_band_min_n",
                                   band_min, p.f_band_max_n));
    }
    if (p.f_touch_n <= band_min || p.f_touch_n >= p.f_band_max_n) {
      c.add("f_touch_n", format("f_touch_n = %g N must lie inside the band (%g N, %g N): move "
                                "f_touch_n or the band edges",
                                p.f_touch_n, band_min, p.f_band_max_n));
    }
    if (std::isfinite(p.f_sensor_range_n) && p.f_sensor_range_n <= p.f_jam_n) {
      c.add("f_sensor_range_n", format("f_sensor_range_n = %g N must exceed f_jam_n = %g N, or a "
                                       "jam reads as a sensor fault: raise f_sensor_range_n",
                                       p.f_sensor_range_n, p.f_jam_n));
    }
    if (dx_ok && std::isfinite(p.contact_stiffness_n_per_m)) {
      const double k = effective_stiffness_n_per_m(p, arm);
      const double f_min = k * p.dx_min_m;  // eq. 7
      const double width = p.f_band_max_n - band_min;
      if (width < f_min) {
        c.add("f_band_max_n",
              format("band too narrow for the smallest move (eq. 7): widen the band "
                     "(f_band_max_n - f_band_min_n = %.3g N) or reduce dx_min_m (K*dx_min = %.3g N "
                     "with K = %.4g N/m)",
                     width, f_min, k));
      }
    }
  }

  // Geometry.
  if (heights_ok && p.safe_height_m <= p.tracing_height_m) {
    c.add("safe_height_m", format("safe_height_m = %g m must be above tracing_height_m = %g m: "
                                  "raise safe_height_m",
                                  p.safe_height_m, p.tracing_height_m));
  }
  if (step_ok && dx_ok && p.step_m < p.dx_min_m) {
    c.add("step_m", format("step_m = %g m is below the smallest move dx_min_m = %g m: raise step_m",
                           p.step_m, p.dx_min_m));
  }
  if (stop_ok && step_ok && p.stop_radius_m < p.step_m) {
    c.add("stop_radius_m", format("stop_radius_m = %g m is smaller than the step step_m = %g m, so "
                                  "a step can jump over the stop circle: raise stop_radius_m or "
                                  "reduce step_m",
                                  p.stop_radius_m, p.step_m));
  }
  if (stop_ok && p.stop_arm_distance_m <= p.stop_radius_m) {
    c.add("stop_arm_distance_m",
          format("stop_arm_distance_m = %g m must exceed stop_radius_m = %g m, or the circle arms "
                 "before the probe has left it: raise stop_arm_distance_m",
                 p.stop_arm_distance_m, p.stop_radius_m));
  }
  return issues;
}

std::vector<ParamIssue> validate_noise(const TrackerParams& p, double noise_sigma_n) {
  std::vector<ParamIssue> issues;
  if (!std::isfinite(noise_sigma_n) || noise_sigma_n < 0.0) {
    issues.push_back({"f_contact_min_n", format("force noise could not be measured (sigma = %g N): "
                                                "check the force sensor",
                                                noise_sigma_n)});
    return issues;
  }
  const double threshold = p.noise_k_sigma * noise_sigma_n;
  if (p.f_contact_min_n <= threshold) {
    issues.push_back(
        {"f_contact_min_n",
         format("f_contact_min_n = %.3g N is not above the noise (%.3g sigma = %.3g N, sigma = "
                "%.3g N measured): raise f_contact_min_n above %.3g N, or reduce the noise",
                p.f_contact_min_n, p.noise_k_sigma, threshold, noise_sigma_n, threshold)});
  }
  return issues;
}

void validate_or_throw(const TrackerParams& p, const Kinematics& arm) {
  const auto issues = validate(p, arm);
  if (issues.empty()) return;
  std::string what = "invalid tracker parameters:";
  for (const auto& i : issues) what += "\n  " + i.parameter + ": " + i.message;
  throw std::invalid_argument(what);
}

}  // namespace contourd::tracker
