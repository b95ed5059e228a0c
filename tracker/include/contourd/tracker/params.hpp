#pragma once
/// @file
/// Tracker parameters (SI, unit-suffixed names) and their validation.

#include <string>
#include <vector>

#include "contourd/tracker/kinematics.hpp"

namespace contourd::tracker {

enum class Mode { kStepwise, kContinuous };
/// Which side the part is kept on while walking around it, seen from above.
/// kCw: the part on the walker's right (the paper's "to the right"): clockwise round the part.
enum class Direction { kCw, kCcw };

/// Every tunable of a trace. Defaults are safe for the default arm and a rigid part.
struct TrackerParams {
  Mode mode = Mode::kContinuous;
  Direction direction = Direction::kCw;

  // --- forces (magnitudes of the bias-corrected horizontal contact force) ---
  double f_contact_min_n = 0.5;  ///< eq. 1: contact when |F| exceeds this
  double f_touch_n = 3.0;        ///< desired touch force (continuous mode regulates to it)
  double f_band_min_n = -1.0;  ///< band lower edge; < 0 means (f_touch + f_contact_min) / 2 (eq. 2)
  double f_band_max_n = 4.5;   ///< band upper edge; must be below f_jam
  double f_jam_n = 10.0;       ///< above this: jam fault, back off at once
  double f_sensor_range_n = 100.0;  ///< a reading beyond this is out of range (sensor fault)

  // --- initialise ---
  int bias_samples = 200;           ///< force samples averaged for the bias and noise estimate
  double noise_k_sigma = 5.0;       ///< f_contact_min must exceed this many noise sigmas
  double tracing_height_m = 0.010;  ///< tip-centre height above the table while tracing
  double safe_height_m = 0.060;     ///< tip-centre height for moves above the part
  double bias_settle_s = 0.100;     ///< wait before the bias samples are taken (arm at rest)
  double transit_speed_m_s =
      0.100;  ///< straight-line moves in free space (rise, transit, descend, retreat)
  double transit_accel_m_s2 = 0.500;  ///< their acceleration limit

  // --- approach ---
  double approach_step_m = 0.0005;         ///< stepwise approach increment
  double approach_speed_m_s = 0.015;       ///< continuous approach speed
  double approach_max_distance_m = 0.150;  ///< give up past this without contact
  int max_acquire_moves = 40;              ///< acquire: moves allowed to bring |F| into the band

  // --- tracing ---
  double step_m = 0.001;      ///< Δr: tangential step (stepwise) / point spacing (continuous)
  double dx_min_m = 0.00002;  ///< smallest move the arm resolves (eq. 7)
  /// Effective contact stiffness for the eq. 7 check, N/m; <= 0 means derive it from the arm's
  /// compliance and the probe stiffness (the stiffest direction over the work area).
  double contact_stiffness_n_per_m = 0.0;
  double tangential_speed_m_s =
      0.060;  ///< continuous mode speed along the contour (peak; corners slow it)
  double force_gain_m_per_s_n = 0.003;  ///< continuous: normal speed per newton of force error
  double force_integral_gain_m_per_s2_n = 0.015;  ///< continuous: integral term of the force loop
  /// Continuous: when the force is above f_touch and, predicted this far ahead from its rate of
  /// rise, above the band (a wall ahead, a concave corner), the walk slows and backs off early, s.
  /// 0 = no look-ahead. Keep it short: stick-slip ripple has steep but brief rises.
  double force_lookahead_s = 0.010;
  double settle_time_s = 0.050;  ///< stepwise: wait after a move completes before reading force (a
                                 ///< compliant arm rings after a stop)
  /// continuous: a force below f_contact_min for less than this is a bounce, not a lost
  /// contact: the force loop keeps pushing toward the part along the last normal at reduced
  /// speed; only a longer loss starts the bisection recovery.
  double lost_contact_delay_s = 0.020;
  double move_timeout_s = 2.0;     ///< stepwise: a move that does not complete in this is a fault
  double step_speed_m_s = 0.010;   ///< stepwise: speed limit of each small move in contact
  double step_accel_m_s2 = 0.250;  ///< stepwise: acceleration limit of each small move
  /// A move is complete when every measured joint is within this of its set-point.
  double move_tolerance_rad = 0.00005;
  int force_read_samples = 4;            ///< stepwise: fresh samples averaged after settling
  double tangential_accel_m_s2 = 0.300;  ///< continuous: limit on speeding up along the contour
  double normal_speed_max_m_s = 0.060;   ///< continuous: clamp of the force loop's normal speed
  /// Continuous: turn rate of the normal allowed at full speed (corners, curves); when the
  /// normal turns faster the tangential speed is scaled down so it turns at this rate.
  double corner_turn_rate_rad_s = 8.0;
  /// Continuous: for start_settle_s after the trace begins (the speed and the force loop still
  /// building up from the acquire's standstill) no point while the normal turns more than
  /// record_curvature_max_per_m per metre of tangential path: the tip rolling slowly round a
  /// vertex turns it 1/tip_radius, under the turn rate bound, and the force's direction there is
  /// not the surface's.
  double start_settle_s = 0.5;
  double record_curvature_max_per_m = 250.0;
  double min_speed_scale = 0.10;  ///< continuous: lowest tangential speed share (far from f_touch)
  double friction_window_m = 0.004;  ///< friction estimate: chord length of recent points
  double friction_filter = 0.15;     ///< friction estimate: low-pass weight per point (0..1]
  double retreat_backoff_m = 0.004;  ///< retreat: back off this far (plus the deflection) along -n
  int max_bisections = 6;            ///< lost-contact halvings before the fault
  bool estimate_friction = true;     ///< estimate the friction tilt online and remove it
  double friction_mu_max = 0.8;      ///< clamp of the friction estimate

