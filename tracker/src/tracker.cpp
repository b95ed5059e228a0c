// The contour tracker's state machine (Ahmad 1987, see docs/method.md): the public Tracker over
// a shared core (core.hpp) and one procedure per public activity (approach.hpp,
// stepwise_trace.hpp, continuous_trace.hpp, replay_procedure.hpp, touch_procedure.hpp). step()
// reads the input, lets the faults pre-empt, dispatches to the procedure of the phase and writes
// the output.
//
// Everything here runs on the tracker thread: step() and the command functions are noexcept and
// allocation-free.
#include "contourd/tracker/tracker.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "approach.hpp"
#include "continuous_trace.hpp"
#include "core.hpp"
#include "replay_procedure.hpp"
#include "stepwise_trace.hpp"
#include "touch_procedure.hpp"

namespace contourd::tracker {

const char* to_string(Phase p) noexcept {
  switch (p) {
    case Phase::kIdle:
      return "idle";
    case Phase::kInitialise:
      return "initialise";
    case Phase::kApproach:
      return "approach";
    case Phase::kAcquire:
      return "acquire";
    case Phase::kTrace:
      return "trace";
    case Phase::kClosed:
      return "closed";
    case Phase::kRetreat:
      return "retreat";
    case Phase::kDone:
      return "done";
    case Phase::kFault:
      return "fault";
    case Phase::kReplay:
      return "replay";
    case Phase::kHoming:
      return "homing";
    case Phase::kTouch:
      return "touch";
  }
  return "?";
}

const char* to_string(FaultCode f) noexcept {
  switch (f) {
    case FaultCode::kNone:
      return "none";
    case FaultCode::kJam:
      return "jam";
    case FaultCode::kLostContact:
      return "lost_contact";
    case FaultCode::kApproachFailed:
      return "approach_failed";
    case FaultCode::kSensorStale:
      return "sensor_stale";
    case FaultCode::kSensorRange:
      return "sensor_range";
    case FaultCode::kNoise:
      return "noise";
    case FaultCode::kWorkspace:
      return "workspace";
    case FaultCode::kTimeout:
      return "timeout";
    case FaultCode::kLimit:
      return "limit";
    case FaultCode::kEStop:
      return "estop";
    case FaultCode::kArm:
      return "arm";
    case FaultCode::kReplayForce:
      return "replay_force";
    case FaultCode::kPartMoved:
      return "part_moved";
    case FaultCode::kSafetyForce:
      return "safety_force";
  }
  return "?";
}

Vec2 tangent_from_force(Vec2 f_table_n, Direction direction) noexcept {
  const Vec2 u = f_table_n.normalized();
  return direction == Direction::kCw ? u.perp_ccw() : u.perp_cw();
}

Vec2 remove_friction_tilt(Vec2 u, double mu, Direction direction) noexcept {
  if (!(mu > 0.0)) return u;
  const double sign = direction == Direction::kCw ? 1.0 : -1.0;
  return u.rotated(-sign * std::atan(mu));
}

using detail::Stage;

struct Tracker::Impl {
  Impl(const Kinematics& a, const TrackerParams& prm, const SafetyLimits& s)
      : safety(s),
        core(a, prm),
        approach(core),
        stepwise(core),
        continuous(core),
        replay(core),
        home(core),
        touch(core) {
    core.safety = &safety;
  }

  SafetyLimits safety;
  CommandLimiter limiter;
  detail::Core core;
  detail::ApproachProcedure approach;
  detail::StepwiseTrace stepwise;
  detail::ContinuousTrace continuous;
  detail::ReplayProcedure replay;
  detail::HomeProcedure home;
  detail::TouchProcedure touch;

  /// The sensing guard raised kSensorRange this tick.
  bool range_raised = false;
  /// The retreat under way is the safety force's back-off.
  bool safety_backoff = false;
  /// How far outside the workspace box the tip of the last command sent lies (0 inside).
  double sent_outside_m = 0.0;

  // Commands from outside step(), taken up at the next tick.
  bool start_pending = false;
  bool abort_pending = false;
  TraceRequest request;
  TouchRequest touch_request;
  const ReplayPlan* plan = nullptr;

