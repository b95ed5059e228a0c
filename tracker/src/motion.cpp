#include "motion.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace contourd::tracker::detail {

void Profile::plan(double length_m_in, double v_max_m_s, double a_max_m_s2) noexcept {
  length_m = std::max(0.0, length_m_in);
  a_m_s2 = a_max_m_s2;
  if (length_m <= 0.0) {
    v_peak_m_s = t_acc_s = t_total_s = 0.0;
    return;
  }
  if (length_m < v_max_m_s * v_max_m_s / a_max_m_s2) {  // triangular
    t_acc_s = std::sqrt(length_m / a_max_m_s2);
    v_peak_m_s = a_max_m_s2 * t_acc_s;
    t_total_s = 2.0 * t_acc_s;
  } else {
    v_peak_m_s = v_max_m_s;
    t_acc_s = v_max_m_s / a_max_m_s2;
    t_total_s = 2.0 * t_acc_s + (length_m - v_max_m_s * v_max_m_s / a_max_m_s2) / v_max_m_s;
  }
}

double Profile::s_m(double t_s) const noexcept {
  if (t_s <= 0.0) return 0.0;
  if (t_s >= t_total_s) return length_m;
  const double a = a_m_s2;
  if (t_s < t_acc_s) return 0.5 * a * t_s * t_s;
  const double s_acc_m = 0.5 * a * t_acc_s * t_acc_s;
  const double t_dec_s = t_total_s - t_acc_s;
  if (t_s < t_dec_s) return s_acc_m + v_peak_m_s * (t_s - t_acc_s);
  const double r_s = t_total_s - t_s;
  return length_m - 0.5 * a * r_s * r_s;
}

bool set_cartesian(const Kinematics& arm, Vec3 target_m, SetPoint& sp) noexcept {
  JointVector q;
  if (!arm.inverse(target_m, sp.q_rad, q)) return false;
  const std::size_t n = sp.q_rad.n;
  sp.q_rad = q;
  sp.q_rad.n = n;
  sp.p_m = target_m;
  sp.valid = true;
  return true;
}

void MotionExecutor::begin_cartesian(const SetPoint& sp, Vec3 to_m, double v_m_s, double a_m_s2,
                                     double settle_s, int reads, double t_now_s,
                                     double guard_n) noexcept {
  move_ = Move{};
  move_.from_m = sp.p_m;
  const Vec3 d = to_m - sp.p_m;
  const double len_m = d.norm();
  move_.dir = len_m > 0.0 ? d * (1.0 / len_m) : Vec3{};
  move_.profile.plan(len_m, v_m_s, a_m_s2);
  move_.reads_needed = reads;
  move_.guard_force_n = guard_n;
  start(false, t_now_s, settle_s);
}

void MotionExecutor::begin_joint(const SetPoint& sp, const JointVector& to_rad, double duration_s,
                                 double t_now_s) noexcept {
  move_ = Move{};
  move_.q_from_rad = sp.q_rad;
  move_.q_to_rad = to_rad;
  move_.profile.t_total_s = std::max(duration_s, 0.05);
  start(true, t_now_s, 0.0);
}

void MotionExecutor::start(bool joint_space, double t_now_s, double settle_s) noexcept {
  failure_ = MoveFailure::kNone;
  move_.stage = Move::Stage::kProfile;
  move_.joint_space = joint_space;
  move_.t0_s = t_now_s;
  move_.t_profile_s = 0.0;
  move_.t_last_s = t_now_s;
  move_.settle_s = settle_s;
  move_.deadline_s = t_now_s + move_.profile.t_total_s + params_->move_timeout_s + settle_s;
}

bool MotionExecutor::joints_reached(const JointVector& q_meas, const SetPoint& sp) const noexcept {
  for (std::size_t i = 0; i < sp.q_rad.n; ++i) {
    if (std::fabs(q_meas[i] - sp.q_rad[i]) > params_->move_tolerance_rad) return false;
  }
  return true;
}

MoveStatus MotionExecutor::run(const MotionInput& in, SetPoint& sp) noexcept {
  const TrackerParams& p = *params_;
  const double t_now_s = in.t_now_s;
  switch (move_.stage) {
    case Move::Stage::kIdle:
    case Move::Stage::kDone:
      return MoveStatus::kDone;
    case Move::Stage::kProfile: {
      move_.t_profile_s += std::clamp(t_now_s - move_.t_last_s, 0.0, p.motion_dt_max_s);
      move_.t_last_s = t_now_s;
      const double t_s = move_.t_profile_s;
      if (move_.joint_space) {
        const double total_s = move_.profile.t_total_s;
        const double x = std::clamp(t_s / total_s, 0.0, 1.0);
        const double s = 0.5 - 0.5 * std::cos(std::numbers::pi * x);
        for (std::size_t i = 0; i < sp.q_rad.n; ++i) {
          sp.q_rad[i] = move_.q_from_rad[i] + (move_.q_to_rad[i] - move_.q_from_rad[i]) * s;
        }
        sp.valid = true;
        sp.p_m = arm_->tip_position(sp.q_rad);
        if (t_s >= total_s) move_.stage = Move::Stage::kReach;
        break;
      }
      bool stop_now = false;
      if (move_.guard_force_n > 0.0 && in.force_fresh &&
          in.f_corrected_n.norm() > move_.guard_force_n) {
        stop_now = true;  // guarded move: hold where the set-point is now
        move_.guarded = true;
      }
      if (!stop_now) {
        const Vec3 target_m = move_.from_m + move_.dir * move_.profile.s_m(t_s);
        if (!set_cartesian(*arm_, target_m, sp)) {
          failed_target_m_ = target_m;
          return fail(MoveFailure::kWorkspace);
        }
      }
      if (stop_now || t_s >= move_.profile.t_total_s) move_.stage = Move::Stage::kReach;
      break;
    }
    case Move::Stage::kReach:
    case Move::Stage::kSettle:
    case Move::Stage::kRead:
      break;
  }
  if (move_.stage == Move::Stage::kReach) {
    if (joints_reached(*in.q_meas_rad, sp)) {
      move_.stage = Move::Stage::kSettle;
      move_.t_stage_s = t_now_s;
    } else if (t_now_s > move_.deadline_s) {
      return fail(MoveFailure::kTimeout);
    }
  }
  if (move_.stage == Move::Stage::kSettle && t_now_s - move_.t_stage_s >= move_.settle_s) {
    if (move_.reads_needed <= 0) {
      move_.stage = Move::Stage::kDone;
      return MoveStatus::kDone;
    }
    move_.stage = Move::Stage::kRead;
    move_.seq_at_read = in.force_seq;
    move_.reads = 0;
    move_.f_sum_n = {};
    return MoveStatus::kRunning;  // samples that arrive from the next tick on count
  }
  if (move_.stage == Move::Stage::kRead) {
    if (in.force_fresh && in.force_seq != move_.seq_at_read) {
      move_.f_sum_n += in.f_corrected_n;
      ++move_.reads;
      if (move_.reads >= move_.reads_needed) {
        move_.f_avg_n = move_.f_sum_n * (1.0 / move_.reads);
        move_.stage = Move::Stage::kDone;
        return MoveStatus::kDone;
      }
    } else if (t_now_s > move_.deadline_s + p.sensor_stale_s * (move_.reads_needed + 1)) {
      return fail(MoveFailure::kTimeout);
    }
  }
  return move_.stage == Move::Stage::kDone ? MoveStatus::kDone : MoveStatus::kRunning;
}

}  // namespace contourd::tracker::detail