  // --- faults of the cell ---
  /// A joint whose set-point leads its measured (motor-side) position by more than this while
  /// the tracker moves the arm has stalled (a motor at its torque limit against a wall, a seized
  /// gear): jam fault naming the joint. Checked only while moving in contact (approach, acquire,
  /// trace, replay descent and follow). Default: 6x the largest lag measured there on the ODE
  /// cell's feed-forward servo (3.2 mrad, continuous trace) and 10x an 8 ms first-order servo's
  /// (1.9 mrad); 8 ms of lag even at the transit speed (about 1 rad/s) stays below it.
  double following_error_max_rad = 0.020;
  /// Part moved: the compensated tip centre advanced into the part by more than this over about
  /// twice this much path (a fixed part lets the tip slide along it, never into it), m; never
  /// less than step_m. 1.5 mm: the sample and unseen parts reach at most about 1 mm at a corner.
  double part_moved_advance_m = 0.0015;

  // --- closure ---
  double stop_radius_m = 0.003;  ///< stop circle around the first contact point
  double stop_arm_distance_m =
      0.010;  ///< the circle arms once the probe was this far from the start

  // --- limits ---
  int max_points = 50000;
  double max_path_length_m = 3.0;
  double max_duration_s = 900.0;
  double sensor_stale_s = 0.050;  ///< no new force sample for this long: sensor fault
  /// Frozen readings: new samples keep coming but repeat one value to the last bit (a hung
  /// converter or firmware behind a link that repeats its last frame). Where contact is expected
  /// (acquire, trace, a touch's loading, a replay's follow) and the reading says contact
  /// (|F| > f_contact_min), a reading unchanged for longer than this, over at least 10 samples,
  /// while the tip moved more than sensor_frozen_travel_m is a sensor fault (kSensorStale). Out
  /// of contact or standing still a noise-free sensor may repeat its value, so neither counts;
  /// sliding along a straight wall at a steady force a noise-free sensor quantised to 0.01 N
  /// repeated it for up to 0.12 s on the ODE cell (stepwise: a whole 1 mm step), so 0.3 s keeps
  /// 2.5x that: 150 samples at the simulator's 500 Hz, 30 at the FT 300's 100 Hz. At most 1 s
  /// (the walk is blind meanwhile).
  double sensor_frozen_s = 0.300;
  /// The tip travel (FK of the encoders) the frozen test needs within the unchanged run, m.
  double sensor_frozen_travel_m = 0.0005;
  /// A tick that comes later than this after the one before (the controller was not scheduled,
  /// or the machine was frozen) moves the set-point as if it came this late: the trace pauses
  /// for the stall instead of jumping ahead of its force feedback in one step. At least the
  /// tracker's period; 4 ms is four 1 kHz ticks.
  double motion_dt_max_s = 0.004;

  // --- impact reflex (continuous trace) ---
  // A fresh |F| above f_jam in the continuous trace is first taken for an impact (the links'
  // momentum carrying the tip into a wall after a corner) and met by a reflex: the set-point
  // steps back along the force from where the motors are, the tangential motion stops, and the
  // trace goes on slowly once |F| is back in the band.
  /// After a reflex |F| may stay above f_jam this long; still above it then it must be falling
  /// (below 85 % of its peak since the reflex) and below f_jam within 3x this, else a jam.
  double impact_hold_s = 0.05;
  /// The step back: compliance along the force x (|F| - f_touch), within these.
  double impact_backoff_min_m = 0.0002;
  double impact_backoff_max_m = 0.002;
  /// Reflexes allowed in one trace (0: every force above f_jam is a jam at once).
  int impact_reflex_max = 20;

  // --- force drift ---
  /// At every lift-off (the end of a trace or replay, risen clear after the retreat) the bias
  /// is averaged again for this long; the change since the start is the trace's drift. 0.2 s:
  /// 100 samples at 500 Hz, the mean within sigma/10 of the bias.
  double liftoff_bias_s = 0.2;
  /// While approaching the part (the search's lines included) the probe is in free space until
  /// contact: the table then reads its bias alone, and the bias follows it with this time
  /// constant (samples within half the contact margin of the bias only), so a drifting sensor
  /// neither makes a false contact nor hides a real one on a long search. 0: off.
  double bias_track_tau_s = 0.5;

  /// Band lower edge in effect (resolves the default).
  [[nodiscard]] double band_min_n() const noexcept {
    return f_band_min_n < 0.0 ? 0.5 * (f_touch_n + f_contact_min_n) : f_band_min_n;
  }
};

/// One problem found by validate(): which parameter, and what to do.
struct ParamIssue {
  std::string parameter;  ///< e.g. "f_band_max_n"
  std::string message;    ///< what is wrong, with the values, and the fix
};

/// Checks a parameter set for consistency with itself and with the arm.
/// Empty result: the set is usable.
std::vector<ParamIssue> validate(const TrackerParams& p, const Kinematics& arm);

/// Checks the contact threshold against a measured noise level: f_contact_min must exceed
/// noise_k_sigma * sigma. Empty result: fine.
std::vector<ParamIssue> validate_noise(const TrackerParams& p, double noise_sigma_n);

/// validate() and throw std::invalid_argument listing every issue, one per line.
void validate_or_throw(const TrackerParams& p, const Kinematics& arm);

/// Effective contact stiffness used by the eq. 7 check (N/m).
double effective_stiffness_n_per_m(const TrackerParams& p, const Kinematics& arm);

}  // namespace contourd::tracker