  /// A trace, replay or homing may start from here.
  [[nodiscard]] bool startable() const noexcept {
    return core.phase == Phase::kIdle || core.phase == Phase::kDone || core.phase == Phase::kClosed;
  }

  void begin_trace() noexcept {
    if (core.p.mode == Mode::kStepwise) {
      stepwise.begin();
    } else {
      continuous.begin();
    }
  }

  void read_input(const TrackerInput& in) noexcept {
    detail::TrackerClock& clock = core.clock;
    clock.t_now_s = in.t_s;
    clock.dt_wall_s =
        std::isfinite(clock.t_prev_s) ? std::clamp(clock.t_now_s - clock.t_prev_s, 0.0, 0.1) : 0.0;
    clock.dt_s = std::min(clock.dt_wall_s, core.p.motion_dt_max_s);
    clock.t_prev_s = clock.t_now_s;
    core.recorder.clear_recorded();
    core.q_meas_rad = in.q_rad;
    core.q_meas_rad.n = core.n_joints;
    core.tip_meas_m = core.arm->tip_position(core.q_meas_rad);
    core.have_q = true;
    if (!core.sp.valid) core.sp.q_rad = core.q_meas_rad;
  }

  void take_commands(const TrackerInput& in) noexcept {
    detail::Core& c = core;
    if (start_pending) {
      start_pending = false;
      c.liftoff.reset();
      if (plan != nullptr && c.phase == Phase::kReplay) {
        replay.begin(plan);
      } else if (c.phase == Phase::kHoming) {
        home.begin();
      } else if (c.phase == Phase::kTouch) {
        touch.begin(touch_request);
      } else {
        approach.begin(request);
      }
    }
    if (c.trace_active() && std::isnan(c.clock.t_start_s)) c.clock.t_start_s = c.t_now_s();

    const bool active =
        c.phase != Phase::kIdle && c.phase != Phase::kDone && c.phase != Phase::kFault;
    if (active && !in.arm_ok) {
      c.emit(TransitionCode::kArmFault).phase = c.phase;
      c.sp.q_rad = c.q_meas_rad;
      c.hold_fault(FaultCode::kArm);
    }
    if (abort_pending) {
      abort_pending = false;
      if (c.phase == Phase::kHoming) {
        c.emit(TransitionCode::kAbortHoming);
        c.sp.q_rad = c.q_meas_rad;
        c.enter(Phase::kDone, Stage::kNone);
      } else if (c.phase != Phase::kIdle && c.phase != Phase::kDone && c.phase != Phase::kFault &&
                 c.phase != Phase::kRetreat) {
        c.emit(TransitionCode::kAbort).phase = c.phase;
        Vec2 away = -c.contact.n_last;
        const bool contact = c.phase == Phase::kAcquire || c.phase == Phase::kTrace ||
                             c.phase == Phase::kClosed || c.phase == Phase::kReplay ||
                             c.phase == Phase::kTouch;
        const Vec2 f = c.force.corrected_n();
        if (c.force.bias_known() && f.norm() > c.p.f_contact_min_n) away = -f.normalized();
        c.begin_retreat(FaultCode::kNone, away, contact);
      }
    }
  }

