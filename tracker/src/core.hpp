#pragma once
// The tracker's shared core: what every procedure reads and writes (time, measurements, the
// set-point, the force monitor, the motion executor, the recorder and friction estimate, the
// phase and its message), and the faults and retreat every procedure can end in.
// Procedures (approach, stepwise and continuous trace, replay, home) hold a Core& and their own
// state. Everything runs on the tracker thread: noexcept, no allocation.
#include <cstdint>
#include <initializer_list>
#include <limits>

#include "contour_recorder.hpp"
#include "contourd/tracker/tracker.hpp"
#include "force_monitor.hpp"
#include "friction_estimator.hpp"
#include "geometry.hpp"
#include "motion.hpp"
#include "part_motion.hpp"

namespace contourd::tracker::detail {

/// A count for a Transition.
constexpr std::uint32_t u32(int n) noexcept { return n > 0 ? static_cast<std::uint32_t>(n) : 0u; }

/// Sub-stages of the public phases.
enum class Stage : std::uint8_t {
  kNone,
  kInitRise,
  kInitTransit,
  kInitReference,
  kInitDescend,
  kInitBias,
  kApproachStep,
  kApproachRun,
  kSearchRise,
  kSearchTransit,
  kSearchDescend,
  kTouchRise,
  kTouchTransit,
  kTouchReference,
  kTouchDescend,
  kTouchBias,
  kTouchRun,
  kTouchSettle,
  kTouchBackoff,
  kTouchReturn,
  kTouchLoad,
  kTouchRebias,
  kTouchBlockedBackoff,
  kTouchBlockedRise,
  kAcquire,
  kTraceStep,
  kTraceRun,
  kClosedHold,
  kRetreatBackoff,
  kRetreatRise,
  kRetreatBias,
  kReplayRise,
  kReplayBias,
  kReplayTransit,
  kReplayDescend,
  kReplayBlend,
  kReplayFollow,
  kHomeRise,
  kHomeJoints,
};

/// The tracker's clock, all from TrackerInput::t_s.
struct TrackerClock {
  double t_now_s = 0.0;
  double t_prev_s = std::numeric_limits<double>::quiet_NaN();
  double dt_s = 0.0;       ///< for motion: the time since the last tick, at most motion_dt_max_s
  double dt_wall_s = 0.0;  ///< the time since the last tick, for the phase clocks
  double t_start_s = std::numeric_limits<double>::quiet_NaN();  ///< NaN: no trace started
  double approach_time_s = 0.0;
  double tracing_time_s = 0.0;
};

/// What the last contact said. Kept across traces on purpose: a fault early in a trace backs off
/// along the last normal known.
struct ContactState {
  Vec2 n_last{1.0, 0.0};    ///< inward normal at the last contact
  Vec2 move_dir{0.0, 1.0};  ///< direction of the last move / motion
  int bisections = 0;       ///< lost-contact recovery moves since the last contact
};

/// The bias at the safe height when the trace started, to tell at lift-off how far it drifted.
struct BiasDrift {
  Vec2 start_n;  ///< raw reading at the safe height before the descent (the reference)
  double t_start_s = 0.0;
  double margin_n = 0.0;  ///< f_contact_min - noise_k_sigma sigma: the contact threshold's headroom
  bool known = false;
  bool collecting = false;     ///< settled at the safe height, samples going in
  bool reported = false;       ///< the drift transition went out this retreat; finish next tick
  double t_fresh_s = 0.0;      ///< last fresh sample while measuring
  Vec2 bias_in_use_n;          ///< the bias the trace ran with (tracing height)
  double t_reference_s = 0.0;  ///< when start_n holds (its samples' mean time)
  double t_bias_s = 0.0;       ///< when the bias in use was measured (its samples' mean time)
  double t_tracked_s = -1.0;   ///< last free-space sample the bias followed (< 0: none yet)
  double t_in_use_s = -1.0;    ///< when free-space tracking last moved the bias in use
  void reset() noexcept { *this = {}; }
};

/// The bias measured at the last lift-off, what the trace's points are corrected with: the drift
/// is taken as linear in time from the bias in use (t_bias_s) to the lift-off (t_s).
struct LiftoffBias {
  bool measured = false;
  Vec2 bias_n;       ///< the fresh bias at the tracing height (the one in use plus the change seen)
  Vec2 drift_n;      ///< change of the bias from t_bias_s to t_s, linear in time
  double t_s = 0.0;  ///< tracker clock
  double t_bias_s = 0.0;  ///< tracker clock
  void reset() noexcept { *this = {}; }
};

/// Force samples averaged at least at the safe height above a start (the blocked-start check),
/// over at least liftoff_bias_s (the reference of the lift-off drift).
constexpr int kReferenceSamples = 20;

/// The bias taken at a start (a trace's initialise, a touch): the raw force at the safe height
/// above the start is the reference; if the bias read at the tracing height differs from it by
/// more than f_contact_min, the probe came down on or against the part.
struct StartBias {
  Vec2 reference_sum_n;
  int reference_count = 0;
  double t_sum_s = 0.0;  ///< the reference samples' times
  double t_first_s = 0.0;
  void reset() noexcept { *this = {}; }
};

/// A safe stop with a motor that stays stalled: the joints held where they stopped (their drives
/// are not fought), and what the retreat set out to do, to say how much of it was done.
struct StalledRetreat {
  int stalled_joint = -1;         ///< the jam's joint (-1: the retreat began without a jam)
  double q_stalled_rad = 0.0;     ///< its measured position at the jam
  double t_jam_s = 0.0;           ///< when the jam was raised
  double t_unmoved_s = -1.0;      ///< since when it has not followed its set-point (-1: it has)
  std::uint32_t pinned_mask = 0;  ///< bit i: joint i is held at pinned_q_rad[i]
  JointVector pinned_q_rad;
  int first_pinned = -1;
  Vec2 away;               ///< the back-off's direction (unit; zero: none)
  double backoff_m = 0.0;  ///< the back-off's planned length
  Vec3 tip_start_m;        ///< the measured tip as the retreat began
  [[nodiscard]] bool degraded() const noexcept { return pinned_mask != 0; }
  void reset() noexcept { *this = {}; }
};

struct Core {
  Core(const Kinematics& a, const TrackerParams& prm);
  Core(const Core&) = delete;
  Core& operator=(const Core&) = delete;

