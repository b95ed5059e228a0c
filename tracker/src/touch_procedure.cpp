#include "touch_procedure.hpp"

#include <algorithm>
#include <cmath>

namespace contourd::tracker {

const char* touch_request_issue(const TouchRequest& r) noexcept {
  using detail::finite;
  if (r.rise_only) return nullptr;
  if (!finite(r.start_m)) return "touch: start_m is not finite; give the start point in metres";
  if (!finite(r.direction) || std::fabs(r.direction.norm() - 1.0) > 1e-3) {
    return "touch: direction is not a unit vector; normalise it";
  }
  if (!(std::isfinite(r.travel_max_m) && r.travel_max_m > 0.0)) {
    return "touch: travel_max_m must be positive; give the search distance in metres";
  }
  if (!(std::isfinite(r.speed_m_s) && r.speed_m_s > 0.0)) {
    return "touch: speed_m_s must be positive; the default is 0.005 m/s";
  }
  if (!(std::isfinite(r.free_m) && r.free_m >= 0.0 && std::isfinite(r.slow_from_m) &&
        r.slow_from_m >= 0.0)) {
    return "touch: free_m and slow_from_m must be finite and not negative; 0 runs the whole line "
           "at speed_m_s";
  }
  if (!(std::isfinite(r.read_force_n) && r.read_force_n >= 0.0)) {
    return "touch: read_force_n must be finite and not negative; 0 reads at the contact";
  }
  if (r.read_force_count > kMaxReadForces) {
    return "touch: read_force_count is above kMaxReadForces (6); give at most 6 levels";
  }
  for (std::size_t i = 0; i < r.read_force_count; ++i) {
    if (!(std::isfinite(r.read_forces_n[i]) && r.read_forces_n[i] > 0.0)) {
      return "touch: read_forces_n holds a level that is not finite and positive; give each "
             "level in N (e.g. 1, 3, 5, 8)";
    }
  }
  if (!(std::isfinite(r.rebias_s) && r.rebias_s >= 0.0 && r.rebias_s <= 10.0)) {
    return "touch: rebias_s must be between 0 and 10 s; 0 keeps the bias, about 0.2 s re-measures "
           "it after the back-off";
  }
  return nullptr;
}

namespace detail {

void TouchProcedure::begin(const TouchRequest& request) noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  state_.reset();
  recorder_.reset();
  state_.request = request;
  state_.direction = request.direction.normalized();
  state_.measure_bias = request.measure_bias || !c.force.bias_known();
  state_.t0_s = c.t_now_s();
  c.fault = FaultCode::kNone;
  c.motion.clear();
  c.hold_measured();
  c.force.restart_stale_clock(c.t_now_s());
  // Until the probe touches, a fault backs off against the touch direction.
  c.contact.n_last = state_.direction;
  c.contact.move_dir = state_.direction;
  if (request.from_low && !request.rise_only && !state_.measure_bias) {
    c.enter(Phase::kTouch, Stage::kTouchTransit);
    c.begin_cart_move(on_line(0.0, c.sp.p_m.z), p.transit_speed_m_s, p.transit_accel_m_s2, 0.0, 0);
  } else {
    c.enter(Phase::kTouch, Stage::kTouchRise);
    c.begin_cart_move(Vec3{c.sp.p_m.x, c.sp.p_m.y, std::max(p.safe_height_m, c.sp.p_m.z)},
                      p.transit_speed_m_s, p.transit_accel_m_s2, 0.0, 0);
  }
  if (request.rise_only) return;
  c.emit(TransitionCode::kTouch,
         {request.start_m.x, request.start_m.y, std::atan2(state_.direction.y, state_.direction.x),
          request.travel_max_m, request.speed_m_s})
      .flag = state_.measure_bias;
}

Vec3 TouchProcedure::on_line(double distance_m, double z_m) const noexcept {
  const Vec2 at = state_.request.start_m + state_.direction * distance_m;
  return Vec3{at.x, at.y, z_m};
}

void TouchProcedure::begin_run(bool measured) noexcept {
  Core& c = core_;
  const Vec2 bias_n = c.force.bias_n();
  c.emit(TransitionCode::kTouchApproach,
         {bias_n.x, bias_n.y, c.force.noise_sigma_n(),
          std::atan2(state_.direction.y, state_.direction.x)},
         {u32(measured ? c.p.bias_samples : 0)})
      .flag = measured;
  c.stage = Stage::kTouchRun;
  c.motion.clear();
  state_.distance_m = 0.0;
  state_.speed_m_s = 0.0;
}

void TouchProcedure::run() noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  if (c.stage == Stage::kTouchRun) {
    run_line();
    return;
  }
  if (c.stage == Stage::kTouchRebias) {
    run_rebias();
    return;
  }
  if ((c.stage == Stage::kTouchTransit || c.stage == Stage::kTouchDescend) && stop_if_blocked()) {
    return;
  }
  if (c.stage == Stage::kTouchBias) {
    if (!c.force.collect_bias(p.bias_samples)) return;
    if (!c.accept_start_bias(state_.start_bias, state_.request.start_m)) return;
    begin_run(true);
    return;
  }
  const MoveStatus st = c.run_move();
  if (st != MoveStatus::kDone) return;  // running, or failed with its fault raised
  switch (c.stage) {
    case Stage::kTouchRise:
      if (state_.request.rise_only) {
        state_.done = true;
        c.enter(Phase::kDone, Stage::kNone);
        break;
      }
      c.stage = Stage::kTouchTransit;
      c.begin_cart_move(on_line(0.0, std::max(p.safe_height_m, c.sp.p_m.z)), p.transit_speed_m_s,
                        p.transit_accel_m_s2, 0.0, 0);
      break;
    case Stage::kTouchTransit:
      if (state_.measure_bias) {
        // Stand above the start and read the reference (the blocked-start check).
        c.stage = Stage::kTouchReference;
        state_.start_bias.reset();
        c.begin_cart_move(c.sp.p_m, p.transit_speed_m_s, p.transit_accel_m_s2, p.bias_settle_s, 0);
      } else {
        c.stage = Stage::kTouchDescend;
        c.begin_cart_move(on_line(0.0, p.tracing_height_m), p.transit_speed_m_s,
                          p.transit_accel_m_s2, p.settle_time_s, 0);
      }
      break;
    case Stage::kTouchReference:
      if (c.add_reference_sample(state_.start_bias)) {
        c.stage = Stage::kTouchDescend;
        c.begin_cart_move(on_line(0.0, p.tracing_height_m), p.transit_speed_m_s,
                          p.transit_accel_m_s2, p.bias_settle_s, 0);
      }
      break;
    case Stage::kTouchDescend:
      if (state_.measure_bias) {
        c.stage = Stage::kTouchBias;
        c.force.begin_bias();
      } else {
        begin_run(false);
      }
      break;
    case Stage::kTouchSettle:
      read_contact();
      break;
    case Stage::kTouchLoad:
      if (!(c.motion.move().f_avg_n.norm() > p.f_contact_min_n)) {
        // The contact let go under a lighter load: what was read stands; no more levels.
        back_off(c.motion.move().f_avg_n);
        break;
      }
      load_level(c.motion.move().f_avg_n);
      break;
    case Stage::kTouchBackoff:
    case Stage::kTouchReturn:
      after_backoff();
      break;
    case Stage::kTouchBlockedBackoff:
      c.stage = Stage::kTouchBlockedRise;
      c.begin_cart_move(Vec3{c.sp.p_m.x, c.sp.p_m.y, std::max(p.safe_height_m, c.sp.p_m.z)},
                        p.transit_speed_m_s, p.transit_accel_m_s2, 0.0, 0);
      break;
    case Stage::kTouchBlockedRise:
      finish();
      break;
    default:
      break;
  }
}