  /// Reads the force and applies its guards and the duration limit; false if a fault was raised.
  bool preempt_faults(const TrackerInput& in) noexcept {
    detail::Core& c = core;
    const TrackerParams& p = c.p;
    detail::ForceGuards guards;
    // A touch senses throughout: its force is read at every stage from the bias on.
    const bool touching = c.phase == Phase::kTouch;
    guards.sensing = c.sensing() || touching;
    guards.jam = c.trace_active() || touching;
    guards.replay = c.phase == Phase::kReplay && replay.plan() != nullptr;
    if (guards.replay) guards.replay_abort_n = replay.plan()->f_abort_n;
    guards.frozen = c.contact_expected();
    guards.tip_m = c.tip_meas_m.xy();
    range_raised = false;
    const detail::ForceVerdict v = c.force.update(in.force, c.t_now_s(), p, guards);
    using Kind = detail::ForceVerdict::Kind;
    switch (v.kind) {
      case Kind::kOk:
        break;
      case Kind::kRange:
        range_raised = true;
        c.emit(TransitionCode::kSensorRange, {v.reading_n.x, v.reading_n.y, p.f_sensor_range_n});
        c.fault_backoff(FaultCode::kSensorRange);
        return false;
      case Kind::kStale: {
        Transition& t = c.emit(TransitionCode::kSensorStale, {v.value, p.sensor_stale_s});
        t.flag = v.sample_valid;
        t.count[0] = v.device_fault ? 1 : 0;
        c.fault_backoff(FaultCode::kSensorStale);
        return false;
      }
      case Kind::kFrozen:
        c.emit(TransitionCode::kSensorFrozen, {v.value, p.sensor_frozen_s, v.travel_m,
                                               p.sensor_frozen_travel_m, v.reading_n.norm()});
        c.fault_backoff(FaultCode::kSensorStale);
        return false;
      case Kind::kReplayForce:
        c.emit(TransitionCode::kReplayForce, {v.value, guards.replay_abort_n, replay.progress()});
        c.fault_backoff(FaultCode::kReplayForce);
        return false;
      case Kind::kJam:
        // An impact in the continuous trace is met by the reflex first (continuous_trace.hpp).
        if (c.phase == Phase::kTrace && c.stage == detail::Stage::kTraceRun &&
            p.mode == Mode::kContinuous && continuous.absorb_jam(v.value))
          break;
        c.emit(TransitionCode::kJam, {v.value, p.f_jam_n});
        c.fault_backoff(FaultCode::kJam);
        return false;
    }
    if (c.check_following_error()) return false;
    const double t_start_s = c.clock.t_start_s;
    if (c.trace_active() && std::isfinite(t_start_s) &&
        c.t_now_s() - t_start_s > p.max_duration_s) {
      c.emit(TransitionCode::kDurationTimeout, {c.t_now_s() - t_start_s, p.max_duration_s});
      c.fault_backoff(FaultCode::kTimeout);
      return false;
    }
    return true;
  }

  /// The cell's safety force, in every phase and whatever the procedure (retreat, homing, idle,
  /// replay, touch included): stop, back off along the force on the probe, fault kSafetyForce.
  /// False if it fired.
  /// `phase` is the phase the tick began in (the force guards may have left it already).
  bool check_safety_force(Phase phase) noexcept {
    detail::Core& c = core;
    if (c.phase != Phase::kRetreat) safety_backoff = false;
    Vec2 f;
    if (c.force.fresh()) {
      f = c.force.corrected_n();
    } else if (c.force.over_range() && !range_raised && c.fault != FaultCode::kSensorRange) {
      // Where the sensing guards are on, a reading beyond the range is the sensor's fault (and
      // backs off already; its later readings are not trusted either); elsewhere nothing else
      // would act on it.
      f = c.force.over_range_corrected_n();
    } else {
      return true;
    }
    const double f_n = f.norm();
    if (!(f_n > safety.f_safety_n)) return true;
    // An e-stop or an arm fault holds where it is: nothing moves the arm after either.
    if (c.phase == Phase::kFault && (c.fault == FaultCode::kEStop || c.fault == FaultCode::kArm))
      return true;
    // Already backing off from it: restarting the move every tick would never get away.
    if (c.phase == Phase::kRetreat && c.stage == Stage::kRetreatBackoff && safety_backoff)
      return true;
    safety_backoff = true;
    start_pending = false;
    abort_pending = false;
    c.emit(TransitionCode::kSafetyForce, {f_n, safety.f_safety_n, -f.x, -f.y}).phase = phase;
    // Stop where the arm is (the set-point may lead it into whatever pushes), then give way.
    c.hold_measured();
    c.motion.clear();
    // Met while backing off from an earlier fault (a back-off along a misleading force can press
    // into the part): that fault stays the cause; the transition tells of the safety force.
    const bool earlier = phase == Phase::kRetreat && c.fault != FaultCode::kNone;
    c.begin_retreat(earlier ? c.fault : FaultCode::kSafetyForce, -f.normalized(), true);
    return false;
  }

