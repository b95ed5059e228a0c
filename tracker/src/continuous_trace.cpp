#include "continuous_trace.hpp"

#include <algorithm>
#include <cmath>

namespace contourd::tracker::detail {

double ForcePi::update(double e_n, double e_pred_n, bool wall_ahead, double dt_s,
                       const TrackerParams& p) noexcept {
  const double vn_max = p.normal_speed_max_m_s;
  double vn = p.force_gain_m_per_s_n * e_n + p.force_integral_gain_m_per_s2_n * integral_n_s;
  const bool sat_hi = vn > vn_max, sat_lo = vn < -vn_max;
  if (!((sat_hi && e_n > 0.0) || (sat_lo && e_n < 0.0))) integral_n_s += e_n * dt_s;
  vn = p.force_gain_m_per_s_n * e_n + p.force_integral_gain_m_per_s2_n * integral_n_s;
  if (wall_ahead) vn = std::min(vn, p.force_gain_m_per_s_n * e_pred_n);
  return std::clamp(vn, -vn_max, vn_max);
}

double speed_scale(double e_n, double turn_rate_rad_s, const TrackerParams& p) noexcept {
  const double edge_n = e_n > 0.0 ? p.f_touch_n - p.band_min_n() : p.f_band_max_n - p.f_touch_n;
  const double x = std::min(1.0, std::fabs(e_n) / edge_n);  // 0 at f_touch, 1 at the band edge
  double scale = std::clamp(1.0 - x * x, p.min_speed_scale, 1.0);
  if (turn_rate_rad_s > p.corner_turn_rate_rad_s) {
    scale = std::min(scale, p.corner_turn_rate_rad_s / turn_rate_rad_s);
  }
  return std::max(scale, p.min_speed_scale);
}

void ContinuousTrace::begin() noexcept {
  state_.reset();
  core_.contact.bisections = 0;
  core_.enter(Phase::kTrace, Stage::kTraceRun);
  core_.contact.move_dir = core_.tangent(core_.contact.n_last);
  state_.c_last_contact_m = core_.recorder.last_centre_m();
  state_.t_begin_s = core_.t_now_s();
}

void ContinuousTrace::start_recovery() noexcept {
  core_.contact_gap();
  ContactState& contact = core_.contact;
  state_.lost = true;
  contact.bisections = 1;
  state_.force_pi.integral_n_s = 0.0;
  contact.move_dir = (contact.move_dir + contact.n_last).normalized();
  state_.lost_target_m = state_.c_last_contact_m + contact.move_dir * core_.p.step_m;
  state_.sp_arrived_t_s = -1.0;
}

void ContinuousTrace::run_recovery(double f_n) noexcept {
  // The stepwise rule over time: head for the last contact position plus a step along the
  // bisected direction; arrived there without contact: halve the angle again.
  Core& c = core_;
  const TrackerParams& p = c.p;
  const double dt_s = c.clock.dt_s;
  const double t_now_s = c.t_now_s();
  const double speed_m_s = std::max(p.min_speed_scale, 0.3) * p.tangential_speed_m_s;
  state_.v_t_m_s = std::min(state_.v_t_m_s, speed_m_s);
  const Vec2 target = state_.lost_target_m;
  const Vec2 to_target = target - c.sp.p_m.xy();
  const double dist_m = to_target.norm();
  if (dist_m <= speed_m_s * dt_s) {
    // Arrived: hold until the arm is there too and has settled (a compliant arm rings after
    // the stop), then judge; contact during the wait ends the recovery.
    c.command_cartesian(Vec3{target.x, target.y, p.tracing_height_m});
    if (state_.sp_arrived_t_s < 0.0) state_.sp_arrived_t_s = t_now_s;
    if ((c.tip_meas_m.xy() - target).norm() > 0.05 * p.step_m) {
      state_.lost_arrived_t_s = t_now_s;
      // The set-point is there and holds; an arm that does not follow it has stalled.
      if (t_now_s - state_.sp_arrived_t_s > p.move_timeout_s) c.timeout_fault();
      return;
    }
    if (t_now_s - state_.lost_arrived_t_s < p.settle_time_s) return;
    ContactState& contact = c.contact;
    if (contact.bisections >= p.max_bisections) {
      c.lost_contact_fault(f_n);
      return;
    }
    ++contact.bisections;
    contact.move_dir = (contact.move_dir + contact.n_last).normalized();
    state_.lost_target_m = state_.c_last_contact_m + contact.move_dir * p.step_m;
    state_.sp_arrived_t_s = -1.0;
    return;
  }
  const Vec2 d = to_target * (speed_m_s * dt_s / dist_m);
  c.command_cartesian(Vec3{c.sp.p_m.x + d.x, c.sp.p_m.y + d.y, p.tracing_height_m});
}

bool ContinuousTrace::absorb_jam(double f_n) noexcept {
  const TrackerParams& p = core_.p;
  if (state_.t_reflex_s >= 0.0) {
    // The links' momentum keeps pressing for a while after the motors stepped back (at 0.1 m/s
    // into a concave corner |F| peaks some 35 ms after the reflex and is below f_jam by 55 ms):
    // past the hold a force that has clearly fallen from its peak is that impact dying out; one
    // that has not is a jam, and so is one that outlasts kImpactHoldMaxFactor holds.
    state_.f_reflex_peak_n = std::max(state_.f_reflex_peak_n, f_n);
    const double held_s = core_.t_now_s() - state_.t_reflex_s;
    if (held_s <= p.impact_hold_s) return true;
    return held_s <= kImpactHoldMaxFactor * p.impact_hold_s &&
           f_n < kImpactFallShare * state_.f_reflex_peak_n;
  }
  if (state_.reflexes >= p.impact_reflex_max) return false;
  start_reflex(f_n);
  return true;
}

void ContinuousTrace::start_reflex(double f_n) noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  const Vec2 u = c.force.corrected_n().normalized();  // the force on the part: into the wall
  const Vec2 cu = c.arm->compliance_xy(c.q_meas_rad) * u;
  const double c_along_m_n = std::max(0.0, cu.dot(u));
  const double back_m =
      std::clamp(c_along_m_n * (f_n - p.f_touch_n), p.impact_backoff_min_m, p.impact_backoff_max_m);
  // From where the motors are, not from the set-point ahead of them: that stops the tangential
  // motion too, and the position loop pulls the links back off the wall.
  const Vec2 tip_m = c.tip_meas_m.xy();
  const Vec2 to_m = tip_m - u * back_m;
  ++state_.reflexes;
  state_.t_reflex_s = c.t_now_s();
  state_.f_reflex_peak_n = f_n;
  state_.v_t_m_s = 0.0;
  state_.force_pi.reset();
  state_.t_below_s = -1.0;
  c.emit(TransitionCode::kImpactReflex, {f_n, p.f_jam_n, back_m, tip_m.x, tip_m.y},
         {static_cast<std::uint32_t>(state_.reflexes),
          static_cast<std::uint32_t>(p.impact_reflex_max)});
  (void)c.command_cartesian(Vec3{to_m.x, to_m.y, p.tracing_height_m});
}