bool TouchProcedure::stop_if_blocked() noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  if (!c.force.fresh()) return false;
  Vec2 f_n;
  const StartBias& b = state_.start_bias;
  if (!state_.measure_bias) {
    f_n = c.force.corrected_n();  // the bias the line would use
  } else if (c.stage == Stage::kTouchDescend && b.reference_count > 0) {
    // The bias is measured at the tracing height, after the descent: against the reference read
    // above the start until then.
    f_n = c.force.raw_n() - b.reference_sum_n * (1.0 / b.reference_count);
  } else {
    return false;
  }
  if (!(f_n.norm() > p.f_contact_min_n)) return false;
  // Stop where the arm is (as at a contact on the line), then off along the force and up.
  c.hold_measured();
  state_.blocked_at_m = c.sp.p_m;
  state_.blocked_force_n = f_n.norm();
  TouchResult& res = state_.result;
  res.found = false;
  res.blocked = true;
  res.travel_m = 0.0;
  res.point.q_rad = c.q_meas_rad;
  res.point.f_table_n = f_n;
  const Vec2 away = -f_n.normalized();
  c.contact.n_last = f_n.normalized();
  c.contact.move_dir = -away;
  const Vec2 deflection = c.arm->deflection_xy(c.q_meas_rad, -f_n);
  state_.backoff_m = p.retreat_backoff_m + (finite(deflection) ? deflection.norm() : 0.0);
  const Vec2 to = c.sp.p_m.xy() + away * state_.backoff_m;
  c.stage = Stage::kTouchBlockedBackoff;
  c.begin_cart_move(Vec3{to.x, to.y, c.sp.p_m.z}, p.transit_speed_m_s, p.transit_accel_m_s2, 0.0,
                    0);
  return true;
}