  void dispatch() noexcept {
    detail::Core& c = core;
    switch (c.phase) {
      case Phase::kInitialise:
        approach.run_initialise();
        break;
      case Phase::kApproach:
        approach.run_approach();
        break;
      case Phase::kAcquire:
        if (approach.run_acquire()) begin_trace();
        break;
      case Phase::kTrace:
        if (c.stage == Stage::kTraceStep) {
          stepwise.run();
        } else {
          continuous.run();
        }
        break;
      case Phase::kClosed:
        // One tick in kClosed, then back off along -n and rise.
        if (!c.transition) {
          c.emit(TransitionCode::kRetreatClosed, {c.p.retreat_backoff_m}, {c.recorder.points()});
          c.begin_retreat(FaultCode::kNone, -c.contact.n_last, true);
        }
        break;
      case Phase::kRetreat:
        c.run_retreat();
        break;
      case Phase::kReplay:
        replay.run();
        break;
      case Phase::kHoming:
        home.run();
        break;
      case Phase::kTouch:
        touch.run();
        break;
      case Phase::kIdle:
      case Phase::kDone:
      case Phase::kFault:
        break;
    }
  }

  /// FK round-off: a tip this close outside the box's edge counts as on it.
  static constexpr double kBoxToleranceM = 1e-6;

  /// The workspace box, on the command about to be sent (`q_cmd`, the limiter's) and on the
  /// measured tip, in every phase but kFault. A command whose tip would leave the box (or, already
  /// outside, go farther out than the last one sent: an arm brought back in from outside still
  /// moves) is replaced by `held`, the last one sent; false then.
  bool check_box(JointVector& q_cmd, const JointVector& held) noexcept {
    detail::Core& c = core;
    const Vec3 tip = c.arm->tip_position(q_cmd);
    const BoxExcess e = box_excess(safety, tip);
    if (c.phase == Phase::kFault) {
      // A fault holds what it set on entering: an e-stop's or an arm fault's measured pose too,
      // wherever that is (nothing moves the arm after either).
      sent_outside_m = e.distance_m;
      return true;
    }
    if (e.distance_m <= kBoxToleranceM || e.distance_m <= sent_outside_m) {
      sent_outside_m = e.distance_m;
      // Farther out than commanded by more than the margin: pushed out, or not following. A
      // retreat is already taking the arm away.
      const BoxExcess m = box_excess(safety, c.tip_meas_m);
      if (m.distance_m > e.distance_m + safety.box_margin_m && c.phase != Phase::kRetreat) {
        box_fault(m, c.tip_meas_m, true, q_cmd);
      }
      return true;
    }
    box_fault(e, tip, false, held);
    q_cmd = held;
    return false;
  }

  /// Outside the box: hold `held`, emit kOutsideBox, then stop. In contact (or on the way to it)
  /// the usual back-off along the force and the rise, both kept inside the box (Core::in_box);
  /// in a retreat or homing, or for the measured tip, hold where it is (kFault): a retreat that
  /// met the box again, or an arm that is not where it is commanded, is not moved on.
  void box_fault(const BoxExcess& e, Vec3 tip, bool measured, const JointVector& held) noexcept {
    detail::Core& c = core;
    const Phase phase = c.phase;
    start_pending = false;
    abort_pending = false;
    Transition& t = c.emit(TransitionCode::kOutsideBox,
                           {tip.x, tip.y, tip.z, box_edge_m(safety, e.edge), e.beyond_m},
                           {static_cast<std::uint32_t>(e.edge)});
    t.phase = phase;
    t.flag = measured;
    c.sp.q_rad = held;
    c.sp.q_rad.n = c.n_joints;
    c.sp.p_m = c.arm->tip_position(held);
    c.sp.valid = true;
    // The hold is sent from here on: held, it is no refusal of its own.
    sent_outside_m = box_excess(safety, c.sp.p_m).distance_m;
    c.motion.clear();
    if (measured || phase == Phase::kRetreat || phase == Phase::kHoming || phase == Phase::kIdle ||
        phase == Phase::kDone) {
      // Met in the retreat of an earlier fault: that fault stays the cause.
      const bool earlier = phase == Phase::kRetreat && c.fault != FaultCode::kNone;
      c.hold_fault(earlier ? c.fault : FaultCode::kWorkspace);
    } else {
      c.fault_backoff(FaultCode::kWorkspace);
    }
  }

