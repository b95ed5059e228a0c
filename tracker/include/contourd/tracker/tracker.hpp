#pragma once
/// @file
/// The contour tracker: a pure state machine fed samples and time, returning joint set-points
/// and recorded points. No I/O, no threads, no clock of its own.

#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

#include "contourd/tracker/contour.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "contourd/tracker/params.hpp"
#include "contourd/tracker/replay.hpp"
#include "contourd/tracker/safety.hpp"

namespace contourd::tracker {

enum class Phase : std::uint8_t {
  kIdle,        ///< nothing to do; holds the last command
  kInitialise,  ///< moving to the safe pose, then measuring bias and noise
  kApproach,    ///< stepping toward the part until eq. 1 holds
  kAcquire,     ///< adjusting the force into the band at the first contact
  kTrace,       ///< walking around the part
  kClosed,      ///< the stop circle was re-entered; the contour is complete
  kRetreat,     ///< backing off the part and rising to the safe height
  kDone,        ///< the trace ended (closed or aborted) and the arm is safe
  kFault,       ///< a fault ended the trace; the arm has backed off; reset() leaves it
  kReplay,      ///< following a replay plan
  kHoming,      ///< moving to the home pose
  kTouch,       ///< a guarded touch (start_touch): approach a line until contact, read, back off
};

enum class FaultCode : std::uint8_t {
  kNone,
  kJam,             ///< |F| above f_jam
  kLostContact,     ///< contact not regained within max_bisections
  kApproachFailed,  ///< no contact within approach_max_distance
  kSensorStale,     ///< no new force sample for sensor_stale_s
  kSensorRange,     ///< force reading out of range or not finite
  kNoise,           ///< measured noise too high for f_contact_min
  kWorkspace,       ///< target unreachable, outside the joint limits or the workspace box
  kTimeout,         ///< a move did not complete, or the duration limit was reached
  kLimit,           ///< point count or path length limit reached without closing
  kEStop,           ///< external emergency stop
  kArm,             ///< the arm reported a fault
  kReplayForce,     ///< force above the replay limit while replaying
  /// The part moved or slid under the probe. 15, not 13: the daemon stores 13 and 14 for its own
  /// ends of a trace (shutdown, crash) in the same field.
  kPartMoved = 15,
  /// |F| above the cell's safety force (SafetyLimits::f_safety_n), in any phase.
  kSafetyForce = 16,
};

/// Name of a phase, e.g. "trace". Static storage.
const char* to_string(Phase p) noexcept;
/// Name of a fault code, e.g. "jam". Static storage.
const char* to_string(FaultCode f) noexcept;

/// What a phase change (or a fault) was, as a value: the code and the figures it is about. The
/// tracker never words it; word_transition() (wording.hpp, contourd::tracker_wording) does,
/// for logs and clients.
enum class TransitionCode : std::uint8_t {
  kNone,
  kInitialise,        ///< value: start x, y (m)
  kInitialiseSearch,  ///< count[0]: search lines; value[0]: heading (rad)
  kApproach,          ///< value: bias x, y (N), sigma (N), heading (rad); count[0]: samples; mode
  kStartBlocked,      ///< value: force change (N), f_contact_min (N), start x, y (m)
  kNoise,             ///< value: f_contact_min (N), noise_k_sigma, sigma (N)
  kContact,           ///< value: |F| (N), distance (m)
  kContactSearch,     ///< value: |F| (N), distance (m); count: line (1-based), lines
  kApproachFailed,    ///< value: limit (m), |F| (N), f_contact_min (N)
  kApproachFailedSearch,  ///< count[0]: lines; value[0]: f_contact_min (N)
  kTraceBegins,           ///< value: |F|, band min, band max (N), x, y (m); count[0]: moves;
                          ///< mode, direction
  kAcquireFailed,         ///< value: |F|, band min, band max (N); count[0]: moves allowed
  kClosed,                ///< value: distance to start, stop radius, path (m); count[0]: points
  kPointLimit,            ///< count[0]: points
  kPathLimit,             ///< value: path, max_path_length (m)
  kLostContact,           ///< value: |F|, f_contact_min (N); count[0]: bisections
  kRetreatClosed,         ///< count[0]: points; value[0]: back-off (m)
  kDone,                  ///< count[0]: points; flag: closed
  kFaultBackedOff,        ///< fault
  kReplay,                ///< count[0]: set-points; value: duration (s), path length (m)
  kReplayDone,            ///< count[0]: set-points; value[0]: time (s)
  kHoming,
  kHomed,
  kArmFault,  ///< phase: the phase it happened in
  kAbortHoming,
  kAbort,        ///< phase: the phase stopped
  kSensorRange,  ///< value: reading x, y (N), f_sensor_range (N)
  /// value: age of the last fresh sample, sensor_stale (s); flag: the latest sample was valid;
  /// count[0]: 1 when the sensor's driver is in fault (stale at once, not after sensor_stale)
  kSensorStale,
  kReplayForce,      ///< value: |F|, f_abort (N), progress (0..1)
  kJam,              ///< value: |F|, f_jam (N)
  kDurationTimeout,  ///< value: running time, max_duration (s)
  kMoveTimeout,      ///< value: move_timeout (s), joint error, move_tolerance (rad)
  kWorkspace,        ///< value: target x, y, z (m)
  kEStop,            ///< phase: the phase it stopped
  kFaultReset,       ///< fault: the fault left
  /// value: following error, its bound (rad), move_timeout (s); count: joint index (0 = base),
  /// joints; flag: a held set-point not reached within move_timeout (the bound is then
  /// move_tolerance), else a streamed one outrun (following_error_max)
  kFollowingError,
  /// value: x, y where it was noticed (m), normal advance, part_moved_advance (m)
  kPartSlid,
  /// value: x, y (m) of the crossing, its distance from the first point, stop_radius (m)
  kClosureMissed,
  /// value: bias drift over the trace (N), contact margin (N), time since the start bias (s),
  /// new bias x, y (N)
  kBiasDrift,
  /// A touch begins. value: start x, y (m), direction (rad), travel_max (m), speed (m/s);
  /// flag: the bias is measured first
  kTouch,
  /// The touch moves. value: bias x, y (N), sigma (N), direction (rad); count[0]: samples;
  /// flag: the bias was measured for this touch (else the one in use is kept)
  kTouchApproach,
  /// value: |F| (N), travel (m) at the stop
  kTouchContact,
  /// A touch found the part (touch_done). value: contact point x, y (m), |F| (N) averaged,
  /// travel (m), back-off (m)
  kTouchDone,
  /// A touch missed (touch_done, found false), back at the start. value: travel_max (m), |F| (N),
  /// f_contact_min (N), start x, y (m)
  kTouchMissed,
  /// A touch met something on its way to the start (touch_done, found false, blocked true),
  /// stopped, backed off and rose to the safe height. value: |F| (N), f_contact_min (N), where
  /// it stopped x, y, z (m)
  kTouchBlocked,
  /// |F| above the safety force: stopped, backing off along the force. value: |F|, f_safety_n
  /// (N), force on the probe x, y (N); phase: the phase it happened in
  kSafetyForce,
  /// An impact met by the reflex (continuous trace): stepped back along the force and stopped.
  /// value: |F|, f_jam (N), the step back (m), the tip x, y (m); count[0]: reflexes in this
  /// trace, count[1]: impact_reflex_max
  kImpactReflex,
  /// A tip outside the cell's workspace box (SafetyLimits): the command not sent, the last one
  /// inside held. value: the tip x, y, z (m), the edge's value (m), how far beyond it (m);
  /// count[0]: the edge (BoxEdge); flag: the measured tip, farther out than the command sent
  /// by more than box_margin_m (else a command's); phase: the phase it happened in
  kOutsideBox,
  /// Frozen readings (fault kSensorStale): new samples repeat one value in contact while the arm
  /// moves. value: how long unchanged (s), sensor_frozen_s (s), tip travel meanwhile (m),
  /// sensor_frozen_travel_m (m), the frozen reading's |F| (N)
  kSensorFrozen,
};

struct Transition {
  TransitionCode code = TransitionCode::kNone;
  Phase phase = Phase::kIdle;
  FaultCode fault = FaultCode::kNone;
  Mode mode = Mode::kContinuous;
  Direction direction = Direction::kCw;
  bool flag = false;
  double value[6] = {};
  std::uint32_t count[2] = {};
};

/// Walking direction at a contact: the unit tangent at a right angle to the bias-corrected
/// table force `f_table_n` (which points into the part), turned toward the tracing side
/// (kCw: the part on the right; kCcw: on the left). Zero force gives zero. This is the rotation
/// docs/method.md (step 5) asks for, not the paper's printed eq. 3-4.
Vec2 tangent_from_force(Vec2 f_table_n, Direction direction) noexcept;

/// Unit inward normal from the measured table-force direction `u` (unit) with the friction tilt
/// removed: sliding along the tangent of `direction` tilts the force on the part by atan(mu)
/// toward the sliding direction; this turns it back.
Vec2 remove_friction_tilt(Vec2 u, double mu, Direction direction) noexcept;

/// Latest horizontal force sample as the table measures it (raw: bias not removed).
struct ForceSample {
  Vec2 f_n;               ///< table frame, N
  double t_s = 0.0;       ///< when it was measured, on the tracker's clock
  std::uint64_t seq = 0;  ///< increments with every new sample
  bool valid = false;     ///< false: the sensor reported a fault or nothing yet
  /// false: the sensor's driver is in fault (its link lost, a latched device fault). Where the
  /// force is sensed that is stale at once: the last reading is not walked on for sensor_stale_s.
  bool device_ok = true;
};

/// What the tracker is given every tick.
struct TrackerInput {
  double t_s = 0.0;   ///< tracker time (monotonic), s
  JointVector q_rad;  ///< measured joint positions (motor-side encoders)
  ForceSample force;
  bool arm_ok = true;  ///< false: the arm driver reports a fault
};

/// Most loaded readings one touch takes (TouchRequest::read_forces_n).
inline constexpr std::size_t kMaxReadForces = 6;

/// A guarded touch: from `start_m` at tracing height, move along `direction` at `speed_m_s` until
/// |F| > f_contact_min (eq. 1), read and compensate the contact point, back off.
struct TouchRequest {
  Vec2 start_m;                 ///< tip-centre start at tracing height, outside the part
  Vec2 direction;               ///< unit approach direction (into the part)
  double travel_max_m = 0.040;  ///< no contact within this distance: a miss
  double speed_m_s = 0.005;     ///< touch speed
  bool measure_bias = true;     ///< measure the bias first (the first touch of a locate)
  /// Along the line from the start, no contact is expected before this (the caller's 3 sigma
  /// plus a margin): run at the transit speed, still guarded by eq. 1.
  double free_m = 0.0;
  /// From free_m up to this the approach speed (approach_speed_m_s), beyond it speed_m_s.
  double slow_from_m = 0.0;
  /// Above 0: after the contact, load it to this force (as a trace's acquire) and read there,
  /// so the compliance compensation errs as it did on a reference traced at this force.
  double read_force_n = 0.0;
  /// Go to the start at the current height (the caller checked that the straight line keeps
  /// clear of the part) instead of rising to the safe height first.
  bool from_low = false;
  /// No touch: rise to the safe height where the probe stands and end (the end of a locate).
  bool rise_only = false;
  /// After the contact (and read_force_n's reading, if any), load along the force to each of
  /// these levels in turn and keep one reading per level, without leaving the contact: no
  /// tangential motion, so the contact point on the part does not move (compliance
  /// identification). Levels in N, each above f_contact_min and below f_abort_max.
  std::array<double, kMaxReadForces> read_forces_n{};
  std::size_t read_force_count = 0;  ///< levels used in read_forces_n (0: none)
  /// Above 0: after the back-off (the probe free), re-measure the bias for this long and report
  /// it (TouchResult::bias_n); the tracker then uses it.
  double rebias_s = 0.0;
};

/// One loaded reading of a touch (TouchRequest::read_forces_n).
struct TouchReading {
  ContourPoint point;  ///< compensated contact point, averaged force, normal, joints
  Vec3 tip_m;          ///< FK of the measured joints (tip centre, uncompensated)
};

/// What a touch found.
struct TouchResult {
  bool found = false;
  /// The way to the start (the transit, the descent to the tracing height) met the part: the
  /// part is not where the start was planned clear of it. found is false; point holds the
  /// joints and force where it stopped.
  bool blocked = false;
  ContourPoint point;     ///< compensated contact point, force, normal, joints; on a miss the
                          ///< joints and force where the search ended
  double travel_m = 0.0;  ///< along direction to the contact (or the whole travel)
  /// One reading per read_forces_n level, in the request's order.
  std::array<TouchReading, kMaxReadForces> readings{};
  std::size_t reading_count = 0;
  /// The bias was re-measured after the back-off (rebias_s > 0): bias_n at bias_t_s.
  bool rebiased = false;
  Vec2 bias_n;            ///< table frame, N
  double bias_t_s = 0.0;  ///< tracker time at the middle of the averaging window
};

/// Why `r` cannot start a touch (a sentence naming the field and the fix; static storage), or
/// nullptr when it can. start_touch() refuses exactly these.
[[nodiscard]] const char* touch_request_issue(const TouchRequest& r) noexcept;

/// What the tracker returns every tick.
struct TrackerOutput {
  JointVector q_cmd_rad;  ///< joint set-points to send (always valid after start)
  bool command_valid = false;
  Phase phase = Phase::kIdle;
  FaultCode fault = FaultCode::kNone;
  /// Set on the tick a phase changes; `event` then says why (word_transition() in
  /// contourd::tracker_wording words it). Otherwise `event` is empty (kNone).
  bool transition = false;
  Transition event;
  /// Set on the tick a point is recorded; `point` holds it.
  bool point_recorded = false;
  ContourPoint point;
  /// Set on the tick a touch ends (found or missed; not on a fault); `touch` holds the result.
  bool touch_done = false;
  TouchResult touch;
  // Status
  Vec2 f_corrected_n;          ///< bias-corrected table force
  Vec3 tip_m;                  ///< FK of the measured joints (tip centre)
  std::uint32_t points = 0;    ///< points recorded in this trace
  double path_length_m = 0.0;  ///< along the recorded points
  double distance_to_start_m = 0.0;
  double trace_time_s = 0.0;     ///< since start()
  double approach_time_s = 0.0;  ///< time spent in initialise + approach
  double tracing_time_s = 0.0;   ///< time spent in the trace phase (acquire excluded)
  Vec2 bias_n;                   ///< force bias measured during initialise (table frame)
  double noise_sigma_n = 0.0;    ///< force noise (per-axis standard deviation) measured with it
  std::uint32_t bisections = 0;  ///< lost-contact halvings since the last contact
  double friction_mu = 0.0;      ///< current friction estimate
  bool closed = false;           ///< the contour closed
  double replay_progress = 0.0;  ///< 0..1 while replaying
  /// The command limiter (SafetyLimits) clamped at least one joint of q_cmd_rad this tick.
  bool command_limited = false;
  /// Largest joint following error (set-point minus measured) this tick, rad.
  double following_error_rad = 0.0;
  /// Inward advance of the compensated tip centre over the recent path (the part-moved test), m.
  double normal_advance_m = 0.0;
  /// The frozen-readings test's figures this tick: how long the reading has been the same to
  /// the last bit where contact is expected (0 elsewhere), s, and the tip's travel meanwhile, m.
  double force_unchanged_s = 0.0;
  double force_unchanged_travel_m = 0.0;
  /// The bias re-measured at the lift-off that ended the trace or replay (risen clear after the
  /// retreat, the probe free, for params.liftoff_bias_s). Set from the tick the retreat ends
  /// (kDone or kFault) until the next start; false when there was no bias to compare with or
  /// the sensor was the fault. Times are trace time (since the start, the clock of
  /// ContourPoint::t_s): the bias in use, measured at bias_t_s, drifted by liftoff_drift_n up to
  /// liftoff_bias_t_s, linearly in time as far as two measurements tell.
  bool liftoff_bias_measured = false;
  /// The fresh bias at the tracing height (the one in use plus the change seen at the safe
  /// height), table frame; the tracker uses it from then on.
  Vec2 liftoff_bias_n;
  double liftoff_bias_t_s = 0.0;  ///< mean time of its averaging window, trace time
  double bias_t_s = 0.0;          ///< when the bias the trace ran with was measured (its mean time)
  /// The drift from bias_t_s to liftoff_bias_t_s, N: the change seen between the safe-height
  /// reference before the descent and the lift-off, scaled to that span (linear in time).
  Vec2 liftoff_drift_n;
};

/// Where and how to start a trace.
struct TraceRequest {
  Vec2 start_m{-0.120, 0.0};  ///< approach start point (must lie outside the part)
  double heading_rad = 0.0;   ///< approach direction in the table frame
  /// No start point known: search for the part by a raster of parallel approach lines along
  /// `heading_rad`, `search_spacing_m` apart, covering +-`search_half_width_m` of the table
  /// centre, rising to the safe height between lines. The first line that touches starts the
  /// trace.
  bool search = false;
  /// Default: the reachable area is |x|,|y| <= 150 mm; lines 15 mm apart find any part at least
  /// that wide across them.
  double search_half_width_m = 0.145;
  double search_spacing_m = 0.015;
};

/// One approach line of a search raster, table frame: the arm runs from `from_m` towards
/// `to_m` at the tracing height until it touches.
struct SearchLine {
  Vec2 from_m;
  Vec2 to_m;
};

/// How many approach lines the search of `request` tries: 1 + 2 floor(half width / spacing),
/// or 1 without search. RT-safe.
[[nodiscard]] int search_line_count(const TraceRequest& request) noexcept;
/// Approach line `i` of `request`'s search, in the order tried (centre out: 0, +1, -1, +2 ...
/// spacings to the left of the heading), each 2 half widths long. Without search: the start
/// point (both ends). RT-safe.
[[nodiscard]] SearchLine search_line(const TraceRequest& request, int i) noexcept;
/// Every approach line of `request`'s search in the order tried; empty without search.
/// Allocates: not for the tracker thread.
[[nodiscard]] std::vector<SearchLine> search_raster(const TraceRequest& request);

/// The tracker. Thread: one owning thread (the tracker thread) calls everything.
/// RT-safe: step() and the command functions are noexcept and never allocate.
class Tracker {
 public:
  /// `arm` must outlive the tracker (or a set_arm() that replaces it). `safety` is the cell's
  /// envelope, applied every tick in every phase (safety.hpp).
  /// @throws std::invalid_argument if the parameters fail validate() or `safety` is unusable.
  Tracker(const Kinematics& arm, const TrackerParams& params, const SafetyLimits& safety = {});
  ~Tracker();
  Tracker(const Tracker&) = delete;
  Tracker& operator=(const Tracker&) = delete;