void TouchProcedure::run_line() noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  const TouchRequest& r = state_.request;
  const Vec2 f = c.force.corrected_n();
  if (c.force.fresh() && f.norm() > p.f_contact_min_n) {  // eq. 1
    contact_made(f);
    return;
  }
  if (state_.distance_m >= r.travel_max_m) {
    // A miss: back along the line to the start, at the tracing height.
    state_.result.found = false;
    state_.result.travel_m = state_.distance_m;
    // Where the search ended, as the joints read it: the record of a miss keeps them too.
    state_.result.point.q_rad = c.q_meas_rad;
    state_.result.point.f_table_n = f;
    c.stage = Stage::kTouchReturn;
    c.begin_cart_move(on_line(0.0, p.tracing_height_m), p.transit_speed_m_s, p.transit_accel_m_s2,
                      0.0, 0);
    return;
  }
  // Velocity integrated into the set-point, as the continuous approach.
  const double dt_s = c.clock.dt_s;
  state_.speed_m_s =
      std::min(line_speed_m_s(state_.distance_m), state_.speed_m_s + p.transit_accel_m_s2 * dt_s);
  state_.distance_m = std::min(r.travel_max_m, state_.distance_m + state_.speed_m_s * dt_s);
  c.command_cartesian(on_line(state_.distance_m, p.tracing_height_m));
}

double TouchProcedure::line_speed_m_s(double distance_m) const noexcept {
  // Fast where no contact is expected, slower where it may come, the touch speed near it; each
  // slower stretch is reached already braked down to its speed.
  const TrackerParams& p = core_.p;
  const TouchRequest& r = state_.request;
  const double slow_m = std::max(r.free_m, r.slow_from_m);
  const double v_free = std::max(r.speed_m_s, p.transit_speed_m_s);
  const double v_mid = std::max(r.speed_m_s, std::min(p.approach_speed_m_s, v_free));
  const double a = p.transit_accel_m_s2;
  const auto braked = [&](double v_then, double at_m) {
    return std::sqrt(v_then * v_then + 2.0 * a * std::max(0.0, at_m - distance_m));
  };
  if (distance_m >= slow_m) return r.speed_m_s;
  const double to_slow = braked(r.speed_m_s, slow_m);
  if (distance_m >= r.free_m) return std::min(v_mid, to_slow);
  return std::min({v_free, to_slow, braked(v_mid, r.free_m)});
}