  void write_output(TrackerOutput& out) noexcept {
    detail::Core& c = core;
    // Nothing leaves without the limiter (each joint's step per cycle is bounded) and the box.
    JointVector q_want = c.sp.q_rad;
    q_want.n = c.n_joints;
    out.command_limited = false;
    if (c.sp.valid) {
      if (!limiter.has_previous()) sent_outside_m = box_excess(safety, c.tip_meas_m).distance_m;
      JointVector held = limiter.has_previous() ? limiter.previous() : c.q_meas_rad;
      held.n = c.n_joints;
      out.command_limited =
          limiter.limit(q_want, c.q_meas_rad, c.clock.dt_s, safety, out.q_cmd_rad);
      if (!check_box(out.q_cmd_rad, held)) limiter.replace_previous(held);
    } else {
      limiter.reset();
      out.q_cmd_rad = q_want;
    }
    out.command_valid = c.sp.valid;
    out.phase = c.phase;
    out.fault = c.fault;
    out.transition = c.transition;
    out.event = c.transition ? c.event : Transition{};
    c.transition = false;
    out.point_recorded = c.recorder.point_recorded();
    if (out.point_recorded) out.point = c.recorder.point();
    out.touch_done = touch.done();
    out.touch = out.touch_done ? touch.result() : TouchResult{};
    touch.clear_done();
    out.f_corrected_n = c.force.corrected_n();
    out.tip_m = c.tip_meas_m;
    out.points = c.recorder.points();
    out.path_length_m = c.recorder.path_length_m();
    out.distance_to_start_m = c.recorder.distance_to_start_m();
    out.trace_time_s = std::isfinite(c.clock.t_start_s) ? c.t_now_s() - c.clock.t_start_s : 0.0;
    out.approach_time_s = c.clock.approach_time_s;
    out.tracing_time_s = c.clock.tracing_time_s;
    out.friction_mu = c.friction.mu();
    out.closed = c.recorder.closed();
    out.replay_progress = replay.progress();
    out.bias_n = c.force.bias_n();
    out.noise_sigma_n = c.force.noise_sigma_n();
    out.bisections = static_cast<std::uint32_t>(std::max(0, c.contact.bisections));
    out.following_error_rad = c.following_error_rad;
    out.normal_advance_m = c.advance.advance_m();
    out.force_unchanged_s = c.force.unchanged_s();
    out.force_unchanged_travel_m = c.force.unchanged_travel_m();
    // Trace time, the clock of the points.
    const double t0_s = std::isfinite(c.clock.t_start_s) ? c.clock.t_start_s : 0.0;
    out.liftoff_bias_measured = c.liftoff.measured;
    out.liftoff_bias_n = c.liftoff.bias_n;
    out.liftoff_drift_n = c.liftoff.drift_n;
    out.liftoff_bias_t_s = c.liftoff.measured ? c.liftoff.t_s - t0_s : 0.0;
    out.bias_t_s = c.liftoff.measured ? c.liftoff.t_bias_s - t0_s
                   : c.drift.known    ? c.drift.t_bias_s - t0_s
                                      : 0.0;
  }

