#pragma once
// An analytic (no ODE) model of the cell for closed-loop tracker tests: a position-servoed arm
// with Cartesian compliance, a spherical probe tip in spring contact with an extruded polygon,
// Coulomb friction (stick/slip), and a force table with bias, seeded Gaussian noise and a fixed
// sample rate. Quasi-static: the tip is where the compliant arm and the contact springs balance.

#include <array>
#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "contourd/tracker/kinematics.hpp"
#include "contourd/tracker/tracker.hpp"
#include "contourd/tracker/wording.hpp"

namespace contourd::test {

using tracker::JointVector;
using tracker::Vec2;
using tracker::Vec3;

struct AnalyticCellOptions {
  double contact_stiffness_n_per_m = 2.0e5;  ///< normal spring of the tip against a wall (200 N/mm)
  double tangential_stiffness_n_per_m = 2.0e5;  ///< stick spring of the friction contact
  double mu = 0.0;                              ///< Coulomb friction coefficient
  double noise_sigma_n = 0.05;                  ///< per-axis force noise (the ODE cell's figure)
  Vec2 bias_n{0.35, -0.20};                     ///< table bias (part weight, offsets)
  double sample_period_s = 0.002;               ///< force table rate (500 Hz)
  double servo_time_constant_s = 0.008;         ///< motor side: first-order lag to the set-point
  double velocity_scale = 1.0;                  ///< multiplies the joints' velocity limits
  /// > 0: the motor side is a second-order servo of this natural frequency (it rings after a
  /// stop, like a compliant arm) instead of the first-order lag.
  double servo_natural_hz = 0.0;
  double servo_damping_ratio = 0.3;
  double compliance_scale = 1.0;  ///< the true compliance relative to the model's
  std::uint64_t seed = 1;
};

/// Truth and fault injection for one cell.
class AnalyticCell {
 public:
  AnalyticCell(const tracker::Kinematics& arm, std::vector<Vec2> outline_ccw_m, double height_m,
               AnalyticCellOptions options = {});

  /// Puts the arm (motor side) at q, at rest, time 0.
  void reset(const JointVector& q);
  /// Advances the cell by dt under the joint set-point.
  void step(double dt_s, const JointVector& q_cmd, bool command_valid);
  /// What the tracker reads now.
  [[nodiscard]] tracker::TrackerInput input() const;

  [[nodiscard]] double time_s() const { return t_s_; }
  [[nodiscard]] Vec3 tip_m() const { return tip_; }  ///< true tip centre
  [[nodiscard]] Vec2 force_on_probe_n() const { return f_probe_; }
  [[nodiscard]] bool in_contact() const { return in_contact_; }
  [[nodiscard]] bool collided() const { return collided_; }  ///< tip centre ever inside the part
  [[nodiscard]] const std::vector<Vec2>& outline() const { return outline_; }
  [[nodiscard]] double signed_distance_m(Vec2 p) const;  ///< to the outline, + outside
  [[nodiscard]] const JointVector& q_motor() const { return q_motor_; }
  [[nodiscard]] bool part_present() const { return present_; }

  // Fault injection.
  void remove_part() { present_ = false; }
  void freeze_sensor(bool frozen) { frozen_ = frozen; }
  /// New samples keep coming (seq and time advance) but repeat the last value (a hung converter).
  void repeat_sensor(bool on) { repeat_ = on; }
  /// The sensor's driver in fault (its link lost) while `on`: no new samples, the last one kept
  /// as it was (valid), and the input says the device is in fault.
  void sensor_device_fault(bool on) { device_fault_ = on; }
  /// Adds `f_table_n` to the table reading for `duration_s` from now.
  void add_spike(Vec2 f_table_n, double duration_s) {
    spike_ = f_table_n;
    spike_until_ = t_s_ + duration_s;
  }
  void set_arm_ok(bool ok) { arm_ok_ = ok; }
  /// Joint `i`'s motor stops following its set-point (a stall) while `on`.
  void stall_joint(std::size_t i, bool on) { stalled_[i] = on; }
  /// The table's bias from now on (a drifting sensor).
  void set_bias(Vec2 bias_n) { opt_.bias_n = bias_n; }
  [[nodiscard]] Vec2 bias_n() const { return opt_.bias_n; }
  /// Moves the part by `d_m` (a push, a knock) at once.
  void shift_part(Vec2 d_m);
  /// The part is held by friction only: pushed harder than `f_slide_n` it slides along the
  /// force on it (without turning) until the contact force is back at `f_slide_n`.
  /// <= 0: clamped (the default).
  void set_sliding(double f_slide_n) { f_slide_n_ = f_slide_n; }
  /// How far the part has moved since construction.
  [[nodiscard]] Vec2 part_shift_m() const { return part_shift_m_; }

