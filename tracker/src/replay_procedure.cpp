#include "replay_procedure.hpp"

#include <algorithm>
#include <cmath>

namespace contourd::tracker::detail {

void ReplayProcedure::begin(const ReplayPlan* plan) noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  c.fault = FaultCode::kNone;
  c.hold_measured();
  c.force.restart(c.t_now_s());
  state_.reset();
  state_.plan = plan;
  // The replay's own clock: its duration is reported as a trace's is.
  c.clock.t_start_s = c.t_now_s();
  c.recorder.reset();
  c.enter(Phase::kReplay, Stage::kReplayRise);
  // The rise from wherever the arm is (at the safe height already after a trace or a locate)
  // keeps the transit's limits: it may start beside a part. No settle: the bias is taken during
  // the transit that follows (run()).
  c.begin_cart_move(Vec3{c.sp.p_m.x, c.sp.p_m.y, p.safe_height_m}, p.transit_speed_m_s,
                    p.transit_accel_m_s2, 0.0, 0);
  c.emit(TransitionCode::kReplay, {plan->duration_s, plan->path_length_m},
         {static_cast<std::uint32_t>(plan->q_rad.size())});
}

void ReplayProcedure::run() noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  const ReplayPlan& plan = *state_.plan;
  if (c.stage == Stage::kReplayBias) {
    // Taken while the transit runs at the safe height: the probe is in free space there and the
    // table under the part reads its bias alone, whether the arm moves or not (the descent waits
    // for it below). A path replay stays out of contact: its bias only zeroes the force limit and
    // is the drift check's reference, so it is taken as the lift-off's is (liftoff_bias_s, both
    // ends equally noisy). A contact replay detects contact at f_contact_min and holds a band
    // about the process force: a bias over that window (100 samples at 500 Hz: 1/10 of the
    // noise) errs by about a hundredth of the threshold, as the lift-off's it is compared with.
    // Joints mode presses the recorded joints against the part: the full bias_samples.
    const bool biased = plan.mode != ReplayMode::kJoints
                            ? c.force.collect_bias_for(p.liftoff_bias_s, 20)
                            : c.force.collect_bias(p.bias_samples);
    if (biased) {
      c.watch_drift_from_bias();
      c.stage = Stage::kReplayTransit;
    }
  }
  if (c.stage == Stage::kReplayFollow && plan.mode == ReplayMode::kContact) {
    if (contact_.run()) {
      state_.progress = 1.0;
      c.emit(TransitionCode::kReplayDone, {c.t_now_s() - c.clock.t_start_s},
             {static_cast<std::uint32_t>(plan.q_rad.size())});
      c.begin_retreat(FaultCode::kNone, -c.contact.n_last, true, plan.free_speed_m_s,
                      plan.free_accel_m_s2);
    } else {
      state_.progress = contact_.progress();
    }
    return;
  }
  if (c.stage == Stage::kReplayFollow) {
    const std::size_t n = plan.q_rad.size();
    const double period_s = plan.period_s > 0.0 ? plan.period_s : 0.001;
    // Along the plan by the ticks' capped time: a stall pauses the replay, it does not jump.
    state_.t_follow_s += c.clock.dt_s;
    // The sum of the ticks' times is a whole number of periods only to within rounding: a
    // plain floor then steps 0 and 2 samples on alternate ticks, a set-point that jumps at
    // twice the planned speed (a servo that drops its feed-forward for it lags by millimetres).
    std::size_t i = static_cast<std::size_t>(std::max(0.0, state_.t_follow_s / period_s + 1e-6));
    if (i >= n) i = n - 1;
    state_.index = i;
    c.sp.q_rad = plan.q_rad[i];
    c.sp.q_rad.n = c.n_joints;
    c.sp.p_m = c.arm->tip_position(c.sp.q_rad);
    state_.progress = n > 1 ? static_cast<double>(i) / static_cast<double>(n - 1) : 1.0;
    if (i + 1 >= n) {
      c.emit(TransitionCode::kReplayDone, {c.t_now_s() - state_.t0_s},
             {static_cast<std::uint32_t>(n)});
      c.begin_retreat(FaultCode::kNone, {}, false);
    }
    return;
  }
  const MoveStatus st = c.run_move();
  if (st != MoveStatus::kDone) return;
  const Vec3 s{plan.descend_m.x, plan.descend_m.y, plan.tracing_height_m};
  switch (c.stage) {
    case Stage::kReplayRise:
      c.stage = Stage::kReplayBias;
      c.force.begin_bias();
      c.force.restart_stale_clock(c.t_now_s());
      c.begin_cart_move(Vec3{plan.descend_m.x, plan.descend_m.y, p.safe_height_m},
                        plan.free_speed_m_s, plan.free_accel_m_s2, 0.0, 0);
      break;
    case Stage::kReplayBias:
      break;  // above the start: the descent waits for the bias
    case Stage::kReplayTransit:
      c.stage = Stage::kReplayDescend;
      // At the free-space limits in every mode. Path mode descends onto its first sample, a
      // clearance off the part; the links' ringing at these limits left the true tip 0.19 mm or
      // more off the part's side on the simulated cells (contour-sim replay's descent gap),
      // where the path itself comes within 0.02 mm. The contact and joints modes descend beside
      // it, the approach's stand-off off the surface.
      c.begin_cart_move(s, plan.free_speed_m_s, plan.free_accel_m_s2, 0.0, 0);
      break;
    case Stage::kReplayDescend:
      if (plan.mode == ReplayMode::kContact) {
        c.stage = Stage::kReplayFollow;
        contact_.begin(&plan);
        break;
      }
      c.stage = Stage::kReplayBlend;
      {
        // Joints mode joins the pressed recorded joints from beside the part: slowly. Path mode
        // descends onto its first sample, which differs only by the feed-forward of the first
        // acceleration: a short blend, unless the descent ended farther off.
        double off_rad = 0.0;
        for (std::size_t j = 0; j < c.n_joints; ++j)
          off_rad = std::max(off_rad, std::fabs(plan.q_rad.front()[j] - c.sp.q_rad[j]));
        const double blend_s = plan.mode == ReplayMode::kJoints ? 0.6 : off_rad < 2e-3 ? 0.03 : 0.2;
        c.begin_joint_move(plan.q_rad.front(), blend_s);
      }
      break;
    case Stage::kReplayBlend:
      c.stage = Stage::kReplayFollow;
      state_.t0_s = c.t_now_s();
      state_.t_follow_s = 0.0;
      break;
    default:
      break;
  }
}