  /// Replaces the parameters for the next trace. @throws std::invalid_argument as the constructor.
  /// Not RT-safe: call while idle, from any thread that owns the tracker.
  void set_params(const TrackerParams& params);
  [[nodiscard]] const TrackerParams& params() const noexcept;
  /// Replaces the safety envelope; false (and nothing changes) if safety_limits_issue() names a
  /// problem.
  [[nodiscard]] bool set_safety(const SafetyLimits& safety) noexcept;
  [[nodiscard]] const SafetyLimits& safety() const noexcept;

  /// Starts a trace. Returns false (and changes nothing) unless idle, done or closed.
  [[nodiscard]] bool start(const TraceRequest& request) noexcept;
  /// Starts a replay of a plan made by plan_replay(); the plan must outlive the replay.
  [[nodiscard]] bool start_replay(const ReplayPlan* plan) noexcept;
  /// Starts a guarded touch. Returns false (and changes nothing) unless idle, done or closed, or
  /// if the request is not finite, its direction not a unit vector or its travel or speed not
  /// positive. The touch ends in kDone (output.touch_done set), or kFault after the back-off.
  [[nodiscard]] bool start_touch(const TouchRequest& request) noexcept;
  /// Moves to the home pose. Returns false unless idle, done or closed.
  [[nodiscard]] bool home() noexcept;
  /// Makes `arm` the model of the next motion (inverse kinematics, FK of the recorded points,
  /// compliance, tip radius); it must outlive the tracker. Returns false (and changes nothing)
  /// unless idle, done or closed with nothing about to start, or if its joint count differs.
  [[nodiscard]] bool set_arm(const Kinematics& arm) noexcept;
  /// Ends a trace or replay safely: retreat, then done.
  void abort() noexcept;
  /// Emergency stop: hold the measured position at once, fault kEStop.
  void estop() noexcept;
  /// Leaves the fault state (to idle) once the arm is backed off. Returns false if not in fault.
  [[nodiscard]] bool reset_fault() noexcept;

  /// One tick. `out` is fully rewritten.
  void step(const TrackerInput& in, TrackerOutput& out) noexcept;

  [[nodiscard]] Phase phase() const noexcept;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace contourd::tracker
