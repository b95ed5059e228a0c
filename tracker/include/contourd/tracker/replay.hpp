#pragma once
/// @file
/// Replay of a stored contour: a joint-space trajectory with a velocity- and
/// acceleration-limited time law along the tip path, in one of three modes: the stored joints as
/// they are, the free-space path at a clearance, or the path in contact holding a force while
/// recording what it measures.

#include <cstdint>
#include <vector>

#include "contourd/tracker/contour.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "contourd/tracker/params.hpp"

namespace contourd::tracker {

enum class ReplayMode : std::uint8_t {
  kJoints,   ///< the recorded joint positions as they are (the paper's replay)
  kPath,     ///< the compensated path at a clearance, in free space
  kContact,  ///< the path as feed-forward, a force loop holding the process force, recording
};

/// Input shaper kinds: none, zero vibration (2 impulses over half a period of the mode), zero
/// vibration and derivative (3 impulses over a period; insensitive to a mode some 20 % off).
enum class ShaperKind : std::uint8_t { kNone, kZv, kZvd };

/// Path mode: what keeps a fast replay from swinging the compliant links into the part.
struct ShapingOptions {
  /// Shaper on the time law along the path (the path itself is kept), tuned to each of the
  /// `modes` lowest link modes of the arm model at the path's start, in cascade. None by
  /// default: on the simulated cell a shaped law passes corners faster than planned and comes
  /// no nearer its path (docs/replay.md).
  ShaperKind kind = ShaperKind::kNone;
  int modes = 2;
  /// > 0: shape this one mode instead (a tap test's frequency on the real cell), Hz, with
  /// `damping_ratio`.
  double frequency_hz = 0.0;
  double damping_ratio = 0.05;
  /// Motors ahead of the links by the springs' bend under the planned acceleration
  /// (K^-1 M(q) qdd): shaping cancels the ringing, this the lag.
  bool deflection_feed_forward = true;
};

/// Contact mode: the force held, the speed planning and the approach.
struct ContactOptions {
  double process_force_n = 3.0;  ///< held along the planned normal
  /// Half-width of the force band the replay counts as "in force"; points are recorded inside
  /// it, and the speed slows as the error nears it.
  double band_half_width_n = 1.5;
  double f_contact_min_n = 0.5;  ///< below this the contact is lost
  double max_speed_m_s = 0.20;   ///< tip speed limit along the path in contact
  /// Centripetal acceleration limit in contact. The compliant arm bends under acceleration; in
  /// contact the bend along the normal is a force error.
  double max_accel_m_s2 = 0.8;
  /// Tangential acceleration limit in contact, within an ellipse with the centripetal one (on a
  /// curve what the centripetal part leaves: a_t <= this * sqrt(1 - (a_n / max_accel)^2)). The
  /// bend of speeding up or braking is mostly along the path, so it may be higher; measured on
  /// the simulated cell: 1.0 m/s^2 keeps the sample parts' force band and RMS, 1.6 lost the
  /// disc's contact.
  double max_tangential_accel_m_s2 = 1.0;
  /// Force-limited speed: a path of curvature k followed with a lag of `lag_s` cuts (or
  /// overshoots) it by about k (v lag_s)^2 / 2 along the normal, which the contact stiffness
  /// turns into a force error; the speed is held where that error stays below
  /// `force_error_share` of the band half-width.
  double lag_s = 0.012;
  double force_error_share = 0.5;
  /// Contact stiffness along the normal for the force-limited term, N/m (0: from the arm's
  /// compliance at the start; set by plan_replay).
  double contact_stiffness_n_per_m = 0.0;
  /// Descend this far outside the start point. A located pose is good to about 0.1 mm, so the
  /// gap only has to clear the descent; the search below covers a surface that is not there.
  double approach_standoff_m = 0.002;
  /// Move in along the normal at the fast speed until `approach_slow_m` before the expected
  /// surface, then at the approach speed (contact is met at that speed, within the search): a
  /// part up to that much nearer than planned (a located pose's error, the reference's own) is
  /// still met at the slow speed, the touch speed of a guarded touch.
  double approach_fast_speed_m_s = 0.030;
  double approach_slow_m = 0.0010;
  double approach_speed_m_s = 0.012;
  /// After the contact the force loop's reference rises from the contact force to the process
  /// force at this rate (a load along the normal before the walk starts, not a step).
  double load_rate_n_per_s = 60.0;
  /// Force limiter: above the band the normal loop backs off at least this fast per newton of
  /// excess (m/s per N), so a force that jumps (a landing, a feature) falls back before the
  /// abort bound; only a force that rises through it anyway is the `replay_force` fault.
  double limit_gain_m_per_s_n = 0.010;
  /// Unplanned feature: when |F| rises `feature_above_band_n` above the band while the walk is
  /// faster than `feature_speed_m_s`, the arm's deflection lags the force (the links are
  /// accelerated along the normal) and the compliance compensation reads the feature wrong
  /// (measured: a 0.5 mm bump crossed at 0.2 m/s read 0.69 mm high). The walk then stops
  /// (`feature_brake_factor` times the acceleration limit: nothing is recorded meanwhile), goes
  /// back to `feature_back_m` before the point where the force rose, and passes the stretch again
  /// at `feature_speed_m_s`, recording it there, until the force has stayed in the band for
  /// `feature_clear_m` of path.
  double feature_above_band_n = 0.75;
  double feature_speed_m_s = 0.040;
  double feature_brake_factor = 2.0;
  double feature_back_m = 0.0025;
  double feature_clear_m = 0.002;
  double search_m = 0.004;  ///< travel beyond the expected surface before a miss
  /// Fresh force samples in a row above f_contact_min that make a contact (one alone can be the
  /// arm still ringing from the descent).
  int contact_samples = 2;
  double point_spacing_m = 0.001;  ///< one recorded point per this much compensated path
  /// Points are recorded while |F| is within [f_contact_min_n, process_force_n + this]: the
  /// compensation (C F) holds above the band too, and a feature the plan does not know (a bump)
  /// pushes the force out of the band for a moment; skipping those points would cut it off.
  double record_above_n = 4.0;
  /// Braking when the force error grows: the walk's rate may fall this many times faster than
  /// the acceleration limit lets it rise (the tangential bend of a stop is along the surface,
  /// not into it).
  double brake_factor = 2.0;
  /// Force loop on the normal offset (the continuous trace's PI), m/s per N and m/s^2 per N.
  double force_gain_m_per_s_n = 0.003;
  double force_integral_gain_m_per_s2_n = 0.015;
  double normal_speed_max_m_s = 0.060;
  /// Lowest share of the planned speed when the force error is at the band edge (and while the
  /// contact is lost the walk crawls at this share while the loop searches along the normal).
  double min_speed_share = 0.05;
  /// Force errors below this share of the band half-width keep the full planned speed (the
  /// noise and the loop's ripple do not slow the walk); above it the share falls as 1 - x^2.
  double full_speed_share_of_band = 0.4;
  Direction direction = Direction::kCw;  ///< walking direction (set by plan_replay)
};

struct ReplayOptions {
  ReplayMode mode = ReplayMode::kPath;
  double speed_scale = 1.0;      ///< multiplies the speed limit (0 < s <= 1)
  double normal_offset_m = 0.0;  ///< tool radius: offset of the path away from the part
  /// Gap kept between the probe tip and the recorded outline on top of the offsets. A rigid part
  /// turns any outline error into force (about 0.1 N per micrometre of overlap on the
  /// simulated part), so a replay that must not push keeps this margin. Contact mode: none.
  double clearance_m = 0.0005;
  double max_speed_m_s = 0.25;  ///< tip speed limit along the path
  /// Joints mode: tip acceleration limit, tangential and centripetal together. The arm is
  /// compliant: accelerating it bends its joint springs, and on the simulated default arm
  /// 1-2 m/s^2 moved the tip by ~1 mm, into the part at corners; 0.5 m/s^2 kept every replay of
  /// the sample parts clear.
  double max_accel_m_s2 = 0.5;
  /// Path mode: centripetal acceleration limit. The shaper delays the time law along the path,
  /// not the path, so a corner's rise of centripetal acceleration is not shaped; its bend is fed
  /// forward. Measured on the simulated cell (tests/sim/test_sim_replay.cpp): above 2 m/s^2 the
  /// sample parts' replays are no faster (the joints' limits bind) and still clear of the part.
  double max_normal_accel_m_s2 = 2.0;
  /// Path mode: tangential acceleration limit (within the total of it and the centripetal one).
  /// Its bend is fed forward and its ringing shaped (`shaping`).
  double max_tangential_accel_m_s2 = 3.0;
  /// Path mode: joint acceleration limit (the servos' own, with margin), rad/s^2; the joint
  /// speed limits are the arm's.
  double max_joint_accel_rad_s2 = 6.0;
  ShapingOptions shaping;
  /// The replay's own moves in free space: the transit at the safe height, the descent beside
  /// the start (contact and joints modes: the approach's stand-off off the surface; path mode:
  /// onto its first sample, a clearance off the part) and, after a contact replay's path, the
  /// retreat's back-off and rise. Measured on the simulated cells (contour-sim replay), the
  /// links' ringing at 1 m/s^2 kept the true tip 0.19 mm or more off the part's side while
  /// descending, where the path itself comes within 0.02 mm. The trace's transit limits
  /// (TrackerParams::transit_*, slower) keep the other moves next to the part: the first rise
  /// (from wherever the arm is), path mode's rise at the end of the path (at 1 m/s^2 the tip
  /// swung 0.33-0.61 mm about the path's end while rising, twice the transit's), and a fault's
  /// back-off.
  double free_speed_m_s = 0.20;
  double free_accel_m_s2 = 1.0;
  double tracing_height_m = 0.010;  ///< tip-centre height of the path
  double tip_radius_m = 0.002;      ///< probe tip radius (the path keeps the tip just touching)
  double f_abort_n = 10.0;          ///< replay stops with a fault above this force
  ContactOptions contact;           ///< contact mode only
};

/// A sampled trajectory, one set-point per tracker period.
struct ReplayPlan {
  ReplayMode mode = ReplayMode::kPath;
  double period_s = 0.001;
  std::vector<JointVector> q_rad;  ///< set-points, first = approach-free start on the path
  std::vector<Vec2> p_tip_m;       ///< tip centre of each set-point (for monitoring)
  /// Contact mode: the planned inward normal at each sample (unit), along which the force loop
  /// offsets the set-point; and the planned speed (m/s).
  std::vector<Vec2> n_in;
  std::vector<double> v_m_s;
  /// Where the tip descends to tracing height before it joins the path (xy, table frame): the
  /// first sample in path mode, beside it (outside the part) in the joints and contact modes.
  Vec2 descend_m;
  double duration_s = 0.0;  ///< of the path alone (contact: at the planned speed)
  double path_length_m = 0.0;
  double f_abort_n = 10.0;
  double tracing_height_m = 0.010;
  double free_speed_m_s = 0.20;  ///< the free-space moves' limits (ReplayOptions)
  double free_accel_m_s2 = 1.0;
  ContactOptions contact;  ///< contact mode: as planned (stiffness and direction resolved)
};

/// The options a replay of a contour traced with `trace` takes from that trace: its tracing
/// height, the probe's `tip_radius_m`, the jam force as the abort force and, for contact mode,
/// the trace's force band (its tracing force as the process force, the band's upper half-width,
/// the contact threshold, the point spacing). The rest keeps the defaults; a caller caps them by
/// its safety envelope.
ReplayOptions replay_options_for(const TrackerParams& trace, double tip_radius_m, ReplayMode mode);

/// Makes a plan from recorded points (compensated positions and inward normals; in the table
/// frame of the part to replay on: a located part's points are moved by its pose first).
/// @throws std::invalid_argument if there are fewer than 3 points, an option is out of range,
/// or a path point is unreachable (naming the point's seq).
ReplayPlan plan_replay(const std::vector<ContourPoint>& points, const Kinematics& arm,
                       const ReplayOptions& options, double period_s);

/// The speed planning along a closed path of nodes `ds_m` apart with curvature `kappa_per_m`
/// (one entry per node): the speed limit, the curvature (centripetal `a_max` and, if
/// `contact` is given, the force-limited term), then forward and backward acceleration passes
/// from rest to rest, the tangential acceleration within `a_tangential_m_s2` (<= 0: `a_max`)
/// times sqrt(1 - (a_n / a_max)^2). Returns m+1 node speeds (the last is node 0 again, at rest).
std::vector<double> plan_speeds(const std::vector<double>& kappa_per_m, double ds_m,
                                double v_max_m_s, double a_max_m_s2,
                                const ContactOptions* contact = nullptr,
                                double a_tangential_m_s2 = 0.0);

/// The force-limited speed at curvature `kappa_per_m` (infinite on a straight).
double force_limited_speed_m_s(double kappa_per_m, const ContactOptions& contact) noexcept;

}  // namespace contourd::tracker