void HomeProcedure::begin() noexcept {
  Core& c = core_;
  const TrackerParams& p = c.p;
  c.fault = FaultCode::kNone;
  c.hold_measured();
  c.enter(Phase::kHoming, Stage::kHomeRise);
  c.begin_cart_move(Vec3{c.sp.p_m.x, c.sp.p_m.y, std::max(p.safe_height_m, c.sp.p_m.z)},
                    p.transit_speed_m_s, p.transit_accel_m_s2, 0.0, 0);
  c.emit(TransitionCode::kHoming);
}

void HomeProcedure::run() noexcept {
  Core& c = core_;
  const MoveStatus st = c.run_move();
  if (st != MoveStatus::kDone) return;
  if (c.stage == Stage::kHomeRise) {
    const ArmSpec& spec = c.arm->spec();
    const JointVector& home = spec.home_rad;
    double duration_s = 0.5;
    for (std::size_t i = 0; i < c.n_joints && i < home.n; ++i) {
      const double v_rad_s = 0.5 * std::max(0.05, spec.joints[i].velocity_limit_rad_s);
      duration_s = std::max(duration_s, 1.5 * std::fabs(home[i] - c.sp.q_rad[i]) / v_rad_s);
    }
    c.stage = Stage::kHomeJoints;
    JointVector target = c.sp.q_rad;
    for (std::size_t i = 0; i < c.n_joints && i < home.n; ++i) target[i] = home[i];
    c.begin_joint_move(target, duration_s);
    return;
  }
  c.emit(TransitionCode::kHomed);
  c.enter(Phase::kIdle, Stage::kNone);
}

}  // namespace contourd::tracker::detail
