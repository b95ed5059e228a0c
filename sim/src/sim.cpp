// The ODE cell and its lock-step backend. Design notes: sim/README.md.
#include "contourd/sim/sim.hpp"

#include <ode/ode.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <mutex>
#include <numbers>
#include <random>
#include <stdexcept>
#include <string>
#include <system_error>
#include <utility>
#include <vector>

#include "contourd/arm_model/rigid_body.hpp"
#include "contourd/drivers/lifecycle_device.hpp"
#include "mesh.hpp"

namespace contourd::sim {
namespace {

using drivers::DeviceState;
using tracker::JointVector;

// --- rigid-body maths: the tracker's kinematics and URDF reader share contourd::rigid_body ---

using Rigid = rigid_body::Frame;
using rigid_body::to_vec3;

Eigen::Vector3d eig(Vec3 v) noexcept { return rigid_body::to_eigen(v); }
Vec3 vec3(const Eigen::Vector3d& v) noexcept { return to_vec3(v); }

Vec3 apply(const Rigid& f, Vec3 v) noexcept { return vec3(f * eig(v)); }

void to_ode(const Eigen::Matrix3d& r, dMatrix3 out) noexcept {
  for (int i = 0; i < 3; ++i) {
    out[4 * i + 0] = r(i, 0);
    out[4 * i + 1] = r(i, 1);
    out[4 * i + 2] = r(i, 2);
    out[4 * i + 3] = 0.0;
  }
}

Vec3 vec(const dReal* v) noexcept { return {v[0], v[1], v[2]}; }

// --- ODE per-process and per-thread set-up --------------------------------------------------

void ensure_ode_thread() noexcept {
  static std::once_flag once;
  std::call_once(once, [] { dInitODE2(0); });
  thread_local bool ready = false;
  if (!ready) {
    dAllocateODEDataForThread(dAllocateMaskAll);
    ready = true;
  }
}

// --- the servo on the motor side of one joint -----------------------------------------------

struct Servo {
  double pos_rad = 0.0, vel_rad_s = 0.0, target_rad = 0.0;
  /// Velocity feed-forward: the speed of a streamed set-point (0 for a jump or a held one).
  double target_vel_rad_s = 0.0;
  double vmax_rad_s = 1.0, amax_rad_s2 = 8.0;
  double lower_rad = -1e9, upper_rad = 1e9;
  std::uint64_t target_step = 0;  ///< physics step at which the set-point was last written

  /// A new set-point at physics step `step`. A stream of small changes is followed with
  /// velocity feed-forward (as a servo fed at the tracker's rate does); a change faster than the
  /// velocity limit is a jump and is reached through the acceleration-limited profile.
  void set_target(double q_rad, std::uint64_t step, double h) noexcept {
    const double dt = static_cast<double>(step - target_step) * h;
    const double v = dt > 0.0 ? (q_rad - target_rad) / dt : 0.0;
    target_vel_rad_s = (dt > 0.0 && dt <= 4.0 * h && std::abs(v) <= vmax_rad_s) ? v : 0.0;
    target_rad = q_rad;
    target_step = step;
  }
  void hold() noexcept {
    target_rad = pos_rad;
    target_vel_rad_s = 0.0;
  }

  /// One step: feed-forward plus a time-optimal (acceleration-limited) approach to the set-point,
  /// never faster than the velocity limit.
  void step(double h, std::uint64_t now_step, bool jammed) noexcept {
    if (jammed) {
      vel_rad_s = 0.0;
      return;
    }
    // A set-point not refreshed for a few ticks is held: no more feed-forward.
    if (now_step - target_step > 4) target_vel_rad_s = 0.0;
    const double e = target_rad - pos_rad;
    // Fastest approach from which the set-point can still be reached by braking at amax, and
    // never more than what covers the rest of the way in this step.
    double v_fb = std::min(std::sqrt(2.0 * amax_rad_s2 * std::abs(e)), std::abs(e) / h);
    v_fb = std::copysign(v_fb, e);
    const double v_des = std::clamp(target_vel_rad_s + v_fb, -vmax_rad_s, vmax_rad_s);
    const double dv = std::clamp(v_des - vel_rad_s, -amax_rad_s2 * h, amax_rad_s2 * h);
    vel_rad_s += dv;
    pos_rad += vel_rad_s * h;
    if (target_vel_rad_s == 0.0 && std::abs(target_rad - pos_rad) < 1e-12 &&
        std::abs(vel_rad_s) < amax_rad_s2 * h) {
      pos_rad = target_rad;
      vel_rad_s = 0.0;
    }
  }
};

// --- device lifecycle shared by the arm and the force table -----------------------------------

// configure() again is a no-op and a fault is left by reset() only.
constexpr drivers::LifecycleGuards kSimGuards{.configure_again_ok = true,
                                              .cleanup_refused_in_fault = true};

class Lifecycle final : public drivers::LifecycleDevice {
 public:
  explicit Lifecycle(std::string what)
      : LifecycleDevice(what + ": ", {}, kSimGuards), what_(std::move(what)) {}

  DeviceState state() const noexcept {
    return link_lost() ? DeviceState::kFault : LifecycleDevice::state.load();
  }
  bool active() const noexcept {
    return !link_lost() && LifecycleDevice::state.load() == DeviceState::kActive;
  }
  /// Fault hook: while on, the device is in fault; the fault stays latched until reset().
  void set_link_lost(bool on) {
    link_lost_.store(on);
    if (on) {
      LifecycleDevice::state.store(DeviceState::kFault);
      set_error(what_ + ": link lost (simulated)");
    }
  }
  bool link_lost() const noexcept { return link_lost_.load(); }

 private:
  std::error_code check_link() override {
    if (!link_lost()) return {};
    LifecycleDevice::state = DeviceState::kFault;
    set_error(what_ + ": link lost");
    return std::make_error_code(std::errc::io_error);
  }
  std::error_code on_configure() override { return {}; }
  std::error_code on_activate() override { return {}; }
  std::error_code on_deactivate() override { return {}; }
  void on_cleanup() override {}
  std::error_code on_reset(bool reactivate) override {
    if (link_lost()) return std::make_error_code(std::errc::io_error);
    LifecycleDevice::state = DeviceState::kInactive;
    // As the drivers do: a device that was active before its fault goes back to active.
    if (reactivate) return enter_active();
    return {};
  }

  std::string what_;
  std::atomic<bool> link_lost_{false};
};

class SimCell;

class SimArm final : public drivers::Arm {
 public:
  explicit SimArm(SimCell& cell) : cell_(cell), life_("sim arm") {}
  std::error_code configure() override { return life_.configure(); }
  std::error_code activate() override;
  std::error_code deactivate() override;
  std::error_code cleanup() override { return life_.cleanup(); }
  std::error_code reset() override;
  [[nodiscard]] DeviceState state() const noexcept override { return life_.state(); }
  [[nodiscard]] std::string last_error() const override { return life_.last_error(); }
  [[nodiscard]] std::size_t joint_count() const noexcept override;
  [[nodiscard]] bool read(drivers::JointState& out) noexcept override;
  [[nodiscard]] bool write(const drivers::JointCommand& cmd) noexcept override;
  Lifecycle& life() noexcept { return life_; }

 private:
  SimCell& cell_;
  Lifecycle life_;
};

class SimForce final : public drivers::ForceSensor {
 public:
  explicit SimForce(SimCell& cell) : cell_(cell), life_("sim force table") {}
  std::error_code configure() override { return life_.configure(); }
  std::error_code activate() override { return life_.activate(); }
  std::error_code deactivate() override { return life_.deactivate(); }
  std::error_code cleanup() override { return life_.cleanup(); }
  std::error_code reset() override { return life_.reset(); }
  [[nodiscard]] DeviceState state() const noexcept override { return life_.state(); }
  [[nodiscard]] std::string last_error() const override { return life_.last_error(); }
  [[nodiscard]] drivers::ForceFault force_fault() const override { return life_.force_fault(); }
  [[nodiscard]] bool read(drivers::ForceReading& out) noexcept override;
  Lifecycle& life() noexcept { return life_; }