  void step(const TrackerInput& in, TrackerOutput& out) noexcept {
    read_input(in);
    take_commands(in);
    // Force first: faults pre-empt the phase's own work, and the safety force all of them.
    const Phase phase_before = core.phase;
    preempt_faults(in);
    check_safety_force(phase_before);
    if (core.phase == Phase::kInitialise || core.phase == Phase::kApproach) {
      core.clock.approach_time_s += core.clock.dt_wall_s;
    }
    if (core.phase == Phase::kTrace) core.clock.tracing_time_s += core.clock.dt_wall_s;
    dispatch();
    write_output(out);
  }
};

// ---------------------------------------------------------------------------------------------

namespace {
const SafetyLimits& checked(const SafetyLimits& s) {
  if (const char* issue = safety_limits_issue(s)) throw std::invalid_argument(issue);
  return s;
}
}  // namespace

Tracker::Tracker(const Kinematics& arm, const TrackerParams& params, const SafetyLimits& safety)
    : impl_(std::make_unique<Impl>(arm, params, checked(safety))) {}

Tracker::~Tracker() = default;

void Tracker::set_params(const TrackerParams& params) {
  validate_or_throw(params, *impl_->core.arm);
  impl_->core.p = params;
  impl_->core.k_eff_n_per_m = effective_stiffness_n_per_m(params, *impl_->core.arm);
}

const TrackerParams& Tracker::params() const noexcept { return impl_->core.p; }

bool Tracker::set_safety(const SafetyLimits& safety) noexcept {
  if (safety_limits_issue(safety) != nullptr) return false;
  impl_->safety = safety;
  return true;
}

const SafetyLimits& Tracker::safety() const noexcept { return impl_->safety; }

bool Tracker::start(const TraceRequest& request) noexcept {
  Impl& m = *impl_;
  if (!m.startable()) return false;
  if (!std::isfinite(request.start_m.x) || !std::isfinite(request.start_m.y) ||
      !std::isfinite(request.heading_rad)) {
    return false;
  }
  if (request.search && !(request.search_spacing_m > 0.0 && request.search_half_width_m > 0.0)) {
    return false;
  }
  m.request = request;
  m.plan = nullptr;
  m.start_pending = true;
  m.core.enter(Phase::kInitialise, Stage::kNone);
  return true;
}

bool Tracker::start_replay(const ReplayPlan* plan) noexcept {
  Impl& m = *impl_;
  if (!m.startable()) return false;
  if (plan == nullptr || plan->q_rad.empty()) return false;
  for (const auto& q : {plan->q_rad.front(), plan->q_rad.back()}) {
    if (q.n != m.core.n_joints) return false;
  }
  m.plan = plan;
  m.start_pending = true;
  m.core.enter(Phase::kReplay, Stage::kNone);
  return true;
}

bool Tracker::start_touch(const TouchRequest& request) noexcept {
  Impl& m = *impl_;
  if (!m.startable() || touch_request_issue(request) != nullptr) return false;
  m.touch_request = request;
  m.plan = nullptr;
  m.start_pending = true;
  m.core.enter(Phase::kTouch, Stage::kNone);
  return true;
}

bool Tracker::home() noexcept {
  Impl& m = *impl_;
  if (!m.startable()) return false;
  if (m.core.arm->spec().home_rad.n != m.core.n_joints) return false;
  m.plan = nullptr;
  m.start_pending = true;
  m.core.enter(Phase::kHoming, Stage::kNone);
  return true;
}

bool Tracker::set_arm(const Kinematics& arm) noexcept {
  Impl& m = *impl_;
  if (!m.startable() || m.start_pending || arm.joint_count() != m.core.n_joints) return false;
  m.core.arm = &arm;
  m.core.motion.set_arm(arm);
  m.core.k_eff_n_per_m = effective_stiffness_n_per_m(m.core.p, arm);
  // The Cartesian set-point of the joints held, as the new model sees them: the next move
  // starts where the arm is.
  if (m.core.sp.valid) m.core.sp.p_m = arm.tip_position(m.core.sp.q_rad);
  return true;
}

void Tracker::abort() noexcept { impl_->abort_pending = true; }

void Tracker::estop() noexcept {
  Impl& m = *impl_;
  m.start_pending = false;
  m.abort_pending = false;
  detail::Core& c = m.core;
  if (c.have_q) c.sp.q_rad = c.q_meas_rad;
  c.sp.valid = c.have_q;
  c.emit(TransitionCode::kEStop).phase = c.phase;
  c.hold_fault(FaultCode::kEStop);
}

bool Tracker::reset_fault() noexcept {
  Impl& m = *impl_;
  if (m.core.phase != Phase::kFault) return false;
  m.core.emit(TransitionCode::kFaultReset).fault = m.core.fault;
  m.core.fault = FaultCode::kNone;
  m.core.enter(Phase::kIdle, Stage::kNone);
  return true;
}

void Tracker::step(const TrackerInput& in, TrackerOutput& out) noexcept { impl_->step(in, out); }

Phase Tracker::phase() const noexcept { return impl_->core.phase; }

}  // namespace contourd::tracker