 private:
  struct Contact {
    Vec2 n;      // unit, out of the part toward the tip centre
    double gap;  // distance of the tip centre from the feature (signed for faces)
    bool vertex;
  };
  struct Eval {
    int nc = 0;
    Vec2 f, f_n, t;
    double n_sum = 0.0;
    double jxx = 0.0, jxy = 0.0, jyy = 0.0;
    bool slipping = false;
  };
  int find_contacts(Vec2 p, Contact* out, int max) const;
  [[nodiscard]] Eval evaluate(Vec2 p) const;
  void solve_tip(Vec2 p0, const tracker::Mat2& c);

  const tracker::Kinematics& arm_;
  std::vector<Vec2> outline_;
  double height_m_;
  AnalyticCellOptions opt_;
  double r_tip_;

  double t_s_ = 0.0;
  JointVector q_motor_;
  JointVector qd_motor_;
  Vec3 tip_;
  Vec2 f_probe_;
  bool in_contact_ = false;
  bool collided_ = false;
  bool present_ = true;
  bool frozen_ = false;
  bool repeat_ = false;
  bool device_fault_ = false;
  bool arm_ok_ = true;
  std::array<bool, tracker::kMaxJoints> stalled_{};
  double f_slide_n_ = 0.0;
  Vec2 part_shift_m_;
  bool anchored_ = false;
  int contacts_prev_ = 0;
  Vec2 f_fric_prev_;
  Vec2 anchor_;
  Vec2 spike_;
  double spike_until_ = -1.0;

