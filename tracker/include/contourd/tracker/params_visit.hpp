#pragma once
/// @file
/// TrackerParams field by field: one list, next to the struct, that every by-name use of the
/// parameters (the daemon's config file, the API's overrides, the stored parameter sets) walks,
/// so none of them can miss a field or spell one differently.

#include <concepts>
#include <type_traits>

#include "contourd/tracker/params.hpp"

namespace contourd::tracker {

/// Calls `visit(name, field)` for every numeric field of `p` (every field but `mode` and
/// `direction`), in declaration order. `name` is the field's own name, which carries its unit
/// (`step_m`, `f_touch_n`); `field` is a `double&`, `int&` or `bool&`, const when `p` is.
/// A test checks that the list covers every field of TrackerParams.
/// RT-safe: yes, when `visit` is.
template <typename Params, typename Visitor>
requires std::same_as<std::remove_const_t<Params>, TrackerParams>
constexpr void visit_params(Params& p, Visitor&& visit) {
  // forces
  visit("f_contact_min_n", p.f_contact_min_n);
  visit("f_touch_n", p.f_touch_n);
  visit("f_band_min_n", p.f_band_min_n);
  visit("f_band_max_n", p.f_band_max_n);
  visit("f_jam_n", p.f_jam_n);
  visit("f_sensor_range_n", p.f_sensor_range_n);

  // initialise
  visit("bias_samples", p.bias_samples);
  visit("noise_k_sigma", p.noise_k_sigma);
  visit("tracing_height_m", p.tracing_height_m);
  visit("safe_height_m", p.safe_height_m);
  visit("bias_settle_s", p.bias_settle_s);
  visit("transit_speed_m_s", p.transit_speed_m_s);
  visit("transit_accel_m_s2", p.transit_accel_m_s2);

  // approach
  visit("approach_step_m", p.approach_step_m);
  visit("approach_speed_m_s", p.approach_speed_m_s);
  visit("approach_max_distance_m", p.approach_max_distance_m);
  visit("max_acquire_moves", p.max_acquire_moves);

  // tracing
  visit("step_m", p.step_m);
  visit("dx_min_m", p.dx_min_m);
  visit("contact_stiffness_n_per_m", p.contact_stiffness_n_per_m);
  visit("tangential_speed_m_s", p.tangential_speed_m_s);
  visit("force_gain_m_per_s_n", p.force_gain_m_per_s_n);
  visit("force_integral_gain_m_per_s2_n", p.force_integral_gain_m_per_s2_n);
  visit("force_lookahead_s", p.force_lookahead_s);
  visit("settle_time_s", p.settle_time_s);
  visit("lost_contact_delay_s", p.lost_contact_delay_s);
  visit("move_timeout_s", p.move_timeout_s);
  visit("step_speed_m_s", p.step_speed_m_s);
  visit("step_accel_m_s2", p.step_accel_m_s2);
  visit("move_tolerance_rad", p.move_tolerance_rad);
  visit("force_read_samples", p.force_read_samples);
  visit("tangential_accel_m_s2", p.tangential_accel_m_s2);
  visit("normal_speed_max_m_s", p.normal_speed_max_m_s);
  visit("corner_turn_rate_rad_s", p.corner_turn_rate_rad_s);
  visit("start_settle_s", p.start_settle_s);
  visit("record_curvature_max_per_m", p.record_curvature_max_per_m);
  visit("min_speed_scale", p.min_speed_scale);
  visit("friction_window_m", p.friction_window_m);
  visit("friction_filter", p.friction_filter);
  visit("retreat_backoff_m", p.retreat_backoff_m);
  visit("max_bisections", p.max_bisections);
  visit("estimate_friction", p.estimate_friction);
  visit("friction_mu_max", p.friction_mu_max);

  // faults of the cell
  visit("following_error_max_rad", p.following_error_max_rad);
  visit("part_moved_advance_m", p.part_moved_advance_m);

  // closure
  visit("stop_radius_m", p.stop_radius_m);
  visit("stop_arm_distance_m", p.stop_arm_distance_m);

  // limits
  visit("max_points", p.max_points);
  visit("max_path_length_m", p.max_path_length_m);
  visit("max_duration_s", p.max_duration_s);
  visit("sensor_stale_s", p.sensor_stale_s);
  visit("sensor_frozen_s", p.sensor_frozen_s);
  visit("sensor_frozen_travel_m", p.sensor_frozen_travel_m);
  visit("motion_dt_max_s", p.motion_dt_max_s);

  // impact reflex
  visit("impact_hold_s", p.impact_hold_s);
  visit("impact_backoff_min_m", p.impact_backoff_min_m);
  visit("impact_backoff_max_m", p.impact_backoff_max_m);
  visit("impact_reflex_max", p.impact_reflex_max);

  // force drift
  visit("liftoff_bias_s", p.liftoff_bias_s);
  visit("bias_track_tau_s", p.bias_track_tau_s);
}

}  // namespace contourd::tracker