void TouchProcedure::contact_made(Vec2 f_n) noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  c.emit(TransitionCode::kTouchContact, {f_n.norm(), state_.distance_m});
  // Stop this tick where the arm is: the set-point leads it by the servo's lag, and closing that
  // lag would press the probe that much further into the wall.
  c.hold_measured();
  c.contact.n_last = f_n.normalized();
  c.stage = Stage::kTouchSettle;
  c.begin_cart_move(c.sp.p_m, p.step_speed_m_s, p.step_accel_m_s2, p.settle_time_s,
                    p.force_read_samples);
}

void TouchProcedure::read_contact() noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  const Vec2 f = c.motion.move().f_avg_n;
  if (!(f.norm() > p.f_contact_min_n)) {
    // The contact did not hold through the settle (a bounce, a spike): not a touch; go on.
    c.stage = Stage::kTouchRun;
    c.motion.clear();
    state_.speed_m_s = 0.0;
    const Vec3 at = c.sp.p_m;
    state_.distance_m = std::max(0.0, (at.xy() - state_.request.start_m).dot(state_.direction));
    return;
  }
  const TouchRequest& rq = state_.request;
  const double fm = f.norm();
  if (rq.read_force_n > 0.0 && state_.loads < p.max_acquire_moves &&
      std::fabs(fm - rq.read_force_n) > std::max(0.05 * rq.read_force_n, 0.05)) {
    // Load (or unload) along the force to the reading force, as acquire does, and read again.
    ++state_.loads;
    const Vec2 u = f.normalized();
    double dn_m = (rq.read_force_n - fm) * c.compliance_along(u);
    if (std::fabs(dn_m) < p.dx_min_m) dn_m = std::copysign(p.dx_min_m, dn_m);
    const Vec2 to = c.sp.p_m.xy() + u * dn_m;
    c.begin_cart_move(Vec3{to.x, to.y, c.sp.p_m.z}, p.step_speed_m_s, p.step_accel_m_s2,
                      p.settle_time_s, p.force_read_samples);
    return;
  }
  TouchResult& res = state_.result;
  res.found = true;
  res.point = compensated_point(f);
  // How far the compensated tip centre came along the line.
  const Vec2 centre_m = res.point.p_m - res.point.n_in * c.arm->spec().tip_radius_m;
  res.travel_m = std::max(0.0, (centre_m - state_.request.start_m).dot(state_.direction));
  c.contact.n_last = res.point.n_in;
  if (rq.read_force_count > 0) {
    // Every load goes along this one line, so the tip presses straight into the contact and
    // does not slide along the surface: the contact point stays where it is.
    state_.load_dir = f.normalized();
    state_.load_sum_n = f;
    state_.level = 0;
    state_.level_moves = 0;
    c.stage = Stage::kTouchLoad;
    load_level(f);
    return;
  }
  back_off(f);
}

ContourPoint TouchProcedure::compensated_point(Vec2 f_n) noexcept {
  Core& c = core_;
  // The compensated point as a trace records it; no sliding, so no friction tilt to remove. A
  // fresh recorder each time: one contact point, never a path (no closure, no vertex skip).
  recorder_.reset();
  const RecordInput in{
      f_n,           c.tip_meas_m.xy(),         c.arm->deflection_xy(c.q_meas_rad, -f_n),
      &c.q_meas_rad, c.t_now_s() - state_.t0_s, 0.0};
  (void)recorder_.record(in, c.p, c.arm->spec().tip_radius_m);
  return recorder_.point();
}