void ContinuousTrace::run() noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  const Vec2 f = c.force.corrected_n();
  const double fm = f.norm();
  const bool fresh = c.force.fresh();
  const double t_now_s = c.t_now_s();
  const double dt_s = c.clock.dt_s;
  if (state_.t_reflex_s >= 0.0) {
    // Holding after a reflex until the force is back in the band, or at least below f_jam once
    // impact_hold_s is over (still above it, the jam guard ends the trace on the next fresh
    // sample); then on, from standstill, slowly.
    const bool back = fresh && fm < p.f_band_max_n;
    const bool over = t_now_s - state_.t_reflex_s > p.impact_hold_s && fm <= p.f_jam_n;
    if (!back && !over) return;
    state_.t_reflex_s = -1.0;
    state_.t_regained_s = t_now_s;  // the links ring after the reflex: no points until settled
    state_.rates.reset();
    state_.force_pi.reset();
  }
  if (state_.lost) {
    if (!(fresh && fm >= p.f_contact_min_n)) {
      run_recovery(fm);
      return;
    }
    state_.lost = false;  // contact regained; regulate from the next tick
    state_.t_regained_s = t_now_s;
    c.contact.bisections = 0;
    state_.force_pi.reset();
    state_.rates.reset();
  }
  // A brief dip below f_contact_min (the probe bouncing off an edge after a corner) is not a
  // lost contact: keep walking slowly along the last good normal while the force loop pushes
  // toward the part. Only a loss that lasts lost_contact_delay_s starts the recovery.
  bool brief_loss = false;
  if (fm < p.f_contact_min_n) {
    if (fresh && state_.t_below_s < 0.0) state_.t_below_s = t_now_s;
    if (state_.t_below_s >= 0.0 && t_now_s - state_.t_below_s >= p.lost_contact_delay_s) {
      state_.t_below_s = -1.0;
      start_recovery();
      return;  // hold this tick
    }
    if (state_.t_below_s < 0.0) return;  // no fresh sample yet: hold
    brief_loss = true;
  } else if (fresh) {
    state_.t_below_s = -1.0;
  }
  const bool measured = fresh && !brief_loss;
  // The static compensation C F does not hold while the links swing: after a regained contact
  // or a reflex (the impact rings them) and round a vertex the centre it gives jumps by up to
  // about a millimetre along the normal, which the part-moved watch would read as the part
  // giving way. There the watch starts afresh from the next steady sample.
  const bool steady = t_now_s - state_.t_regained_s >= p.settle_time_s &&
                      state_.rates.turn_rate_rad_s() <= 2.0 * p.corner_turn_rate_rad_s;
  if (brief_loss) {
    c.contact_gap();
  } else if (measured && !steady) {
    c.contact_gap();
  } else if (measured && !c.watch_contact(f)) {
    return;
  }
  // Pivot of a recovery: where the tip itself was at the last contact (on a moving compliant
  // arm the set-point is not a good guess of that). Also this tick's point, if one is recorded.
  if (measured) {
    state_.c_last_contact_m = c.tip_meas_m.xy() + c.arm->deflection_xy(c.q_meas_rad, -f);
  }
  const Vec2 n = brief_loss ? c.contact.n_last : c.inward_normal(f.normalized());
  const Vec2 t = c.tangent(n);
  if (measured) {
    state_.rates.add(t_now_s, fm, n);
    c.contact.n_last = n;
  }
  const double turn_rate_rad_s = state_.rates.turn_rate_rad_s();
  // The force expected a moment ahead if it keeps rising: a wall ahead shows up here first.
  const double f_pred_n = fm + std::max(0.0, state_.rates.force_rate_n_s()) * p.force_lookahead_s;
  // A derivative (or predicted-force) term in the force loop would excite the arm's lightly
  // damped link modes, so the prediction acts only as a guard: when it says the band's upper
  // edge is coming (a wall ahead), back off and slow down now. Stick-slip ripple alone must not.
  const double e_n = p.f_touch_n - fm;
  const double e_pred_n = p.f_touch_n - f_pred_n;
  const bool wall_ahead = fm > p.f_touch_n && f_pred_n > p.f_band_max_n;
  const double vn_m_s = state_.force_pi.update(e_n, e_pred_n, wall_ahead, dt_s, p);
  const double scale = speed_scale(wall_ahead ? e_pred_n : e_n, turn_rate_rad_s, p);
  const double v_target_m_s = p.tangential_speed_m_s * scale;
  double& v_t = state_.v_t_m_s;
  v_t = v_target_m_s < v_t ? v_target_m_s
                           : std::min(v_target_m_s, v_t + p.tangential_accel_m_s2 * dt_s);
  const Vec2 vel = t * v_t + n * vn_m_s;
  if (vel.norm() > 0.0) c.contact.move_dir = vel.normalized();
  const Vec2 d = vel * dt_s;
  if (!c.command_cartesian(Vec3{c.sp.p_m.x + d.x, c.sp.p_m.y + d.y, p.tracing_height_m})) return;
  // A point every step_m of compensated path, each with its own fresh force sample (a brief loss
  // is below f_contact_min, so below the band: never a point).
  if (measured) {
    const Vec2 centre = state_.c_last_contact_m;
    // Not while the arm still rings after a recovery (the static compensation C F does not
    // hold for a swinging link) nor while the normal swings round a vertex: faster than the
    // corner turn rate, or, at the start before the speed has built up, by more per metre of
    // path than a curve the probe can follow.
    const bool settled = t_now_s - state_.t_regained_s >= p.settle_time_s &&
                         turn_rate_rad_s <= 2.0 * p.corner_turn_rate_rad_s &&
                         (t_now_s - state_.t_begin_s >= p.start_settle_s ||
                          turn_rate_rad_s <= p.record_curvature_max_per_m * v_t);
    if ((centre - c.recorder.last_centre_m()).norm() >= p.step_m && fm > p.band_min_n() &&
        fm < p.f_band_max_n && settled) {
      c.record_point(f);
    }
  }
}

}  // namespace contourd::tracker::detail
