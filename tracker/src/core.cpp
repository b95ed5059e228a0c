#include "core.hpp"

#include <algorithm>
#include <cmath>
#include <iterator>

namespace contourd::tracker::detail {

Core::Core(const Kinematics& a, const TrackerParams& prm) : arm(a), p(prm), motion(arm, p) {
  validate_or_throw(p, arm);
  k_eff_n_per_m = effective_stiffness_n_per_m(p, arm);
  n_joints = arm.joint_count();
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
}

void Core::hold_measured() noexcept {
  sp.p_m = tip_meas_m;
  sp.q_rad = q_meas_rad;
  sp.valid = true;
}

double Core::compliance_along(Vec2 n) const noexcept {
  if (p.contact_stiffness_n_per_m > 0.0) return 1.0 / p.contact_stiffness_n_per_m;
  const Mat2 c = arm.compliance_xy(q_meas_rad);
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
  if (!set_cartesian(arm, target_m, sp)) {
    workspace_fault(target_m);
    return false;
  }
  return true;
}

bool Core::record_point(Vec2 f_table_n) noexcept {
  const RecordInput in{f_table_n,
                       tip_meas_m.xy(),
                       arm.compliance_xy(q_meas_rad),
                       &q_meas_rad,
                       clock.t_now_s - clock.t_start_s,
                       friction.mu()};
  const RecordResult r = recorder.record(in, p, arm.spec().tip_radius_m);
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
    case RecordOutcome::kSkipped:
    case RecordOutcome::kRecorded:
      break;
  }
  return true;
}

void Core::begin_retreat(FaultCode fault_code, Vec2 away, bool backoff) noexcept {
  fault = fault_code;
  enter(Phase::kRetreat, Stage::kRetreatBackoff);
  const Vec3 p_sp = sp.p_m;
  if (!backoff || away.norm() < 0.5) {
    stage = Stage::kRetreatRise;
    begin_cart_move(Vec3{p_sp.x, p_sp.y, std::max(p.safe_height_m, p_sp.z)}, p.transit_speed_m_s,
                    p.transit_accel_m_s2, 0.0, 0);
    return;
  }
  const Vec2 f_probe = -force.corrected_n();
  const Vec2 deflection = arm.compliance_xy(q_meas_rad) * f_probe;
  const double dist_m = p.retreat_backoff_m + (finite(deflection) ? deflection.norm() : 0.0);
  const Vec2 a = away.normalized() * dist_m;
  begin_cart_move(Vec3{p_sp.x + a.x, p_sp.y + a.y, p_sp.z}, p.transit_speed_m_s,
                  p.transit_accel_m_s2, 0.0, 0);
}

void Core::run_retreat() noexcept {
  const MoveStatus st = run_move();
  if (st != MoveStatus::kDone) return;
  if (stage == Stage::kRetreatBackoff) {
    stage = Stage::kRetreatRise;
    begin_cart_move(Vec3{sp.p_m.x, sp.p_m.y, std::max(p.safe_height_m, sp.p_m.z)},
                    p.transit_speed_m_s, p.transit_accel_m_s2, 0.0, 0);
    return;
  }
  if (fault == FaultCode::kNone) {
    emit(TransitionCode::kDone, {}, {recorder.points()}).flag = recorder.closed();
    enter(Phase::kDone, Stage::kNone);
  } else {
    emit(TransitionCode::kFaultBackedOff).fault = fault;
    enter(Phase::kFault, Stage::kNone);
  }
}

void Core::fault_backoff(FaultCode code) noexcept {
  // Away from the part: along the force on the probe (-F_table) when in contact, else
  // opposite the last known inward normal.
  Vec2 away = -contact.n_last;
  const Vec2 f = force.corrected_n();
  if (force.bias_known() && f.norm() > p.f_contact_min_n && finite(f)) away = -f.normalized();
  const bool in_contact_phase = phase == Phase::kAcquire || phase == Phase::kTrace ||
                                phase == Phase::kApproach || phase == Phase::kReplay;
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
  double err_rad = 0.0;
  for (std::size_t i = 0; i < n_joints; ++i) {
    err_rad = std::max(err_rad, std::fabs(q_meas_rad[i] - sp.q_rad[i]));
  }
  emit(TransitionCode::kMoveTimeout, {p.move_timeout_s, err_rad, p.move_tolerance_rad});
  if (phase == Phase::kRetreat || phase == Phase::kHoming) {
    hold_fault(FaultCode::kTimeout);
  } else {
    fault_backoff(FaultCode::kTimeout);
  }
}

void Core::lost_contact_fault(double f_n) noexcept {
  emit(TransitionCode::kLostContact, {f_n, p.f_contact_min_n}, {u32(contact.bisections)});
  begin_retreat(FaultCode::kLostContact, -contact.n_last, true);
}

}  // namespace contourd::tracker::detail