 private:
  SimCell& cell_;
  Lifecycle life_;
};

class SimClock final : public drivers::Clock {
 public:
  [[nodiscard]] Duration now() const noexcept override { return drivers::from_seconds(now_s()); }
  /// The same in the simulator's own double seconds (its physics steps).
  [[nodiscard]] double now_s() const noexcept {
    return static_cast<double>(steps_.load(std::memory_order_relaxed)) * period_s_;
  }
  void set_period(double h) noexcept { period_s_ = h; }
  void tick() noexcept { steps_.fetch_add(1, std::memory_order_relaxed); }
  std::uint64_t steps() const noexcept { return steps_.load(std::memory_order_relaxed); }

 private:
  double period_s_ = 0.001;
  std::atomic<std::uint64_t> steps_{0};
};

constexpr int kMaxContacts = 16;  // asked of dCollide
constexpr int kMaxKept = 6;       // kept after merging by normal direction

// --- the cell ---------------------------------------------------------------------------------

class SimCell final : public SimBackend {
 public:
  explicit SimCell(const SimOptions& o);
  ~SimCell() override;
  SimCell(const SimCell&) = delete;
  SimCell& operator=(const SimCell&) = delete;

  drivers::Arm& arm() noexcept override { return arm_; }
  drivers::ForceSensor& force_sensor() noexcept override { return force_; }
  const drivers::Clock& clock() const noexcept override { return clock_; }
  std::string name() const override { return "sim"; }
  void advance(double dt_s) noexcept override;
  void prepare_thread() override;

  void set_force_dropout(bool on) noexcept override { dropout_.store(on); }
  void set_force_freeze(bool on) noexcept override { freeze_.store(on); }
  void inject_force_spike(Vec3 f_n, double duration_s) noexcept override {
    std::lock_guard lock(hook_mutex_);
    pending_spike_ = f_n;
    pending_spike_s_ = duration_s;
    spike_pending_ = true;
  }
  void move_part(double dx_m, double dy_m, double dtheta_rad) noexcept override {
    std::lock_guard lock(hook_mutex_);
    pending_move_.push_back({dx_m, dy_m, dtheta_rad, true});
  }
  void move_part_about_origin(double dx_m, double dy_m, double dtheta_rad) noexcept override {
    std::lock_guard lock(hook_mutex_);
    pending_move_.push_back({dx_m, dy_m, dtheta_rad, false});
  }
  void set_part_present(bool present) noexcept override { want_present_.store(present); }
  void place_part(const Part& part) override;
  void set_joint_jam(std::size_t index, bool on) noexcept override {
    if (index < jam_.size()) jam_[index].store(on);
  }
  void set_arm_link_lost(bool on) noexcept override {
    try {
      arm_.life().set_link_lost(on);
    } catch (...) {
    }
  }
  void set_force_link_lost(bool on) noexcept override {
    try {
      force_.life().set_link_lost(on);
    } catch (...) {
    }
  }

  Vec3 true_tip_position_m() const noexcept override { return vec(dBodyGetPosition(probe_)); }
  Part true_part() const override {
    Vec2 xy = pose_xy_m_;
    double theta = pose_theta_rad_;
    if (part_body_) body_part_pose(xy, theta);
    return with_pose(part_, xy, theta);
  }
  bool part_present() const noexcept override { return present_; }
  JointVector motor_angles_rad() const noexcept override {
    JointVector q;
    q.n = n_;
    for (std::size_t i = 0; i < n_; ++i) q[i] = servo_[i].pos_rad;
    return q;
  }
  JointVector link_angles_rad() const noexcept override {
    JointVector q;
    q.n = n_;
    for (std::size_t i = 0; i < n_; ++i) q[i] = dJointGetHingeAngle(hinge_[i]);
    return q;
  }
  Vec3 true_table_force_n() const noexcept override { return table_force_n_; }
  int contact_count() const noexcept override { return kept_; }
  double contact_depth_m() const noexcept override { return depth_m_; }
  std::uint64_t steps() const noexcept override { return clock_.steps(); }

  // For the devices.
  std::size_t joint_count() const noexcept { return n_; }
  void read_joints(drivers::JointState& out) const noexcept {
    out.count = n_;
    for (std::size_t i = 0; i < n_; ++i) {
      out.position_rad[i] = servo_[i].pos_rad;
      out.velocity_rad_s[i] = servo_[i].vel_rad_s;
    }
    out.t_s = clock_.now_s();
    out.seq = clock_.steps();
  }
  bool write_joints(const drivers::JointCommand& cmd) noexcept {
    if (cmd.count != n_) return false;
    for (std::size_t i = 0; i < n_; ++i)
      if (!std::isfinite(cmd.position_rad[i])) return false;
    hold_requested_.store(false);  // a command newer than the re-seed wins
    for (std::size_t i = 0; i < n_; ++i)
      servo_[i].set_target(
          std::clamp(cmd.position_rad[i], servo_[i].lower_rad, servo_[i].upper_rad), clock_.steps(),
          h_);
    return true;
  }
  /// Lifecycle thread: the motors hold where they are from the next advance() (re-seeding, so
  /// nothing jumps on activation).
  void request_hold() noexcept { hold_requested_.store(true); }
  bool latest_force(drivers::ForceReading& out) const noexcept {
    if (!have_sample_) return false;
    out = sample_;
    return true;
  }

 private:
  struct Move {
    double dx, dy, dth;
    bool about_centroid;  ///< else about the part frame's origin
  };
  /// A part given to place_part(), built on the caller's thread, waiting for apply_hooks().
  struct Incoming {
    Part part;
    std::vector<Mesh> meshes;  ///< one per solid; `data` points into them
    std::vector<dTriMeshDataID> data;
    double weight_n = 0.0;
    Incoming() = default;
    Incoming(const Incoming&) = delete;
    Incoming& operator=(const Incoming&) = delete;
    ~Incoming() {
      for (const dTriMeshDataID d : data) dGeomTriMeshDataDestroy(d);
    }
  };

  void build_arm(const tracker::ArmSpec& spec, const JointVector& q0);
  void place_arm(const JointVector& q);
  void build_table();
  void build_part();
  void attach_part();
  void destroy_part() noexcept;
  void enable_part(bool on) noexcept;
  void apply_part_pose() noexcept;
  void body_part_pose(Vec2& xy_m, double& theta_rad) const noexcept;
  void hold_part_on_table() noexcept;
  /// The link angle the motor-link spring rests at for motor angle `motor_rad`.
  double link_rest_rad(std::size_t i, double motor_rad) const noexcept {
    return zero_offset_rad_[i] == 0.0 ? motor_rad : motor_rad + zero_offset_rad_[i];
  }
  void apply_hooks() noexcept;
  void swap_in_part() noexcept;
  void touch_all_triangles() noexcept;
  void physics_step() noexcept;
  void collide() noexcept;
  void sample_force() noexcept;
  double noise(double sigma) noexcept { return sigma > 0.0 ? sigma * gauss_(rng_) : 0.0; }
  static double quantise(double v, double q) noexcept {
    return q > 0.0 ? q * std::round(v / q) : v;
  }

  SimOptions opt_;
  /// The arm as simulated: opt_.arm with the cell's deviations applied.
  tracker::ArmSpec true_arm_;
  std::size_t n_ = 0;
  double h_ = 0.001;

  // ODE objects
  dWorldID world_ = nullptr;
  dSpaceID space_ = nullptr;
  dJointGroupID contacts_ = nullptr;
  std::vector<dBodyID> links_;
  std::array<dJointID, tracker::kMaxJoints> hinge_{};
  dBodyID probe_ = nullptr;
  dJointID probe_joint_ = nullptr;
  dGeomID tip_geom_ = nullptr;
  dBodyID table_ = nullptr;
  dJointID table_joint_ = nullptr;
  dJointFeedback table_feedback_{};
  dGeomID table_geom_ = nullptr;
  // The part's solids: one mesh, collision data and geom each (same index as part_.solids).
  std::vector<dGeomID> part_geoms_;
  std::vector<dTriMeshDataID> mesh_data_;
  std::vector<Mesh> meshes_;
  std::array<dJointFeedback, kMaxKept> contact_feedback_{};

  // Joint model
  std::array<Servo, tracker::kMaxJoints> servo_{};
  std::array<double, tracker::kMaxJoints> damping_{};
  std::array<std::atomic<bool>, tracker::kMaxJoints> jam_{};
  // The cell's joint deviations (nominal: 0, 0, infinity).
  std::array<double, tracker::kMaxJoints> zero_offset_rad_{};
  std::array<double, tracker::kMaxJoints> half_backlash_rad_{};
  std::array<double, tracker::kMaxJoints> torque_limit_nm_{};