  // Table.
  std::mt19937_64 rng_;
  std::normal_distribution<double> noise_{0.0, 1.0};
  double next_sample_t_ = 0.0;
  tracker::ForceSample sample_;
};

/// A closed-loop run of the tracker against the cell, lock-step at 1 kHz.
struct RunStats {
  std::vector<tracker::ContourPoint> points;
  std::vector<std::string> messages;  ///< every transition message, "phase: message"
  tracker::Phase phase = tracker::Phase::kIdle;
  tracker::FaultCode fault = tracker::FaultCode::kNone;
  bool closed = false;
  double t_end_s = 0.0;
  double approach_time_s = 0.0;
  double tracing_time_s = 0.0;
  double path_length_m = 0.0;
  std::size_t trace_samples = 0;  ///< force samples while in kTrace and in contact
  std::size_t trace_samples_in_band = 0;
  double max_force_n = 0.0;     ///< largest true contact force while tracing
  Vec3 tip_at_fault_m;          ///< true tip when the fault (or closure) was raised
  double gap_at_fault_m = 0.0;  ///< tip centre's distance from the outline then
  Vec3 tip_end_m;               ///< true tip at the end
  double gap_end_m = 0.0;
  bool collided = false;
  double mu_estimate = 0.0;
};

/// Runs until done/fault/idle or t_max. `on_tick` (optional) runs after each cell step with the
/// tracker output, e.g. to inject faults.
template <typename OnTick>
RunStats run_closed_loop(tracker::Tracker& tr, AnalyticCell& cell, double t_max_s,
                         OnTick&& on_tick);
RunStats run_closed_loop(tracker::Tracker& tr, AnalyticCell& cell, double t_max_s);

/// Loads a sample part from sim/parts/<name>.json (the table-frame outline and height).
struct PartShape {
  std::string name;
  std::vector<Vec2> outline_m;
  double height_m = 0.025;
};
PartShape load_shape(const std::string& name);
PartShape shape_at(const PartShape& s, Vec2 offset_m);

/// RMS and max distance of points to the outline.
struct Errors {
  double rms_m = 0.0, max_m = 0.0, mean_signed_m = 0.0;
};
Errors errors_of(const AnalyticCell& cell, const std::vector<Vec2>& pts);
std::vector<Vec2> compensated(const std::vector<tracker::ContourPoint>& pts);
std::vector<Vec2> raw(const std::vector<tracker::ContourPoint>& pts);

/// One closed-loop trace of a sample part, scored.
struct Scenario {
  std::string shape = "square-60";
  tracker::Mode mode = tracker::Mode::kContinuous;
  tracker::Direction direction = tracker::Direction::kCw;
  tracker::TraceRequest request;
  Vec2 part_offset_m;  ///< moves the part from its file pose
  AnalyticCellOptions cell;
  double t_max_s = 600.0;
};
struct ScenarioResult {
  RunStats stats;
  Errors comp, raw;
  double band_share = 0.0;      ///< share of trace force samples inside the band
  double mean_speed_m_s = 0.0;  ///< path length / time in kTrace
};
/// Default parameters for the closed-loop tests (the library defaults, mode and direction set).
tracker::TrackerParams scenario_params(const Scenario& s);
ScenarioResult run_scenario(const tracker::Kinematics& arm, const tracker::TrackerParams& p,
                            const Scenario& s);
const char* mode_name(tracker::Mode m);
const char* direction_name(tracker::Direction d);

// ---------------------------------------------------------------------------------------------
template <typename OnTick>
RunStats run_closed_loop(tracker::Tracker& tr, AnalyticCell& cell, double t_max_s,
                         OnTick&& on_tick) {
  using tracker::Phase;
  RunStats st;
  tracker::TrackerOutput out;
  const double dt = 0.001;
  const double band_min = tr.params().band_min_n(), band_max = tr.params().f_band_max_n;
  std::uint64_t last_seq = 0;
  bool fault_seen = false;
  const double t0 = cell.time_s();
  while (cell.time_s() - t0 < t_max_s) {
    const tracker::TrackerInput in = cell.input();
    tr.step(in, out);
    if (out.transition)
      st.messages.push_back(std::string(tracker::to_string(out.phase)) + ": " +
                            tracker::word_transition(out.event));
    if (out.point_recorded) st.points.push_back(out.point);
    if ((out.fault != tracker::FaultCode::kNone || out.phase == Phase::kClosed) && !fault_seen) {
      fault_seen = true;
      st.tip_at_fault_m = cell.tip_m();
      st.gap_at_fault_m = cell.signed_distance_m(cell.tip_m().xy());
    }
    if (out.phase == Phase::kTrace && in.force.seq != last_seq) {
      const double f = cell.force_on_probe_n().norm();
      if (cell.in_contact()) {
        ++st.trace_samples;
        if (f > band_min && f < band_max) ++st.trace_samples_in_band;
      }
      st.max_force_n = std::max(st.max_force_n, f);
    }
    last_seq = in.force.seq;
    cell.step(dt, out.q_cmd_rad, out.command_valid);
    on_tick(out);
    if (out.phase == Phase::kDone || out.phase == Phase::kFault || out.phase == Phase::kIdle) break;
  }
  st.phase = out.phase;
  st.fault = out.fault;
  st.closed = out.closed;
  st.t_end_s = out.trace_time_s;
  st.approach_time_s = out.approach_time_s;
  st.tracing_time_s = out.tracing_time_s;
  st.path_length_m = out.path_length_m;
  st.tip_end_m = cell.tip_m();
  st.gap_end_m = cell.signed_distance_m(cell.tip_m().xy());
  st.collided = cell.collided();
  st.mu_estimate = out.friction_mu;
  return st;
}

}  // namespace contourd::test