  /// The model in use; Tracker::set_arm() swaps it while idle. Owned by the tracker's caller.
  const Kinematics* arm;
  /// The cell's safety limits (the tracker's own copy), for the workspace box; null: no box.
  const SafetyLimits* safety = nullptr;
  TrackerParams p;
  double k_eff_n_per_m = 1.0;
  std::size_t n_joints = 0;

  Phase phase = Phase::kIdle;
  Stage stage = Stage::kNone;
  FaultCode fault = FaultCode::kNone;
  bool transition = false;
  Transition event;  ///< what the transition of this tick was

  TrackerClock clock;
  JointVector q_meas_rad;
  Vec3 tip_meas_m;
  bool have_q = false;
  SetPoint sp;

  ForceMonitor force;
  MotionExecutor motion;
  ContourRecorder recorder;
  FrictionEstimator friction;
  ContactState contact;
  NormalAdvance advance;
  ClosureWatch closure;
  BiasDrift drift;
  LiftoffBias liftoff;
  double following_error_rad = 0.0;  ///< largest over the joints, this tick
  StalledRetreat stalled;
  /// The retreat's move limits (begin_retreat sets them).
  double retreat_speed_m_s = 0.0;
  double retreat_accel_m_s2 = 0.0;

  // -- Messages and phases.
  /// Records the transition of this tick (a later one in the same tick replaces it); returns it
  /// for the fields beyond the figures (phase, fault, mode, direction, flag).
  Transition& emit(TransitionCode code, std::initializer_list<double> values = {},
                   std::initializer_list<std::uint32_t> counts = {}) noexcept;
  void enter(Phase ph, Stage st) noexcept {
    phase = ph;
    stage = st;
  }
  [[nodiscard]] bool trace_active() const noexcept {
    return phase == Phase::kInitialise || phase == Phase::kApproach || phase == Phase::kAcquire ||
           phase == Phase::kTrace;
  }
  [[nodiscard]] bool sensing() const noexcept {
    return trace_active() || (phase == Phase::kReplay && stage != Stage::kReplayRise);
  }
  /// Resets what a new trace shares with the procedures (points, friction, bias, timers, fault).
  void reset_for_trace() noexcept;
  /// Takes the measured pose as the set-point (nothing jumps when a procedure starts).
  void hold_measured() noexcept;

  // -- The bias at a start.
  /// Adds this tick's fresh raw sample to the reference; true once kReferenceSamples are in.
  bool add_reference_sample(StartBias& b) noexcept;
  /// Once force.collect_bias() is done at the tracing height above `start_m`: the blocked-start
  /// and noise checks (each a fault with its transition, then the retreat), then the reference
  /// of the lift-off drift check. False if a check failed.
  bool accept_start_bias(const StartBias& b, Vec2 start_m) noexcept;
  /// The bias just collected (force.collect_bias) at the safe height is the reference of the
  /// lift-off drift check and the bias in use (a replay's start).
  void watch_drift_from_bias() noexcept;
  /// In free space before contact (approaching): the bias follows a fresh reading within half
  /// the contact margin of it, time constant bias_track_tau_s; the lift-off's reference moves
  /// with it, and the points' share of the drift is counted from then.
  void track_free_bias() noexcept;