void TouchProcedure::load_level(Vec2 f_n) noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  const TouchRequest& rq = state_.request;
  TouchResult& res = state_.result;
  while (state_.level < rq.read_force_count) {
    const double target_n = rq.read_forces_n[state_.level];
    const double fm = f_n.norm();
    // Tighter than the 5 % a reading is held to, above the noise of a force_read_samples mean.
    const double tol_n = std::max(0.03 * target_n, 0.02);
    if (std::fabs(fm - target_n) > tol_n && state_.level_moves < p.max_acquire_moves) {
      ++state_.level_moves;
      // The set-point goes where the model puts the tip's rest position under the new load:
      // along C u, not u, since an arm stiffer one way than the other would otherwise roll the
      // tip along the surface. The contact's own give (along u) the next step makes up.
      const Vec2 u = state_.load_dir;
      const Vec2 cu = c.arm->compliance_xy(c.q_meas_rad) * u;
      const Vec2 along = finite(cu) && cu.dot(u) > 0.0 ? cu : u * c.compliance_along(u);
      const Vec2 to = c.sp.p_m.xy() + along * (target_n - fm);
      c.begin_cart_move(Vec3{to.x, to.y, c.sp.p_m.z}, p.step_speed_m_s, p.step_accel_m_s2,
                        p.settle_time_s, p.force_read_samples);
      return;
    }
    // Later loads go along the mean force direction so far: at a higher load the direction is
    // the better known (the noise is the same, the force larger).
    state_.load_sum_n += f_n;
    if (state_.load_sum_n.norm() > 0.0) state_.load_dir = state_.load_sum_n.normalized();
    TouchReading& r = res.readings[res.reading_count++];
    r.point = compensated_point(f_n);
    r.point.seq = static_cast<std::uint32_t>(state_.level);
    r.tip_m = c.tip_meas_m;
    ++state_.level;
    state_.level_moves = 0;
  }
  back_off(f_n);
}

void TouchProcedure::back_off(Vec2 f_n) noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  const Vec2 deflection = c.arm->deflection_xy(c.q_meas_rad, -f_n);
  state_.backoff_m = p.retreat_backoff_m + (finite(deflection) ? deflection.norm() : 0.0);
  const Vec2 to = c.sp.p_m.xy() - state_.direction * state_.backoff_m;
  c.stage = Stage::kTouchBackoff;
  c.begin_cart_move(Vec3{to.x, to.y, c.sp.p_m.z}, p.transit_speed_m_s, p.transit_accel_m_s2, 0.0,
                    0);
}

void TouchProcedure::after_backoff() noexcept {
  Core& c = core_;
  if (!(state_.request.rebias_s > 0.0)) {
    finish();
    return;
  }
  // Clear of the part: settle, then average the bias where the probe stands.
  c.stage = Stage::kTouchRebias;
  state_.rebias_collecting = false;
  c.begin_cart_move(c.sp.p_m, c.p.transit_speed_m_s, c.p.transit_accel_m_s2, c.p.bias_settle_s, 0);
}

void TouchProcedure::run_rebias() noexcept {
  Core& c = core_;
  if (!state_.rebias_collecting) {
    const MoveStatus st = c.run_move();
    if (st != MoveStatus::kDone) return;
    state_.rebias_collecting = true;
    c.force.begin_bias();
    return;
  }
  if (!c.force.collect_bias_for(state_.request.rebias_s, 5)) return;
  TouchResult& res = state_.result;
  res.rebiased = true;
  res.bias_n = c.force.bias_n();
  res.bias_t_s = c.force.bias_t_s();
  finish();
}

void TouchProcedure::finish() noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  const TouchResult& res = state_.result;
  if (res.blocked) {
    const Vec3 at = state_.blocked_at_m;
    c.emit(TransitionCode::kTouchBlocked,
           {state_.blocked_force_n, p.f_contact_min_n, at.x, at.y, at.z});
  } else if (res.found) {
    c.emit(TransitionCode::kTouchDone,
           {res.point.p_m.x, res.point.p_m.y, res.point.f_table_n.norm(), res.travel_m,
            state_.backoff_m});
  } else {
    c.emit(TransitionCode::kTouchMissed,
           {state_.request.travel_max_m, c.force.corrected_n().norm(), p.f_contact_min_n,
            state_.request.start_m.x, state_.request.start_m.y});
  }
  state_.done = true;
  c.enter(Phase::kDone, Stage::kNone);
}

}  // namespace detail
}  // namespace contourd::tracker