  // Part
  Part part_;
  Vec2 pose_xy_m_;
  double pose_theta_rad_ = 0.0;
  bool present_ = true;
  std::atomic<bool> want_present_{true};
  double part_weight_n_ = 0.0;
  // An unclamped part: its own body, held on the table by friction (LMotor: x, y friction and
  // z rigid; AMotor: tilt rigid and friction about z).
  dBodyID part_body_ = nullptr;
  dJointID part_slide_ = nullptr;
  dJointID part_turn_ = nullptr;
  dJointFeedback part_slide_feedback_{};
  Vec2 part_centroid_local_m_;  ///< the body's origin in the part frame
  double part_body_z_m_ = 0.0;  ///< the body's origin above the table (half the tallest solid)
  Vec2 part_slide_dir_{1.0, 0.0};

  // Force table sampling
  double sample_period_s_ = 0.002;
  std::uint64_t next_sample_step_ = 0;
  double sample_interval_steps_ = 2.0;
  double sample_phase_ = 0.0;
  std::mt19937_64 rng_;
  std::normal_distribution<double> gauss_{0.0, 1.0};
  // Force sensor deviations: off (not even evaluated) in a nominal cell. The random walk has its
  // own stream so the noise sequence is the same with and without it.
  bool force_deviates_ = false;
  std::mt19937_64 walk_rng_;
  std::normal_distribution<double> walk_gauss_{0.0, 1.0};
  double walk_step_n_ = 0.0;
  std::array<double, 3> walk_n_{};
  std::array<double, 6> lowpass_{};
  bool lowpass_primed_ = false;
  double lowpass_alpha_ = 1.0;
  drivers::ForceReading sample_{};
  bool have_sample_ = false;
  Vec3 table_force_n_;
  Vec3 table_torque_nm_;
  int kept_ = 0;
  double depth_m_ = 0.0;

  // Fault hooks
  std::atomic<bool> dropout_{false}, freeze_{false};
  std::atomic<bool> hold_requested_{false};
  std::mutex hook_mutex_;
  bool spike_pending_ = false;
  Vec3 pending_spike_;
  double pending_spike_s_ = 0.0;
  std::vector<Move> pending_move_;
  std::unique_ptr<Incoming> incoming_;         ///< under hook_mutex_
  std::atomic<bool> incoming_pending_{false};  ///< incoming_ set: presence waits for the swap
  Vec3 spike_n_;
  double spike_until_s_ = -1.0;

  double pending_s_ = 0.0;

