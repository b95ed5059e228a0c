#include "core.hpp"

#include <algorithm>
#include <cmath>
#include <iterator>

namespace contourd::tracker::detail {

Core::Core(const Kinematics& a, const TrackerParams& prm) : arm(&a), p(prm), motion(a, p) {
  validate_or_throw(p, *arm);
  k_eff_n_per_m = effective_stiffness_n_per_m(p, *arm);
  n_joints = arm->joint_count();
  sp.q_rad.n = q_meas_rad.n = n_joints;
}

Transition& Core::emit(TransitionCode code, std::initializer_list<double> values,
                       std::initializer_list<std::uint32_t> counts) noexcept {
  event = Transition{};
  event.code = code;
  std::size_t i = 0;
  for (const double v : values) {
    if (i < std::size(event.value)) event.value[i++] = v;
  }
  i = 0;
  for (const std::uint32_t n : counts) {
    if (i < std::size(event.count)) event.count[i++] = n;
  }
  transition = true;
  return event;
}

void Core::reset_for_trace() noexcept {
  fault = FaultCode::kNone;
  recorder.reset();
  friction.reset();
  force.clear_bias();
  force.restart(clock.t_now_s);
  clock.approach_time_s = clock.tracing_time_s = 0.0;
  clock.t_start_s = std::numeric_limits<double>::quiet_NaN();
  contact.bisections = 0;
  advance.reset();
  closure.reset();
  drift.reset();
}

void Core::hold_measured() noexcept {
  sp.p_m = tip_meas_m;
  sp.q_rad = q_meas_rad;
  sp.valid = true;
}

bool Core::add_reference_sample(StartBias& b) noexcept {
  if (!force.fresh()) return false;
  if (b.reference_count == 0) b.t_first_s = clock.t_now_s;
  b.reference_sum_n += force.raw_n();
  b.t_sum_s += clock.t_now_s;
  ++b.reference_count;
  // As long as the lift-off's window: the drift is the difference of the two means.
  return b.reference_count >= kReferenceSamples && clock.t_now_s - b.t_first_s >= p.liftoff_bias_s;
}

bool Core::accept_start_bias(const StartBias& b, Vec2 start_m) noexcept {
  const Vec2 reference_n = b.reference_sum_n * (1.0 / std::max(1, b.reference_count));
  const double change_n = (force.bias_n() - reference_n).norm();
  if (b.reference_count > 0 && change_n > p.f_contact_min_n) {
    emit(TransitionCode::kStartBlocked, {change_n, p.f_contact_min_n, start_m.x, start_m.y});
    force.set_bias(reference_n);  // the force at the safe height is the honest bias
    begin_retreat(FaultCode::kApproachFailed, -force.corrected_n().normalized(), true);
    return false;
  }
  const double sigma_n = force.noise_sigma_n();
  const auto issues = validate_noise(p, sigma_n);  // allocates only on failure
  if (!issues.empty()) {
    emit(TransitionCode::kNoise, {p.f_contact_min_n, p.noise_k_sigma, sigma_n});
    begin_retreat(FaultCode::kNoise, {}, false);
    return false;
  }
  if (b.reference_count > 0) {
    drift.reset();
    drift.start_n = reference_n;
    drift.t_start_s = clock.t_now_s;
    drift.t_reference_s = b.t_sum_s / b.reference_count;
    drift.t_bias_s = force.bias_t_s();
    drift.margin_n = p.f_contact_min_n - p.noise_k_sigma * sigma_n;
    drift.known = true;
  }
  return true;
}

void Core::watch_drift_from_bias() noexcept {
  drift.reset();
  drift.start_n = force.bias_n();
  drift.t_start_s = clock.t_now_s;
  drift.t_reference_s = drift.t_bias_s = force.bias_t_s();
  drift.margin_n = p.f_contact_min_n - p.noise_k_sigma * force.noise_sigma_n();
  drift.known = true;
}

void Core::track_free_bias() noexcept {
  if (p.bias_track_tau_s <= 0.0 || !force.fresh() || !force.bias_known()) return;
  const double t_s = clock.t_now_s;
  const double last_s = drift.t_tracked_s;
  drift.t_tracked_s = t_s;
  if (last_s < 0.0) return;
  // Half the margin: a contact's first rise (0.5 N in about 10 ms at the approach speed) is not
  // followed, and noise beyond it is left out on every side alike.
  const double margin_n = p.f_contact_min_n - p.noise_k_sigma * force.noise_sigma_n();
  if (force.corrected_n().norm() > 0.5 * margin_n) return;
  const double a = std::min(1.0, (t_s - last_s) / p.bias_track_tau_s);
  const Vec2 delta_n = force.corrected_n() * a;
  force.set_bias(force.bias_n() + delta_n);
  // The drift followed here is not the trace's: the lift-off's reference moves with it, and the
  // points' share of what is left starts now.
  drift.start_n = drift.start_n + delta_n;
  drift.t_in_use_s = t_s;
}

double Core::compliance_along(Vec2 n) const noexcept {
  if (p.contact_stiffness_n_per_m > 0.0) return 1.0 / p.contact_stiffness_n_per_m;
  const Mat2 c = arm->compliance_xy(q_meas_rad);
  const double cn = n.dot(c * n);
  return cn > 0.0 ? cn : 1.0 / k_eff_n_per_m;
}

MoveStatus Core::run_move() noexcept {
  const MotionInput in{clock.t_now_s, &q_meas_rad, force.fresh(), force.corrected_n(),
                       force.last_seq()};
  const MoveStatus st = motion.run(in, sp);
  if (st == MoveStatus::kFailed) {
    if (motion.failure() == MoveFailure::kWorkspace) {
      workspace_fault(motion.failed_target_m());
    } else {
      timeout_fault();
    }
  }
  return st;
}

bool Core::command_cartesian(Vec3 target_m) noexcept {
  if (!set_cartesian(*arm, target_m, sp)) {
    workspace_fault(target_m);
    return false;
  }
  return true;
}

bool Core::record_point(Vec2 f_table_n) noexcept {
  const RecordInput in{f_table_n,
                       tip_meas_m.xy(),
                       arm->deflection_xy(q_meas_rad, -f_table_n),
                       &q_meas_rad,
                       clock.t_now_s - clock.t_start_s,
                       friction.mu()};
  const RecordResult r = recorder.record(in, p, arm->spec().tip_radius_m);
  contact.n_last = r.n_in;
  if (r.outcome == RecordOutcome::kSkipped) return true;
  friction.add(r.c_m, r.u, p);
  switch (r.outcome) {
    case RecordOutcome::kClosed:
      emit(TransitionCode::kClosed,
           {recorder.distance_to_start_m(), p.stop_radius_m, recorder.path_length_m()},
           {recorder.points()});
      enter(Phase::kClosed, Stage::kClosedHold);
      motion.clear();
      return false;
    case RecordOutcome::kPointLimit:
      emit(TransitionCode::kPointLimit, {}, {recorder.points()});
      fault_backoff(FaultCode::kLimit);
      return false;
    case RecordOutcome::kPathLimit:
      emit(TransitionCode::kPathLimit, {recorder.path_length_m(), p.max_path_length_m});
      fault_backoff(FaultCode::kLimit);
      return false;
    case RecordOutcome::kRecorded: {
      const ContourPoint& pt = recorder.point();
      if (recorder.points() == 1) {
        closure.start(pt.p_m, tangent(pt.n_in));
      } else if (closure.missed(pt.p_m, tangent(pt.n_in), recorder.armed(), p)) {
        // Back where it started, walking the same way, but outside the stop circle: the
        // outline came back displaced, so the part moved while it was traced.
        emit(TransitionCode::kClosureMissed,
             {pt.p_m.x, pt.p_m.y, closure.miss_m(), p.stop_radius_m});
        fault_backoff(FaultCode::kPartMoved);
        return false;
      }
      break;
    }
    case RecordOutcome::kSkipped:
      break;
  }
  return true;
}

bool Core::watch_contact(Vec2 f_table_n) noexcept {
  if (!finite(f_table_n) || f_table_n.norm() <= 0.0) {
    advance.lose();
    return true;
  }
  const Vec2 c = tip_meas_m.xy() + arm->deflection_xy(q_meas_rad, -f_table_n);
  const Vec2 n = inward_normal(f_table_n.normalized());
  advance.add(c, n, p);
  if (!advance.exceeded(p)) return true;
  const Vec2 at = c + n * arm->spec().tip_radius_m;
  emit(TransitionCode::kPartSlid, {at.x, at.y, advance.advance_m(), detail::part_moved_limit_m(p)});
  fault_backoff(FaultCode::kPartMoved);
  return false;
}

double Core::largest_joint_error_rad(std::size_t& joint) const noexcept {
  double err_rad = 0.0;
  joint = 0;
  for (std::size_t i = 0; i < n_joints; ++i) {
    const double e = std::fabs(sp.q_rad[i] - q_meas_rad[i]);
    if (e > err_rad) {
      err_rad = e;
      joint = i;
    }
  }
  return err_rad;
}

bool Core::check_following_error() noexcept {
  std::size_t joint = 0;
  const double err_rad = largest_joint_error_rad(joint);
  following_error_rad = err_rad;
  // In free-space moves a joint that does not follow is the move timeout's; in contact (an
  // approach, a trace, a replay) the set-point streams on and only this sees the stall.
  if (!moving_in_contact() || !sp.valid || !(err_rad > p.following_error_max_rad)) return false;
  stall_fault(joint, err_rad, p.following_error_max_rad, false);
  return true;
}

bool Core::moving_in_contact() const noexcept {
  switch (stage) {
    case Stage::kApproachStep:
    case Stage::kApproachRun:
    case Stage::kAcquire:
    case Stage::kTouchRun:
    case Stage::kTouchSettle:
    case Stage::kTouchLoad:
    case Stage::kTraceStep:
    case Stage::kTraceRun:
    case Stage::kReplayDescend:
    case Stage::kReplayBlend:
    case Stage::kReplayFollow:
      return true;
    default:
      return false;
  }
}

bool Core::contact_expected() const noexcept {
  switch (stage) {
    case Stage::kAcquire:
    case Stage::kTouchLoad:
    case Stage::kTraceStep:
    case Stage::kTraceRun:
    case Stage::kReplayFollow:
      return true;
    default:
      return false;
  }
}

void Core::stall_fault(std::size_t joint, double err_rad, double bound_rad, bool held) noexcept {
  emit(TransitionCode::kFollowingError, {err_rad, bound_rad, p.move_timeout_s},
       {static_cast<std::uint32_t>(joint), static_cast<std::uint32_t>(n_joints)})
      .flag = held;
  // The stalled motor is where it is, not at the set-point: back off from the measured pose.
  hold_measured();
  fault_backoff(FaultCode::kJam);
  stalled.stalled_joint = static_cast<int>(joint);
  stalled.q_stalled_rad = q_meas_rad[joint];
  stalled.t_jam_s = clock.t_now_s;
}

void Core::begin_retreat(FaultCode fault_code, Vec2 away, bool backoff, double speed_m_s,
                         double accel_m_s2) noexcept {
  fault = fault_code;
  retreat_speed_m_s = speed_m_s > 0.0 ? speed_m_s : p.transit_speed_m_s;
  retreat_accel_m_s2 = accel_m_s2 > 0.0 ? accel_m_s2 : p.transit_accel_m_s2;
  enter(Phase::kRetreat, Stage::kRetreatBackoff);
  stalled.reset();
  stalled.tip_start_m = tip_meas_m;
  const Vec3 p_sp = sp.p_m;
  if (!backoff || away.norm() < 0.5) {
    stage = Stage::kRetreatRise;
    begin_cart_move(in_box(Vec3{p_sp.x, p_sp.y, std::max(p.safe_height_m, p_sp.z)}),
                    retreat_speed_m_s, retreat_accel_m_s2, 0.0, 0);
    return;
  }
  const Vec2 f_probe = -force.corrected_n();
  const Vec2 deflection = arm->deflection_xy(q_meas_rad, f_probe);
  const double dist_m = p.retreat_backoff_m + (finite(deflection) ? deflection.norm() : 0.0);
  const Vec2 a = away.normalized() * dist_m;
  stalled.away = away.normalized();
  stalled.backoff_m = dist_m;
  begin_cart_move(in_box(Vec3{p_sp.x + a.x, p_sp.y + a.y, p_sp.z}), retreat_speed_m_s,
                  retreat_accel_m_s2, 0.0, 0);
}

void Core::run_retreat() noexcept {
  if (stage == Stage::kRetreatBias) {
    if (!run_liftoff_bias()) return;
  } else {
    if (retreat_stall_seen()) return;
    const MoveStatus st = run_move();
    if (st != MoveStatus::kDone) return;
    if (stage == Stage::kRetreatBackoff) {
      stage = Stage::kRetreatRise;
      if (stalled.degraded()) {
        if (!begin_pinned_stage()) end_degraded_retreat();
        return;
      }
      begin_cart_move(in_box(Vec3{sp.p_m.x, sp.p_m.y, std::max(p.safe_height_m, sp.p_m.z)}),
                      retreat_speed_m_s, retreat_accel_m_s2, 0.0, 0);
      return;
    }
    if (stalled.degraded()) {
      end_degraded_retreat();  // no lift-off bias: its settle move would fight the held drive
      return;
    }
    // Risen clear of the part: the one moment the probe is known out of contact. Measure the
    // bias again unless the sensor itself is the fault.
    const bool sensor_ok = fault != FaultCode::kSensorStale && fault != FaultCode::kSensorRange;
    if (drift.known && sensor_ok) {
      stage = Stage::kRetreatBias;
      drift.collecting = false;
      drift.t_fresh_s = clock.t_now_s;
      begin_cart_move(sp.p_m, retreat_speed_m_s, retreat_accel_m_s2, p.bias_settle_s, 0);
      return;
    }
  }
  if (fault == FaultCode::kNone) {
    emit(TransitionCode::kDone, {}, {recorder.points()}).flag = recorder.closed();
    enter(Phase::kDone, Stage::kNone);
  } else {
    emit(TransitionCode::kFaultBackedOff).fault = fault;
    enter(Phase::kFault, Stage::kNone);
  }
}

bool Core::run_liftoff_bias() noexcept {
  if (drift.reported) {  // the drift went out last tick; this one says how the retreat ended
    drift.known = false;
    return true;
  }
  if (force.fresh()) drift.t_fresh_s = clock.t_now_s;
  if (clock.t_now_s - drift.t_fresh_s > p.sensor_stale_s) {
    drift.known = false;  // the sensor went quiet: no fresh bias, nothing to compare
    return true;
  }
  if (!drift.collecting) {
    const MoveStatus st = run_move();
    if (st != MoveStatus::kDone) return false;  // a failed move raised its fault
    drift.collecting = true;
    drift.bias_in_use_n = force.bias_n();
    force.begin_bias();
    return false;
  }
  if (!force.collect_bias_for(p.liftoff_bias_s, 10)) return false;
  // The bias at the tracing height moved as the one at the safe height did: the fresh bias is
  // the one in use plus that change, however the drift went in time (what the approach's
  // free-space tracking followed is already in both).
  const Vec2 moved_n = force.bias_n() - drift.start_n;
  const Vec2 fresh_n = drift.bias_in_use_n + moved_n;
  force.set_bias(fresh_n);
  // For the points: the drift since the bias in use was taken, linear in time (the reference
  // came a little before it, at the safe height).
  const double t_lift_s = force.bias_t_s();
  const double span_s = t_lift_s - drift.t_reference_s;
  const double scale =
      span_s > 0.0 ? std::clamp((t_lift_s - drift.t_bias_s) / span_s, 0.0, 1.0) : 1.0;
  liftoff.measured = true;
  liftoff.bias_n = fresh_n;
  liftoff.drift_n = moved_n * scale;
  liftoff.t_s = t_lift_s;
  liftoff.t_bias_s = std::max(drift.t_bias_s, drift.t_in_use_s);
  const double drift_n = moved_n.norm();
  if (drift_n > drift.margin_n) {
    emit(TransitionCode::kBiasDrift,
         {drift_n, drift.margin_n, clock.t_now_s - drift.t_start_s, fresh_n.x, fresh_n.y});
    drift.reported = true;
    return false;
  }
  drift.known = false;
  return true;
}

void Core::fault_backoff(FaultCode code) noexcept {
  // Away from the part: along the force on the probe (-F_table) when in contact, else
  // opposite the last known inward normal.
  Vec2 away = -contact.n_last;
  const Vec2 f = force.corrected_n();
  if (force.bias_known() && f.norm() > p.f_contact_min_n && finite(f)) away = -f.normalized();
  const bool in_contact_phase = phase == Phase::kAcquire || phase == Phase::kTrace ||
                                phase == Phase::kApproach || phase == Phase::kReplay ||
                                phase == Phase::kTouch;
  begin_retreat(code, away, in_contact_phase);
}

void Core::hold_fault(FaultCode code) noexcept {
  fault = code;
  enter(Phase::kFault, Stage::kNone);
  motion.clear();
}

void Core::workspace_fault(Vec3 target_m) noexcept {
  emit(TransitionCode::kWorkspace, {target_m.x, target_m.y, target_m.z});
  hold_fault(FaultCode::kWorkspace);
}

void Core::timeout_fault() noexcept {
  std::size_t joint = 0;
  const double err_rad = largest_joint_error_rad(joint);
  // A small move in contact whose joint never arrives: that motor stalled against the load (a
  // slow stepwise move lags too little for the following-error bound to see it).
  if (moving_in_contact() && err_rad > p.move_tolerance_rad) {
    stall_fault(joint, err_rad, p.move_tolerance_rad, true);
    return;
  }
  emit(TransitionCode::kMoveTimeout, {p.move_timeout_s, err_rad, p.move_tolerance_rad},
       {static_cast<std::uint32_t>(joint), static_cast<std::uint32_t>(n_joints)});
  if (phase == Phase::kRetreat && fault != FaultCode::kNone) {
    // The safe stop of an earlier fault: that fault stays the cause (the timeout goes to the
    // log). The joint that did not arrive is held where it is, and the others go on.
    event.flag = true;
    if (!pin_and_replan(joint)) end_degraded_retreat();
    return;
  }
  if (phase == Phase::kRetreat || phase == Phase::kHoming) {
    hold_fault(FaultCode::kTimeout);
  } else {
    fault_backoff(FaultCode::kTimeout);
  }
}

namespace {
/// A drive held this long without following its set-point in a retreat after its jam is still
/// stalled (a free motor follows within its servo's lag, a few milliseconds).
constexpr double kStallConfirm_s = 0.1;
}  // namespace

bool Core::retreat_stall_seen() noexcept {
  const int j = stalled.stalled_joint;
  if (j < 0 || fault == FaultCode::kNone || stalled.degraded()) return false;
  if (stage != Stage::kRetreatBackoff && stage != Stage::kRetreatRise) return false;
  const auto ju = static_cast<std::size_t>(j);
  const bool behind = std::fabs(sp.q_rad[ju] - q_meas_rad[ju]) > p.move_tolerance_rad;
  const bool unmoved = std::fabs(q_meas_rad[ju] - stalled.q_stalled_rad) < p.move_tolerance_rad;
  if (!(behind && unmoved)) {
    stalled.t_unmoved_s = -1.0;
    return false;
  }
  if (stalled.t_unmoved_s < 0.0) stalled.t_unmoved_s = clock.t_now_s;
  if (clock.t_now_s - stalled.t_unmoved_s < kStallConfirm_s) return false;
  if (!pin_and_replan(ju)) end_degraded_retreat();
  return true;
}

bool Core::pin_and_replan(std::size_t joint) noexcept {
  // Stop where the arm is: the held drive keeps its measured position and is not fought.
  hold_measured();
  motion.clear();
  if (stalled.first_pinned < 0) stalled.first_pinned = static_cast<int>(joint);
  stalled.pinned_mask |= 1u << joint;
  stalled.pinned_q_rad = q_meas_rad;
  if (stage != Stage::kRetreatBackoff && stage != Stage::kRetreatRise) return false;
  int held = 0;
  for (std::size_t i = 0; i < n_joints; ++i) held += (stalled.pinned_mask >> i) & 1u;
  if (held + 1 >= static_cast<int>(n_joints)) return false;
  if (begin_pinned_stage()) return true;
  if (stage != Stage::kRetreatBackoff) return false;
  stage = Stage::kRetreatRise;  // no back-off to be had: rise along the part
  return begin_pinned_stage();
}

bool Core::begin_pinned_stage() noexcept {
  const Vec3 now_m = tip_meas_m;
  const bool along_known = stalled.away.norm() > 0.5;
  Vec3 target_m{now_m.x, now_m.y, std::max(p.safe_height_m, now_m.z)};
  if (stage == Stage::kRetreatBackoff) {
    if (!along_known) return false;
    const Vec2 end_m = stalled.tip_start_m.xy() + stalled.away * stalled.backoff_m;
    target_m = Vec3{end_m.x, end_m.y, now_m.z};
  }
  const JointVector q = pinned_solve(in_box(target_m));
  if (!arm->within_limits(q)) return false;
  const Vec3 d = arm->tip_position(q) - now_m;
  const double along_m = along_known ? d.xy().dot(stalled.away) : 0.0;
  // Never further into the part; and a stage that gains nothing is not worth a move.
  constexpr double kInto_m = 1e-4;
  if (along_m < -kInto_m) return false;
  if (stage == Stage::kRetreatBackoff ? along_m < kInto_m : d.z < 1e-3) return false;
  begin_joint_move(q, std::max(0.2, 2.0 * d.norm() / p.transit_speed_m_s));
  return true;
}

JointVector Core::pinned_solve(Vec3 target_m) const noexcept {
  // Damped Gauss-Newton on the tip position and the probe axis (as Kinematics::inverse), with
  // the held joints' columns left out: what the others can do of it, in the least-squares sense.
  constexpr double kAxisWeight_m = 0.1;
  constexpr double kDiff_rad = 1e-6;
  constexpr double kMaxStep_rad = 0.2;
  const std::size_t n = n_joints;
  JointVector q = q_meas_rad;
  for (std::size_t i = 0; i < n; ++i) {
    if ((stalled.pinned_mask >> i) & 1u) q[i] = stalled.pinned_q_rad[i];
  }
  double jp[3][kMaxJoints];
  double jac[5][kMaxJoints];
  double a[kMaxJoints][kMaxJoints];
  double b[kMaxJoints];
  for (int iter = 0; iter < 40; ++iter) {
    const Vec3 tip = arm->tip_position(q);
    const Vec3 ax = arm->tool_axis(q);
    const double r[5] = {tip.x - target_m.x, tip.y - target_m.y, tip.z - target_m.z,
                         kAxisWeight_m * ax.x, kAxisWeight_m * ax.y};
    double r2 = 0.0;
    for (const double v : r) r2 += v * v;
    if (r2 < 1e-16) break;
    arm->position_jacobian(q, jp);
    for (std::size_t c = 0; c < n; ++c) {
      const bool held = ((stalled.pinned_mask >> c) & 1u) != 0;
      JointVector qh = q;
      qh[c] += kDiff_rad;
      const Vec3 ah = arm->tool_axis(qh);
      jac[0][c] = held ? 0.0 : jp[0][c];
      jac[1][c] = held ? 0.0 : jp[1][c];
      jac[2][c] = held ? 0.0 : jp[2][c];
      jac[3][c] = held ? 0.0 : kAxisWeight_m * (ah.x - ax.x) / kDiff_rad;
      jac[4][c] = held ? 0.0 : kAxisWeight_m * (ah.y - ax.y) / kDiff_rad;
    }
    // (J^T J + lambda^2 I) dq = -J^T r, by Cholesky (symmetric positive definite).
    const double lambda2 = std::clamp(0.05 * r2, 1e-10, 1e-2);
    for (std::size_t i = 0; i < n; ++i) {
      b[i] = 0.0;
      for (int k = 0; k < 5; ++k) b[i] -= jac[k][i] * r[k];
      for (std::size_t j = 0; j < n; ++j) {
        double v = i == j ? lambda2 : 0.0;
        for (int k = 0; k < 5; ++k) v += jac[k][i] * jac[k][j];
        a[i][j] = v;
      }
    }
    for (std::size_t i = 0; i < n; ++i) {
      for (std::size_t j = 0; j <= i; ++j) {
        double v = a[i][j];
        for (std::size_t k = 0; k < j; ++k) v -= a[i][k] * a[j][k];
        a[i][j] = i == j ? std::sqrt(std::max(v, 1e-300)) : v / a[j][j];
      }
    }
    for (std::size_t i = 0; i < n; ++i) {  // L y = b
      for (std::size_t k = 0; k < i; ++k) b[i] -= a[i][k] * b[k];
      b[i] /= a[i][i];
    }
    for (std::size_t i = n; i-- > 0;) {  // L^T dq = y
      for (std::size_t k = i + 1; k < n; ++k) b[i] -= a[k][i] * b[k];
      b[i] /= a[i][i];
    }
    double biggest = 0.0;
    for (std::size_t i = 0; i < n; ++i) biggest = std::max(biggest, std::fabs(b[i]));
    const double scale = biggest > kMaxStep_rad ? kMaxStep_rad / biggest : 1.0;
    for (std::size_t i = 0; i < n; ++i) {
      if ((stalled.pinned_mask >> i) & 1u) continue;
      const JointSpec& js = arm->spec().joints[i];
      q[i] = std::clamp(q[i] + b[i] * scale, js.lower_rad, js.upper_rad);
    }
  }
  return q;
}

void Core::end_degraded_retreat() noexcept {
  const Vec3 tip = tip_meas_m;
  const double backed_m =
      stalled.away.norm() > 0.5 ? (tip.xy() - stalled.tip_start_m.xy()).dot(stalled.away) : 0.0;
  Transition& t =
      emit(TransitionCode::kFaultBackedOff, {backed_m, stalled.backoff_m, tip.z, p.safe_height_m},
           {u32(stalled.first_pinned), static_cast<std::uint32_t>(n_joints)});
  t.fault = fault;
  t.flag = true;
  enter(Phase::kFault, Stage::kNone);
  motion.clear();
  drift.known = false;
}

void Core::lost_contact_fault(double f_n) noexcept {
  emit(TransitionCode::kLostContact, {f_n, p.f_contact_min_n}, {u32(contact.bisections)});
  begin_retreat(FaultCode::kLostContact, -contact.n_last, true);
}

}  // namespace contourd::tracker::detail