  // -- Geometry with this trace's parameters.
  [[nodiscard]] double t_now_s() const noexcept { return clock.t_now_s; }
  [[nodiscard]] Vec2 tangent(Vec2 n_in) const noexcept {
    return tangent_from_force(n_in, p.direction);
  }
  [[nodiscard]] Vec2 inward_normal(Vec2 u) const noexcept {
    return detail::inward_normal(u, friction.mu(), p);
  }
  /// Compliance along a direction (m/N) used to size force corrections.
  [[nodiscard]] double compliance_along(Vec2 n) const noexcept;

  // -- Motion.
  void begin_cart_move(Vec3 to_m, double v_m_s, double a_m_s2, double settle_s, int reads,
                       double guard_n = 0.0) noexcept {
    motion.begin_cartesian(sp, to_m, v_m_s, a_m_s2, settle_s, reads, clock.t_now_s, guard_n);
  }
  void begin_joint_move(const JointVector& to_rad, double duration_s) noexcept {
    motion.begin_joint(sp, to_rad, duration_s, clock.t_now_s);
  }
  /// Runs the move; a failed move has raised its fault.
  [[nodiscard]] MoveStatus run_move() noexcept;
  /// Sets the set-point to a Cartesian point; false (and a workspace fault) if IK fails.
  bool command_cartesian(Vec3 target_m) noexcept;

  // -- Recording.
  /// Records a contact point from the measured joints and a bias-corrected table force.
  /// Returns false if the trace ended (closed, limit).
  bool record_point(Vec2 f_table_n) noexcept;
  /// A measured contact sample (fresh, |F| >= f_contact_min) for the part-moved watch: the
  /// compensated tip centre and the inward normal of `f_table_n`. Returns false if it raised the
  /// part-moved fault.
  bool watch_contact(Vec2 f_table_n) noexcept;
  /// Contact is not measured (lost, a bounce, a recovery move): the advance starts afresh.
  void contact_gap() noexcept { advance.lose(); }

  // -- The cell's own faults.
  /// The largest |set-point - measured| over the joints, rad, and which joint it is.
  [[nodiscard]] double largest_joint_error_rad(std::size_t& joint) const noexcept;
  /// The largest joint following error; true (and a jam fault naming the joint) past the bound.
  bool check_following_error() noexcept;
  /// The stages that stream or step set-points with the probe on (or toward) the part.
  [[nodiscard]] bool moving_in_contact() const noexcept;
  /// The stages where the probe presses on the part as it moves (not toward it): a reading that
  /// says contact must change there (the frozen-readings guard).
  [[nodiscard]] bool contact_expected() const noexcept;
  /// Jam naming `joint`: its error `err_rad` past `bound_rad`; `held`: a held set-point not
  /// reached within move_timeout_s (else a streamed one outrun).
  void stall_fault(std::size_t joint, double err_rad, double bound_rad, bool held) noexcept;

  /// `p_m` clamped into the workspace box: a retreat's back-off and rise stay inside it.
  [[nodiscard]] Vec3 in_box(Vec3 p_m) const noexcept {
    return safety != nullptr ? clamp_to_box(*safety, p_m) : p_m;
  }

  // -- Faults and retreat.
  /// Starts backing off along `away` (unit, table plane) by the back-off distance plus the
  /// current deflection, then rising to the safe height. `fault_code` kNone: a normal retreat.
  /// Its moves go at `speed_m_s` and `accel_m_s2` when given (> 0; a replay's free-space
  /// limits), else at the transit's.
  void begin_retreat(FaultCode fault_code, Vec2 away, bool backoff, double speed_m_s = 0.0,
                     double accel_m_s2 = 0.0) noexcept;
  void run_retreat() noexcept;
  /// At the safe height, out of contact: settle, measure the bias again, report a drift past the
  /// contact margin and keep the fresh bias. True once done.
  bool run_liftoff_bias() noexcept;
  /// A fault that ends the trace with a back-off away from the part.
  void fault_backoff(FaultCode code) noexcept;
  /// A fault that holds the set-point where it is.
  void hold_fault(FaultCode code) noexcept;
  void workspace_fault(Vec3 target_m) noexcept;
  void timeout_fault() noexcept;
  /// In a retreat after a jam: the stalled joint still does not move toward its set-point; true
  /// (and the retreat goes on with it held) once that is clear.
  bool retreat_stall_seen() noexcept;
  /// Holds `joint` where it is and plans the retreat's present stage (back-off or rise) again with
  /// the others. False if nothing safe is left to do (the arm then holds, in fault).
  bool pin_and_replan(std::size_t joint) noexcept;
  /// The present retreat stage as a joint move of the joints not held; false if it would not
  /// move away from the part (or up, for the rise).
  bool begin_pinned_stage() noexcept;
  /// Joints that put the tip at `target_m` with the probe vertical as nearly as the joints not
  /// held allow (least squares from the measured pose; the held ones keep their position).
  [[nodiscard]] JointVector pinned_solve(Vec3 target_m) const noexcept;
  /// The retreat ended with joints held: the fault's end, saying so.
  void end_degraded_retreat() noexcept;
  void lost_contact_fault(double f_n) noexcept;
};

}  // namespace contourd::tracker::detail