  SimArm arm_{*this};
  SimForce force_{*this};
  SimClock clock_;
};

// --- devices ---------------------------------------------------------------------------------

std::error_code SimArm::activate() {
  const bool was_active = life_.active();
  const std::error_code ec = life_.activate();
  if (!ec && !was_active) cell_.request_hold();  // re-seed: nothing jumps
  return ec;
}
std::error_code SimArm::reset() {
  const bool was_active = life_.active();
  const std::error_code ec = life_.reset();
  if (!ec && !was_active && life_.active()) cell_.request_hold();  // back active: nothing jumps
  return ec;
}
std::error_code SimArm::deactivate() {
  cell_.request_hold();
  return life_.deactivate();
}
std::size_t SimArm::joint_count() const noexcept { return cell_.joint_count(); }
bool SimArm::read(drivers::JointState& out) noexcept {
  if (!life_.active()) {
    out.ok = false;
    return false;
  }
  cell_.read_joints(out);
  out.ok = true;
  return true;
}
bool SimArm::write(const drivers::JointCommand& cmd) noexcept {
  if (!life_.active()) return false;
  return cell_.write_joints(cmd);
}
bool SimForce::read(drivers::ForceReading& out) noexcept {
  if (!life_.active() || !cell_.latest_force(out)) {
    out.ok = false;
    return false;
  }
  out.ok = true;
  return true;
}

// --- construction ---------------------------------------------------------------------------

void check(bool ok, const std::string& option, const std::string& what) {
  if (!ok) throw std::invalid_argument("SimOptions." + option + ": " + what);
}

std::string got(double v) { return " (got " + std::to_string(v) + ")"; }

void check_finite(double v, const std::string& field) {
  check(std::isfinite(v), field, "must be a finite number" + got(v));
}
void check_finite(Vec3 v, const std::string& field) {
  check(std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z), field,
        "must be three finite numbers");
}
void check_scale(double v, const std::string& field) {
  check(std::isfinite(v) && v > 0.0, field, "must be a finite number > 0 (1 is nominal)" + got(v));
}

/// Refuses deviations the cell cannot simulate, naming the field.
void check_cell(const CellDeviations& c, const tracker::ArmSpec& arm) {
  const std::size_t n = arm.joints.size();
  check(c.joints.empty() || c.joints.size() == n, "cell.joints",
        "has " + std::to_string(c.joints.size()) + " entries, the arm " + std::to_string(n) +
            " joints (give one per joint, base first, or none)");
  for (std::size_t i = 0; i < c.joints.size(); ++i) {
    const JointDeviation& j = c.joints[i];
    const std::string f = "cell.joints[" + std::to_string(i) + "] (" + arm.joints[i].name + ").";
    check_scale(j.stiffness_scale, f + "stiffness_scale");
    check_finite(j.zero_offset_rad, f + "zero_offset_rad");
    check_finite(j.origin_error_m, f + "origin_error_m");
    check(std::isfinite(j.backlash_rad) && j.backlash_rad >= 0.0, f + "backlash_rad",
          "must be a finite number >= 0 (0 is nominal)" + got(j.backlash_rad));
    check(j.torque_limit_nm > 0.0, f + "torque_limit_nm",
          "must be > 0 (infinity is nominal: unlimited)" + got(j.torque_limit_nm));
  }
  check_scale(c.probe_stiffness_scale, "cell.probe_stiffness_scale");
  check_finite(c.tool_offset_error_m, "cell.tool_offset_error_m");
  check(std::isfinite(c.tip_radius_error_m) && arm.tip_radius_m + c.tip_radius_error_m > 0.0,
        "cell.tip_radius_error_m",
        "must be finite and leave the tip radius > 0 (configured " +
            std::to_string(arm.tip_radius_m) + " m)" + got(c.tip_radius_error_m));
  const ForceDeviation& f = c.force;
  for (std::size_t a = 0; a < 3; ++a) {
    const std::string axis = std::string("[") + "xyz"[a] + "]";
    check_scale(f.gain[a], "cell.force.gain" + axis);
    check_finite(f.bias_drift_n_per_s[a], "cell.force.bias_drift_n_per_s" + axis);
    check_finite(f.warmup_drift_n[a], "cell.force.warmup_drift_n" + axis);
  }
  check(std::isfinite(f.bias_walk_n_per_sqrt_s) && f.bias_walk_n_per_sqrt_s >= 0.0,
        "cell.force.bias_walk_n_per_sqrt_s",
        "must be a finite number >= 0" + got(f.bias_walk_n_per_sqrt_s));
  check(std::isfinite(f.warmup_tau_s) && f.warmup_tau_s > 0.0, "cell.force.warmup_tau_s",
        "must be a finite number > 0" + got(f.warmup_tau_s));
  check(std::isfinite(c.part.table_friction_mu) && c.part.table_friction_mu >= 0.0,
        "cell.part.table_friction_mu",
        "must be a finite number >= 0" + got(c.part.table_friction_mu));
}

/// The arm as the cell has it: the nominal description with the deviations applied. A nominal
/// deviation leaves every number untouched (x * 1 and no addition of zeros).
tracker::ArmSpec deviated_arm(const tracker::ArmSpec& nominal, const CellDeviations& c) {
  tracker::ArmSpec a = nominal;
  const Vec3 zero{};
  auto add = [&](Vec3& v, Vec3 e) {
    if (e.x != zero.x || e.y != zero.y || e.z != zero.z) v = v + e;
  };
  for (std::size_t i = 0; i < a.joints.size(); ++i) {
    const JointDeviation d = c.joint(i);
    a.joints[i].stiffness_nm_per_rad *= d.stiffness_scale;
    add(a.joints[i].origin_xyz_m, d.origin_error_m);
  }
  a.probe_stiffness_n_per_m *= c.probe_stiffness_scale;
  add(a.tool_offset_m, c.tool_offset_error_m);
  if (c.tip_radius_error_m != 0.0) a.tip_radius_m += c.tip_radius_error_m;
  return a;
}

bool force_deviates(const ForceDeviation& f) {
  for (std::size_t a = 0; a < 3; ++a)
    if (f.gain[a] != 1.0 || f.bias_drift_n_per_s[a] != 0.0 || f.warmup_drift_n[a] != 0.0)
      return true;
  return f.bias_walk_n_per_sqrt_s != 0.0;
}

/// The part's weight on the table (each solid's footprint x height x density x g), N.
double part_weight_n(const Part& part, const SimOptions& o) {
  double volume_m3 = 0.0;
  for (const Solid& s : part.solids) volume_m3 += signed_area(s.local_outline_m) * s.height_m;
  return o.part_density_kg_m3 * volume_m3 * o.gravity_m_s2;
}

/// The area centroid of all the part's footprints, in the part's frame.
Vec2 part_centroid_local(const Part& part) {
  double area_m2 = 0.0;
  Vec2 sum;
  for (const Solid& s : part.solids) {
    const double a = signed_area(s.local_outline_m);
    area_m2 += a;
    sum += centroid(s.local_outline_m) * a;
  }
  return area_m2 > 0.0 ? sum * (1.0 / area_m2) : centroid(part.local_outline_m);
}

/// `part` with its solids filled in (a part built by hand with one outline and no solids gets
/// that outline as its one solid), or the reason it cannot be simulated.
std::string complete_solids(Part& part) {
  if (part.local_outline_m.size() < 3 || part.outline_m.size() != part.local_outline_m.size())
    return "no outline (at least 3 vertices; build it with parse_part() or make_part())";
  if (!(part.height_m > 0.0)) return "height must be > 0";
  if (part.solids.empty()) {
    part.solids = {Solid{part.outline_m, part.local_outline_m, part.height_m}};
    return {};
  }
  for (std::size_t k = 0; k < part.solids.size(); ++k) {
    const Solid& s = part.solids[k];
    if (s.local_outline_m.size() < 3 || s.outline_m.size() != s.local_outline_m.size() ||
        !(s.height_m > 0.0))
      return "solid " + std::to_string(k) +
             " has no outline or height (build the part with parse_part() or "
             "make_part_from_solids())";
  }
  const Solid& first = part.solids[0];
  const auto same = [](const std::vector<Vec2>& a, const std::vector<Vec2>& b) {
    if (a.size() != b.size()) return false;
    for (std::size_t i = 0; i < a.size(); ++i)
      if (a[i].x != b[i].x || a[i].y != b[i].y) return false;
    return true;
  };
  if (!same(first.local_outline_m, part.local_outline_m) || first.height_m != part.height_m)
    return "outline or height differs from solids[0]'s (change a part with make_part(), "
           "make_part_from_solids() or with_pose(), which keep them the same)";
  return {};
}

/// ODE's collision data over `mesh`, which must outlive it.
dTriMeshDataID mesh_data(const Mesh& mesh) {
  const dTriMeshDataID data = dGeomTriMeshDataCreate();
  dGeomTriMeshDataBuildDouble(data, mesh.vertices.data(), 3 * sizeof(double),
                              static_cast<int>(mesh.vertices.size() / 3), mesh.indices.data(),
                              static_cast<int>(mesh.indices.size()), 3 * sizeof(dTriIndex));
  return data;
}

SimCell::SimCell(const SimOptions& o)
    : opt_(o), part_(o.part), rng_(o.seed), walk_rng_(o.seed ^ 0x9e3779b97f4a7c15ULL) {
  check(o.physics_period_s > 0.0 && o.physics_period_s <= 0.01, "physics_period_s",
        "must be in (0, 0.01] s");
  check(o.force_rate_hz > 0.0 && o.force_rate_hz <= 1.0 / o.physics_period_s, "force_rate_hz",
        "must be > 0 and at most the physics rate");
  check(o.force_noise_sigma_n >= 0.0 && o.torque_noise_sigma_nm >= 0.0, "force_noise_sigma_n",
        "noise must be >= 0");
  check(o.force_quantum_n >= 0.0 && o.torque_quantum_nm >= 0.0, "force_quantum_n", "must be >= 0");
  check(o.force_lowpass_hz >= 0.0, "force_lowpass_hz", "must be >= 0");
  check(o.friction_mu >= 0.0, "friction_mu", "must be >= 0");
  check(o.contact_stiffness_n_per_m > 0.0 && o.contact_damping_n_s_per_m >= 0.0,
        "contact_stiffness_n_per_m", "stiffness must be > 0, damping >= 0");
  check(o.servo_accel_rad_s2 > 0.0, "servo_accel_rad_s2", "must be > 0");
  check(o.probe_mass_kg > 0.0, "probe_mass_kg", "must be > 0");
  check(!o.arm.joints.empty() && o.arm.joints.size() <= tracker::kMaxJoints, "arm",
        "needs 1.." + std::to_string(tracker::kMaxJoints) + " joints");
  check(o.arm.probe_stiffness_n_per_m > 0.0 && o.arm.tip_radius_m > 0.0, "arm",
        "probe stiffness and tip radius must be > 0");
  check(part_.outline_m.size() >= 3 && part_.local_outline_m.size() == part_.outline_m.size(),
        "part", "no outline (load one with load_part())");
  {
    const std::string why = complete_solids(part_);
    check(why.empty(), "part", why);
  }
  for (const auto& j : o.arm.joints) {
    check(j.stiffness_nm_per_rad > 0.0 && j.damping_nms_per_rad >= 0.0, "arm",
          "joint " + j.name + ": stiffness must be > 0 and damping >= 0");
    check(j.velocity_limit_rad_s > 0.0, "arm", "joint " + j.name + ": velocity limit must be > 0");
  }
  check_cell(o.cell, o.arm);
  true_arm_ = deviated_arm(o.arm, o.cell);
  force_deviates_ = force_deviates(o.cell.force);
  walk_step_n_ = o.cell.force.bias_walk_n_per_sqrt_s * std::sqrt(1.0 / o.force_rate_hz);
  n_ = o.arm.joints.size();
  h_ = o.physics_period_s;
  clock_.set_period(h_);
  sample_interval_steps_ = 1.0 / (o.force_rate_hz * h_);
  sample_phase_ = sample_interval_steps_;
  next_sample_step_ =
      std::max<std::uint64_t>(1, static_cast<std::uint64_t>(std::llround(sample_phase_)));
  lowpass_alpha_ =
      o.force_lowpass_hz > 0.0
          ? 1.0 - std::exp(-2.0 * std::numbers::pi * o.force_lowpass_hz / o.force_rate_hz)
          : 1.0;
  pose_xy_m_ = part_.pose_xy_m;
  pose_theta_rad_ = part_.pose_theta_rad;
  part_weight_n_ = part_weight_n(part_, o);
  pending_move_.reserve(16);

  JointVector q0 = o.initial_q_rad;
  if (q0.n == 0) q0 = o.arm.home_rad;
  check(q0.n == n_, "initial_q_rad",
        "has " + std::to_string(q0.n) + " joints, the arm " + std::to_string(n_));
  for (std::size_t i = 0; i < n_; ++i) {
    const auto& j = o.arm.joints[i];
    check(std::isfinite(q0[i]), "initial_q_rad", "not finite");
    Servo& s = servo_[i];
    s.pos_rad = s.target_rad = q0[i];
    s.vmax_rad_s = j.velocity_limit_rad_s;
    s.amax_rad_s2 = o.servo_accel_rad_s2;
    if (j.upper_rad > j.lower_rad) {
      s.lower_rad = j.lower_rad;
      s.upper_rad = j.upper_rad;
    }
    damping_[i] = j.damping_nms_per_rad;
    const JointDeviation d = o.cell.joint(i);
    zero_offset_rad_[i] = d.zero_offset_rad;
    half_backlash_rad_[i] = 0.5 * d.backlash_rad;
    torque_limit_nm_[i] = d.torque_limit_nm;
  }

  ensure_ode_thread();
  world_ = dWorldCreate();
  dWorldSetGravity(world_, 0, 0, 0);
  dWorldSetCFM(world_, 1e-10);
  dWorldSetERP(world_, 0.2);
  dWorldSetContactSurfaceLayer(world_, 0.0);
  space_ = dSimpleSpaceCreate(nullptr);
  contacts_ = dJointGroupCreate(0);
  build_table();
  build_part();
  build_arm(true_arm_, q0);
}

SimCell::~SimCell() {
  ensure_ode_thread();
  dJointGroupDestroy(contacts_);
  destroy_part();
  dSpaceDestroy(space_);  // destroys the geoms in it
  dWorldDestroy(world_);  // destroys bodies and joints
}

/// Link frames of the chain at joint positions q: frames[i] is link i+1's frame (child of
/// joint i); joints[i] the frame of joint i (before its rotation).
void chain_frames(const tracker::ArmSpec& spec, const JointVector& q, std::vector<Rigid>& joints,
                  std::vector<Rigid>& links) {
  Rigid parent = rigid_body::base_frame(spec);
  joints.clear();
  links.clear();
  for (std::size_t i = 0; i < spec.joints.size(); ++i) {
    const auto& j = spec.joints[i];
    const Rigid jf = parent * rigid_body::joint_origin(j);
    const Rigid lf = jf * rigid_body::joint_motion(eig(j.axis).normalized(), q[i]);
    joints.push_back(jf);
    links.push_back(lf);
    parent = lf;
  }
}

void SimCell::build_arm(const tracker::ArmSpec& spec, const JointVector& q0) {
  // Bodies and hinges at q = 0 (so each hinge angle reads the joint position), then moved to q0.
  JointVector zero;
  zero.n = n_;
  std::vector<Rigid> jf, lf;
  chain_frames(spec, zero, jf, lf);
  dMatrix3 r;
  for (std::size_t i = 0; i < n_; ++i) {
    const auto& j = spec.joints[i];
    dBodyID b = dBodyCreate(world_);
    dMass m;
    const double mass = j.child_mass_kg > 0.0 ? j.child_mass_kg : 0.01;
    const double ixx = std::max(j.child_inertia_kgm2.x, 1e-7),
                 iyy = std::max(j.child_inertia_kgm2.y, 1e-7),
                 izz = std::max(j.child_inertia_kgm2.z, 1e-7);
    dMassSetParameters(&m, mass, 0, 0, 0, ixx, iyy, izz, 0, 0, 0);
    dBodySetMass(b, &m);
    const Vec3 com = apply(lf[i], j.child_com_m);
    dBodySetPosition(b, com.x, com.y, com.z);
    to_ode(lf[i].linear(), r);
    dBodySetRotation(b, r);
    dBodySetGyroscopicMode(b, 1);
    links_.push_back(b);

    dJointID h = dJointCreateHinge(world_, nullptr);
    dJointAttach(h, b, i == 0 ? nullptr : links_[i - 1]);  // angle = child relative to parent
    const Vec3 anchor = vec3(jf[i].translation());
    dJointSetHingeAnchor(h, anchor.x, anchor.y, anchor.z);
    const Vec3 axis = vec3(jf[i].linear() * eig(j.axis));
    dJointSetHingeAxis(h, axis.x, axis.y, axis.z);
    // The torsional spring between motor and link: a stop at the motor angle with ERP/CFM
    // from k and c (exact at rest); the damping's share of the motor's own speed is added as a
    // torque in physics_step(), so a moving motor does not drag the link behind it.
    const double k = j.stiffness_nm_per_rad, c = j.damping_nms_per_rad;
    dJointSetHingeParam(h, dParamStopERP, h_ * k / (h_ * k + c));
    dJointSetHingeParam(h, dParamStopCFM, 1.0 / (h_ * k + c));
    dJointSetHingeParam(h, dParamLoStop, 0.0);
    dJointSetHingeParam(h, dParamHiStop, 0.0);
    dJointSetHingeParam(h, dParamBounce, 0.0);
    hinge_[i] = h;
  }

  // Probe tip: a small body at the tip centre, held to the last link by a soft fixed joint (the
  // probe's own lateral stiffness), carrying the spherical tip geom.
  const Vec3 tip = apply(lf.back(), spec.tool_offset_m);
  probe_ = dBodyCreate(world_);
  dMass m;
  const double i_probe = 1e-5;  // generous, for a well-conditioned angular spring
  dMassSetParameters(&m, opt_.probe_mass_kg, 0, 0, 0, i_probe, i_probe, i_probe, 0, 0, 0);
  dBodySetMass(probe_, &m);
  dBodySetPosition(probe_, tip.x, tip.y, tip.z);
  to_ode(lf.back().linear(), r);
  dBodySetRotation(probe_, r);
  probe_joint_ = dJointCreateFixed(world_, nullptr);
  dJointAttach(probe_joint_, links_.back(), probe_);
  dJointSetFixed(probe_joint_);
  const double kp = spec.probe_stiffness_n_per_m;
  const double cp = 2.0 * std::sqrt(kp * opt_.probe_mass_kg);  // critical for the tip's mass
  dJointSetFixedParam(probe_joint_, dParamERP, h_ * kp / (h_ * kp + cp));
  dJointSetFixedParam(probe_joint_, dParamCFM, 1.0 / (h_ * kp + cp));
  tip_geom_ = dCreateSphere(space_, spec.tip_radius_m);
  dGeomSetBody(tip_geom_, probe_);

  place_arm(q0);
}

/// Places the links at rest for motor angles q: each link at its motor angle plus its zero
/// offset, the spring's stops about that (the backlash's dead band between them).
void SimCell::place_arm(const JointVector& q_motor) {
  JointVector q = q_motor;
  for (std::size_t i = 0; i < n_; ++i) q[i] = link_rest_rad(i, q_motor[i]);
  std::vector<Rigid> jf, lf;
  chain_frames(true_arm_, q, jf, lf);
  dMatrix3 r;
  for (std::size_t i = 0; i < n_; ++i) {
    const Vec3 com = apply(lf[i], true_arm_.joints[i].child_com_m);
    dBodySetPosition(links_[i], com.x, com.y, com.z);
    to_ode(lf[i].linear(), r);
    dBodySetRotation(links_[i], r);
    dBodySetLinearVel(links_[i], 0, 0, 0);
    dBodySetAngularVel(links_[i], 0, 0, 0);
    dJointSetHingeParam(hinge_[i], dParamLoStop, -dInfinity);
    dJointSetHingeParam(hinge_[i], dParamHiStop, dInfinity);
    const double b = half_backlash_rad_[i];
    dJointSetHingeParam(hinge_[i], dParamHiStop, b == 0.0 ? q[i] : q[i] + b);
    dJointSetHingeParam(hinge_[i], dParamLoStop, b == 0.0 ? q[i] : q[i] - b);
  }
  const Vec3 tip = apply(lf.back(), true_arm_.tool_offset_m);
  dBodySetPosition(probe_, tip.x, tip.y, tip.z);
  to_ode(lf.back().linear(), r);
  dBodySetRotation(probe_, r);
  dBodySetLinearVel(probe_, 0, 0, 0);
  dBodySetAngularVel(probe_, 0, 0, 0);
}

void SimCell::build_table() {
  // The force table: a body held to the world by a fixed joint whose feedback is the reading.
  table_ = dBodyCreate(world_);
  dMass m;
  dMassSetBoxTotal(&m, 5.0, 0.40, 0.40, 0.02);
  dBodySetMass(table_, &m);
  dBodySetPosition(table_, 0, 0, 0);
  table_joint_ = dJointCreateFixed(world_, nullptr);
  dJointAttach(table_joint_, table_, nullptr);
  dJointSetFixed(table_joint_);
  dJointSetFeedback(table_joint_, &table_feedback_);
  table_geom_ = dCreateBox(space_, 0.40, 0.40, 0.02);
  dGeomSetBody(table_geom_, table_);
  dGeomSetOffsetPosition(table_geom_, 0, 0, -0.01);  // top surface at z = 0
}

/// Footprint integrals about the centroid c over the part's outline (a fine grid: any simple
/// polygon, concave included): area, the second moments of x and y, and the integral of |r - c|
/// (the lever of a uniformly pressed footprint's friction against turning).
struct Footprint {
  double area_m2 = 0.0, xx_m4 = 0.0, yy_m4 = 0.0, r_m3 = 0.0;
};
Footprint footprint(const std::vector<Vec2>& outline, Vec2 c) {
  Vec2 lo = outline.front(), hi = outline.front();
  for (const Vec2 p : outline) {
    lo = {std::min(lo.x, p.x), std::min(lo.y, p.y)};
    hi = {std::max(hi.x, p.x), std::max(hi.y, p.y)};
  }
  constexpr int kCells = 256;
  const double dx = (hi.x - lo.x) / kCells, dy = (hi.y - lo.y) / kCells;
  Footprint f;
  for (int i = 0; i < kCells; ++i) {
    for (int j = 0; j < kCells; ++j) {
      const Vec2 p{lo.x + (i + 0.5) * dx, lo.y + (j + 0.5) * dy};
      if (!point_in_polygon(outline, p)) continue;
      const Vec2 d = p - c;
      f.area_m2 += dx * dy;
      f.xx_m4 += d.x * d.x * dx * dy;
      f.yy_m4 += d.y * d.y * dx * dy;
      f.r_m3 += d.norm() * dx * dy;
    }
  }
  return f;
}

void SimCell::build_part() {
  // The part: each solid's outline extruded to its height, in the part's frame.
  meshes_.clear();
  for (const Solid& s : part_.solids) meshes_.push_back(extrude(s.local_outline_m, s.height_m));
  mesh_data_.clear();
  for (const Mesh& m : meshes_) mesh_data_.push_back(mesh_data(m));
  attach_part();
}

/// The part's geoms over mesh_data_ (one per solid), at its pose. Clamped, the geoms are on the
/// table body placed by their offsets; unclamped, they are on the part's own body, held to the
/// table by friction.
void SimCell::attach_part() {
  part_geoms_.clear();
  for (const dTriMeshDataID data : mesh_data_) {
    const dGeomID g = dCreateTriMesh(space_, data, nullptr, nullptr, nullptr);
    // No temporal coherence: OPCODE would reuse last step's list of touched triangles while the
    // sphere stays inside a cached bound, and misses a face the sphere reaches as it rounds an
    // edge (measured: contacts dropping out for a few steps at a convex corner).
    dGeomTriMeshEnableTC(g, dSphereClass, 0);
    part_geoms_.push_back(g);
  }
  if (opt_.cell.part.clamped) {
    for (const dGeomID g : part_geoms_) dGeomSetBody(g, table_);
    apply_part_pose();
    return;
  }
  // Unclamped: one body of the part's mass and inertia (all solids) with its origin at the
  // footprints' centroid (half-way up the tallest), held to the table by friction joints. The
  // world has no gravity, so the weight's friction is these joints' force and torque limits:
  // mu W against sliding, and mu g rho times the sum over solids of h times the integral of
  // |r - c| over the footprint against turning (pressure rho g h under each solid; the two
  // limits are independent, a box rather than the coupled limit surface).
  const double rho = opt_.part_density_kg_m3;
  part_centroid_local_m_ = part_centroid_local(part_);
  part_body_z_m_ = 0.0;
  for (const Solid& s : part_.solids) part_body_z_m_ = std::max(part_body_z_m_, 0.5 * s.height_m);
  double mass_kg = 0.0, i_xx = 0.0, i_yy = 0.0, i_zz = 0.0, turn_m4 = 0.0;
  for (const Solid& s : part_.solids) {
    const double h = s.height_m;
    const Footprint fp = footprint(s.local_outline_m, part_centroid_local_m_);
    const double m_kg = rho * fp.area_m2 * h;
    mass_kg += m_kg;
    i_xx += rho * h * fp.yy_m4 + m_kg * h * h / 12.0;
    i_yy += rho * h * fp.xx_m4 + m_kg * h * h / 12.0;
    i_zz += rho * h * (fp.xx_m4 + fp.yy_m4);
    turn_m4 += h * fp.r_m3;
  }
  dMass m;
  dMassSetParameters(&m, mass_kg, 0, 0, 0, i_xx, i_yy, i_zz, 0, 0, 0);
  part_body_ = dBodyCreate(world_);
  dBodySetMass(part_body_, &m);
  dBodySetGyroscopicMode(part_body_, 1);
  for (const dGeomID g : part_geoms_) {
    dGeomSetBody(g, part_body_);
    dGeomSetOffsetPosition(g, -part_centroid_local_m_.x, -part_centroid_local_m_.y,
                           -part_body_z_m_);
  }
  const double mu = opt_.cell.part.table_friction_mu;
  const double mu_w_n = mu * part_weight_n_;
  part_slide_ = dJointCreateLMotor(world_, nullptr);
  dJointAttach(part_slide_, part_body_, table_);
  dJointSetLMotorNumAxes(part_slide_, 3);
  dJointSetLMotorAxis(part_slide_, 0, 0, 1, 0, 0);
  dJointSetLMotorAxis(part_slide_, 1, 0, 0, 1, 0);
  dJointSetLMotorAxis(part_slide_, 2, 0, 0, 0, 1);
  dJointSetLMotorParam(part_slide_, dParamFMax, mu_w_n);
  dJointSetLMotorParam(part_slide_, dParamFMax2, mu_w_n);
  dJointSetLMotorParam(part_slide_, dParamFMax3, dInfinity);
  dJointSetFeedback(part_slide_, &part_slide_feedback_);
  part_turn_ = dJointCreateAMotor(world_, nullptr);
  dJointAttach(part_turn_, part_body_, table_);
  dJointSetAMotorMode(part_turn_, dAMotorUser);
  dJointSetAMotorNumAxes(part_turn_, 3);
  dJointSetAMotorAxis(part_turn_, 0, 0, 1, 0, 0);
  dJointSetAMotorAxis(part_turn_, 1, 0, 0, 1, 0);
  dJointSetAMotorAxis(part_turn_, 2, 0, 0, 0, 1);
  dJointSetAMotorParam(part_turn_, dParamFMax, dInfinity);
  dJointSetAMotorParam(part_turn_, dParamFMax2, dInfinity);
  dJointSetAMotorParam(part_turn_, dParamFMax3, mu * rho * opt_.gravity_m_s2 * turn_m4);
  apply_part_pose();
}

void SimCell::destroy_part() noexcept {
  if (part_turn_) dJointDestroy(part_turn_);
  if (part_slide_) dJointDestroy(part_slide_);
  if (part_body_) dBodyDestroy(part_body_);
  for (const dGeomID g : part_geoms_) dGeomDestroy(g);
  for (const dTriMeshDataID d : mesh_data_) dGeomTriMeshDataDestroy(d);
  part_turn_ = part_slide_ = nullptr;
  part_body_ = nullptr;
  part_geoms_.clear();
  mesh_data_.clear();
  part_slide_feedback_ = {};
}

/// Off the table the part neither touches, moves nor holds on; back on, it does all three.
void SimCell::enable_part(bool on) noexcept {
  for (const dGeomID g : part_geoms_) {
    if (on)
      dGeomEnable(g);
    else
      dGeomDisable(g);
  }
  if (!part_body_) return;
  if (on) {
    dBodyEnable(part_body_);
    dJointEnable(part_slide_);
    dJointEnable(part_turn_);
  } else {
    dBodyDisable(part_body_);
    dJointDisable(part_slide_);
    dJointDisable(part_turn_);
  }
}

void SimCell::apply_part_pose() noexcept {
  dMatrix3 r;
  dRFromAxisAndAngle(r, 0, 0, 1, pose_theta_rad_);
  if (!part_body_) {
    for (const dGeomID g : part_geoms_) {
      dGeomSetOffsetPosition(g, pose_xy_m_.x, pose_xy_m_.y, 0.0);
      dGeomSetOffsetRotation(g, r);
    }
    return;
  }
  const Vec2 c = part_centroid_local_m_.rotated(pose_theta_rad_) + pose_xy_m_;
  dBodySetPosition(part_body_, c.x, c.y, part_body_z_m_);
  dBodySetRotation(part_body_, r);
  dBodySetLinearVel(part_body_, 0, 0, 0);
  dBodySetAngularVel(part_body_, 0, 0, 0);
}

/// The part frame's pose on the table, from the unclamped part's body.
void SimCell::body_part_pose(Vec2& xy_m, double& theta_rad) const noexcept {
  const dReal* p = dBodyGetPosition(part_body_);
  const dReal* r = dBodyGetRotation(part_body_);  // row-major, 4 per row
  theta_rad = std::atan2(r[4], r[0]);
  xy_m = Vec2{p[0], p[1]} - part_centroid_local_m_.rotated(theta_rad);
}

/// Each step, before the world step: friction acts along the part's sliding direction (or
/// against the last friction force while it sticks), so the limit is mu W in every direction,
/// not a box; height and tilt are held by driving their error back (the motors are velocity
/// constraints).
void SimCell::hold_part_on_table() noexcept {
  const dReal* v = dBodyGetLinearVel(part_body_);
  const Vec2 slide{v[0], v[1]};
  const Vec2 f{part_slide_feedback_.f1[0], part_slide_feedback_.f1[1]};
  if (slide.norm() > 1e-7)
    part_slide_dir_ = slide * (1.0 / slide.norm());
  else if (f.norm() > 1e-9)
    part_slide_dir_ = f * (1.0 / f.norm());
  const Vec2 d = part_slide_dir_;
  dJointSetLMotorAxis(part_slide_, 0, 0, d.x, d.y, 0);
  dJointSetLMotorAxis(part_slide_, 1, 0, -d.y, d.x, 0);
  constexpr double kErp = 0.2;
  const dReal* p = dBodyGetPosition(part_body_);
  dJointSetLMotorParam(part_slide_, dParamVel3, -kErp / h_ * (p[2] - part_body_z_m_));
  // The body's z axis back onto the table's: angular velocity along z_body x z_table.
  const dReal* r = dBodyGetRotation(part_body_);
  dJointSetAMotorParam(part_turn_, dParamVel, kErp / h_ * r[6]);
  dJointSetAMotorParam(part_turn_, dParamVel2, -kErp / h_ * r[2]);
}

// --- stepping -------------------------------------------------------------------------------

void SimCell::apply_hooks() noexcept {
  if (hold_requested_.exchange(false)) {
    for (std::size_t i = 0; i < n_; ++i) servo_[i].hold();
  }
  std::unique_lock lock(hook_mutex_, std::try_to_lock);
  if (lock.owns_lock()) {
    if (incoming_) swap_in_part();
    if (part_body_ && !pending_move_.empty()) body_part_pose(pose_xy_m_, pose_theta_rad_);
    for (const Move& mv : pending_move_) {
      // Rotate about the current centroid (or the part's origin), then translate.
      const Vec2 c = mv.about_centroid
                         ? part_centroid_local(part_).rotated(pose_theta_rad_) + pose_xy_m_
                         : pose_xy_m_;
      pose_xy_m_ = (pose_xy_m_ - c).rotated(mv.dth) + c + Vec2{mv.dx, mv.dy};
      pose_theta_rad_ += mv.dth;
    }
    if (!pending_move_.empty()) {
      pending_move_.clear();
      apply_part_pose();
    }
    if (spike_pending_) {
      spike_pending_ = false;
      spike_n_ = pending_spike_;
      spike_until_s_ = clock_.now_s() + pending_spike_s_;
    }
  }
  const bool want = want_present_.load();
  if (want != present_ && !incoming_pending_.load()) {
    present_ = want;
    enable_part(present_);
    if (part_body_ && present_) {
      // Back on the table, an unclamped part stands still where it was.
      body_part_pose(pose_xy_m_, pose_theta_rad_);
      apply_part_pose();
    }
  }
}

void SimCell::collide() noexcept {
  kept_ = 0;
  depth_m_ = 0.0;
  dContactGeom found[kMaxContacts];
  struct Kept {
    dContactGeom g;
    dGeomID other;
  };
  std::array<Kept, kMaxKept> kept{};
  auto gather = [&](dGeomID other, bool part) {
    if (!dGeomIsEnabled(other)) return;
    const int n = dCollide(tip_geom_, other, kMaxContacts, found, sizeof(dContactGeom));
    const dReal* c = dGeomGetPosition(tip_geom_);
    const double r = dGeomSphereGetRadius(tip_geom_);
    for (int i = 0; i < n; ++i) {
      dContactGeom& g = found[i];
      if (part) {
        // OPCODE reports a sphere on an edge as one contact per adjacent face, each with the
        // face's normal and the penetration projected on it: two springs acting like a concave
        // corner, which makes the tip chatter as it rounds a convex edge. `pos` is the closest
        // point of the mesh, so the true normal and depth are known: use them (the two face
        // contacts at an edge then coincide and merge below; a concave corner keeps two).
        const Vec3 d{c[0] - g.pos[0], c[1] - g.pos[1], c[2] - g.pos[2]};
        const double dist = d.norm();
        if (dist > 1e-9 && g.depth < 0.5 * r) {
          g.normal[0] = d.x / dist;
          g.normal[1] = d.y / dist;
          g.normal[2] = d.z / dist;
          g.depth = r - dist;
          if (g.depth <= 0.0) continue;
        }
      }
      // Keep only the deepest contact per normal direction: each contact is its own spring.
      int same = -1;
      for (int k = 0; k < kept_; ++k) {
        const dReal* a = kept[k].g.normal;
        if (a[0] * g.normal[0] + a[1] * g.normal[1] + a[2] * g.normal[2] > 0.95) same = k;
      }
      if (same >= 0) {
        if (g.depth > kept[same].g.depth) kept[same] = {g, other};
      } else if (kept_ < kMaxKept) {
        kept[kept_++] = {g, other};
      }
    }
  };
  for (const dGeomID g : part_geoms_) gather(g, true);
  gather(table_geom_, false);

  const double k = opt_.contact_stiffness_n_per_m, c = opt_.contact_damping_n_s_per_m;
  for (int i = 0; i < kept_; ++i) {
    dContact ct{};
    ct.geom = kept[i].g;
    ct.surface.mode = dContactApprox1 | dContactSoftERP | dContactSoftCFM;
    ct.surface.mu = opt_.friction_mu;
    ct.surface.soft_erp = h_ * k / (h_ * k + c);
    ct.surface.soft_cfm = 1.0 / (h_ * k + c);
    // Friction along the sliding direction, so the pyramid's face is the cone's.
    dVector3 v;
    dBodyGetPointVel(probe_, ct.geom.pos[0], ct.geom.pos[1], ct.geom.pos[2], v);
    const Vec3 nrm = vec(ct.geom.normal);
    const Vec3 vel = vec(v);
    const double vn = vel.x * nrm.x + vel.y * nrm.y + vel.z * nrm.z;
    const Vec3 vt = vel - nrm * vn;
    if (vt.norm() > 1e-7) {
      const Vec3 d = vt * (1.0 / vt.norm());
      ct.fdir1[0] = d.x;
      ct.fdir1[1] = d.y;
      ct.fdir1[2] = d.z;
      ct.surface.mode |= dContactFDir1;
    }
    depth_m_ += ct.geom.depth;
    dJointID j = dJointCreateContact(world_, contacts_, &ct);
    dJointAttach(j, dGeomGetBody(ct.geom.g1), dGeomGetBody(ct.geom.g2));
    dJointSetFeedback(j, &contact_feedback_[static_cast<std::size_t>(i)]);
  }
}

void SimCell::physics_step() noexcept {
  for (std::size_t i = 0; i < n_; ++i) {
    Servo& s = servo_[i];
    s.step(h_, clock_.steps(), jam_[i].load(std::memory_order_relaxed));
    const dJointID hj = hinge_[i];
    const double b = half_backlash_rad_[i];
    const double link_rad = dJointGetHingeAngle(hj);
    if (torque_limit_nm_[i] < dInfinity) {
      // A position servo at its torque limit: the motor goes no further than where the spring
      // (beyond the dead band) carries the limit, and is pushed back if the link is; the
      // encoder then lags the set-point (the following error).
      const double reach_rad = b + torque_limit_nm_[i] / true_arm_.joints[i].stiffness_nm_per_rad;
      const double rest_rad = link_rad - zero_offset_rad_[i];
      if (s.pos_rad > rest_rad + reach_rad || s.pos_rad < rest_rad - reach_rad) {
        s.pos_rad = std::clamp(s.pos_rad, rest_rad - reach_rad, rest_rad + reach_rad);
        s.vel_rad_s = 0.0;
      }
    }
    // Move the stops (about the motor angle plus the zero offset) without ever crossing lo above
    // hi.
    const double centre = link_rest_rad(i, s.pos_rad);
    const double lo = b == 0.0 ? centre : centre - b, hi = b == 0.0 ? centre : centre + b;
    if (hi >= dJointGetHingeParam(hj, dParamHiStop)) {
      dJointSetHingeParam(hj, dParamHiStop, hi);
      dJointSetHingeParam(hj, dParamLoStop, lo);
    } else {
      dJointSetHingeParam(hj, dParamLoStop, lo);
      dJointSetHingeParam(hj, dParamHiStop, hi);
    }
    // Inside the dead band the link is free: no spring, so no share of the motor's speed either.
    if (b == 0.0 || link_rad <= lo || link_rad >= hi)
      dJointAddHingeTorque(hj, damping_[i] * s.vel_rad_s);
  }
  if (part_body_ && present_) hold_part_on_table();
  collide();
  dWorldStep(world_, h_);
  dJointGroupEmpty(contacts_);
  clock_.tick();
  // The table carries the force the joint holds it with, reversed.
  table_force_n_ = {-table_feedback_.f1[0], -table_feedback_.f1[1], -table_feedback_.f1[2]};
  table_torque_nm_ = {-table_feedback_.t1[0], -table_feedback_.t1[1], -table_feedback_.t1[2]};
  if (part_body_ && present_) {
    // ODE applies the friction joint's force at the table body's centre; on the real table it
    // acts where the part stands: add its moment about the table centre.
    const dReal* p = dBodyGetPosition(part_body_);
    const dReal* f = part_slide_feedback_.f2;
    table_torque_nm_.x += p[1] * f[2] - p[2] * f[1];
    table_torque_nm_.y += p[2] * f[0] - p[0] * f[2];
    table_torque_nm_.z += p[0] * f[1] - p[1] * f[0];
  }
  const std::uint64_t step = clock_.steps();
  if (step >= next_sample_step_) {
    sample_force();
    sample_phase_ += sample_interval_steps_;
    next_sample_step_ = static_cast<std::uint64_t>(std::llround(sample_phase_));
    if (next_sample_step_ <= step) next_sample_step_ = step + 1;
  }
}

void SimCell::sample_force() noexcept {
  const double t = clock_.now_s();
  const double weight_n = present_ ? part_weight_n_ : 0.0;
  // The force the sensor carries: what the part transmits and its weight.
  std::array<double, 3> f{table_force_n_.x, table_force_n_.y, table_force_n_.z - weight_n};
  if (force_deviates_) {
    // Gain on the carried force; bias drifting linearly and settling after power-up (t = 0);
    // a random walk, drawn every sample in x, y, z order (dropped or not) from its own stream.
    const ForceDeviation& d = opt_.cell.force;
    const double warm = 1.0 - std::exp(-t / d.warmup_tau_s);
    for (std::size_t a = 0; a < 3; ++a) {
      if (walk_step_n_ > 0.0) walk_n_[a] += walk_step_n_ * walk_gauss_(walk_rng_);
      f[a] =
          d.gain[a] * f[a] + d.bias_drift_n_per_s[a] * t + d.warmup_drift_n[a] * warm + walk_n_[a];
    }
  }
  std::array<double, 6> x{f[0] + opt_.force_bias_xy_n.x,
                          f[1] + opt_.force_bias_xy_n.y,
                          f[2],
                          table_torque_nm_.x,
                          table_torque_nm_.y,
                          table_torque_nm_.z};
  if (t < spike_until_s_) {
    x[0] += spike_n_.x;
    x[1] += spike_n_.y;
    x[2] += spike_n_.z;
  }
  // Noise is drawn for every sample, dropped or not, so a fault does not shift the sequence.
  for (int i = 0; i < 3; ++i) x[static_cast<std::size_t>(i)] += noise(opt_.force_noise_sigma_n);
  for (int i = 3; i < 6; ++i) x[static_cast<std::size_t>(i)] += noise(opt_.torque_noise_sigma_nm);
  if (!lowpass_primed_) {
    lowpass_ = x;
    lowpass_primed_ = true;
  } else {
    for (std::size_t i = 0; i < 6; ++i) lowpass_[i] += lowpass_alpha_ * (x[i] - lowpass_[i]);
  }
  if (dropout_.load(std::memory_order_relaxed)) return;
  drivers::ForceReading r = sample_;
  if (!freeze_.load(std::memory_order_relaxed) || !have_sample_) {
    r.fx_n = quantise(lowpass_[0], opt_.force_quantum_n);
    r.fy_n = quantise(lowpass_[1], opt_.force_quantum_n);
    r.fz_n = quantise(lowpass_[2], opt_.force_quantum_n);
    r.tx_nm = quantise(lowpass_[3], opt_.torque_quantum_nm);
    r.ty_nm = quantise(lowpass_[4], opt_.torque_quantum_nm);
    r.tz_nm = quantise(lowpass_[5], opt_.torque_quantum_nm);
  }
  r.t_s = t;
  r.seq = sample_.seq + 1;
  r.ok = true;
  sample_ = r;
  have_sample_ = true;
}

void SimCell::prepare_thread() {
  ensure_ode_thread();
  touch_all_triangles();
}

void SimCell::touch_all_triangles() noexcept {
  // OPCODE keeps the triangles a sphere touches in a container that grows (operator new) the
  // first times more of them are touched, and never shrinks. Touch them all once, with a
  // sphere holding each whole solid, so that collide() in the loop never grows it.
  for (const dGeomID g : part_geoms_) {
    const bool was_enabled = dGeomIsEnabled(g) != 0;
    dGeomEnable(g);
    dReal aabb[6];
    dGeomGetAABB(g, aabb);
    const double hx = 0.5 * (aabb[1] - aabb[0]), hy = 0.5 * (aabb[3] - aabb[2]),
                 hz = 0.5 * (aabb[5] - aabb[4]);
    const dGeomID all =
        dCreateSphere(nullptr, 1.01 * std::sqrt(hx * hx + hy * hy + hz * hz) + 1e-3);
    dGeomSetPosition(all, aabb[0] + hx, aabb[2] + hy, aabb[4] + hz);
    dContactGeom found[kMaxContacts];
    (void)dCollide(all, g, kMaxContacts, found, sizeof(dContactGeom));
    dGeomDestroy(all);
    if (!was_enabled) dGeomDisable(g);
  }
}

// --- placing a part while the cell runs -------------------------------------------------------

void SimCell::place_part(const Part& part) {
  const auto fail = [&](const std::string& what) {
    throw std::invalid_argument("place_part: part '" + part.name + "': " + what);
  };
  auto in = std::make_unique<Incoming>();
  in->part = part;
  if (const std::string why = complete_solids(in->part); !why.empty()) fail(why);
  try {
    for (const Solid& s : in->part.solids)
      in->meshes.push_back(extrude(s.local_outline_m, s.height_m));
  } catch (const std::invalid_argument& e) {
    fail(e.what());
  }
  // Collision data is a standalone object until a geom in the world's space uses it: built
  // here, off the stepping thread. The geoms themselves are made in swap_in_part().
  ensure_ode_thread();
  for (const Mesh& m : in->meshes) in->data.push_back(mesh_data(m));
  in->weight_n = part_weight_n(in->part, opt_);
  std::unique_ptr<Incoming> replaced;  // a placement not yet swapped in: freed outside the lock
  {
    std::lock_guard lock(hook_mutex_);
    replaced = std::move(incoming_);
    incoming_ = std::move(in);
    pending_move_.clear();
    incoming_pending_.store(true);
    want_present_.store(true);
  }
}

// Stepping thread, hook mutex held. The one place advance() allocates: the new geom (and, for an
// unclamped part, its body and friction joints), the OPCODE cache for its triangles; the old
// part's geom, body, collision data and mesh are freed.
void SimCell::swap_in_part() noexcept {
  Incoming& in = *incoming_;
  destroy_part();
  std::swap(mesh_data_, in.data);  // in.data is empty after destroy_part(): nothing freed twice
  std::swap(meshes_, in.meshes);
  std::swap(part_, in.part);
  part_weight_n_ = in.weight_n;
  pose_xy_m_ = part_.pose_xy_m;
  pose_theta_rad_ = part_.pose_theta_rad;
  attach_part();  // the outlines were checked (extruded) by place_part()
  if (!present_) enable_part(false);
  touch_all_triangles();
  incoming_.reset();
  incoming_pending_.store(false);
}

void SimCell::advance(double dt_s) noexcept {
  ensure_ode_thread();
  apply_hooks();
  if (!(dt_s > 0.0)) return;
  // Whole steps; a remainder is carried to the next call so the clock never drifts.
  pending_s_ += dt_s;
  const double n = std::floor(pending_s_ / h_ + 1e-6);
  pending_s_ -= n * h_;
  for (double i = 0; i < n; ++i) physics_step();
}

}  // namespace

std::unique_ptr<SimBackend> make_sim_backend(const SimOptions& options) {
  return std::make_unique<SimCell>(options);
}

}  // namespace contourd::sim
