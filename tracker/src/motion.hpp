#pragma once
// Motion executor: the three kinds of motion every procedure is built from (a straight Cartesian
// move with a trapezoidal time law, a joint-space cosine move, and the reach / settle / read
// that follows a move). Pure: given the time, the measured joints and the force, it writes the
// set-point. See TRACKER.md, "Motion primitives".
#include <cstdint>

#include "contourd/tracker/kinematics.hpp"
#include "contourd/tracker/params.hpp"

namespace contourd::tracker::detail {

/// Trapezoidal (or triangular) time law along a straight path of given length.
struct Profile {
  double length_m = 0.0;
  double v_peak_m_s = 0.0;
  double a_m_s2 = 1.0;
  double t_acc_s = 0.0;
  double t_total_s = 0.0;

  void plan(double length_m_in, double v_max_m_s, double a_max_m_s2) noexcept;
  /// Distance along the path `t_s` after the start.
  [[nodiscard]] double s_m(double t_s) const noexcept;
};

/// The joint set-point the tracker commands and the tip position it stands for.
struct SetPoint {
  JointVector q_rad;
  Vec3 p_m;  ///< Cartesian set-point of the tip centre (motor-side FK of q_rad)
  bool valid = false;
};

/// Sets `sp` to the Cartesian point `target_m`, IK seeded from the present set-point. False (and
/// `sp` unchanged) if the target is unreachable or outside the joint limits.
[[nodiscard]] bool set_cartesian(const Kinematics& arm, Vec3 target_m, SetPoint& sp) noexcept;

enum class MoveStatus : std::uint8_t { kRunning, kDone, kFailed };

/// Why a move failed (MoveStatus::kFailed).
enum class MoveFailure : std::uint8_t {
  kNone,
  kWorkspace,  ///< the path left the workspace; MotionExecutor::failed_target_m() says where
  kTimeout,    ///< not reached or not read within the move's deadline
};

/// One move and what follows it: reach, settle, read.
struct Move {
  enum class Stage : std::uint8_t { kIdle, kProfile, kReach, kSettle, kRead, kDone };
  Stage stage = Stage::kIdle;
  bool joint_space = false;
  Vec3 from_m;
  Vec3 dir;  ///< unit direction of a Cartesian move
  Profile profile;
  JointVector q_from_rad, q_to_rad;  ///< joint-space move
  double t0_s = 0.0;
  /// Time along the profile: the ticks' time, each at most motion_dt_max_s, so that a stall
  /// pauses the move instead of jumping along it.
  double t_profile_s = 0.0;
  double t_last_s = 0.0;  ///< the tick t_profile_s was last advanced at
  double t_stage_s = 0.0;
  double settle_s = 0.0;
  int reads_needed = 0;
  int reads = 0;
  Vec2 f_sum_n;
  Vec2 f_avg_n;  ///< mean of the samples read after the move
  std::uint64_t seq_at_read = 0;
  double deadline_s = 0.0;
  double guard_force_n = 0.0;  ///< > 0: stop the profile early when |F| exceeds this
  bool guarded = false;        ///< the guard stopped it
};

/// What the executor reads every tick.
struct MotionInput {
  double t_now_s = 0.0;
  const JointVector* q_meas_rad = nullptr;
  bool force_fresh = false;     ///< a new valid force sample this tick
  Vec2 f_corrected_n;           ///< bias-corrected table force
  std::uint64_t force_seq = 0;  ///< sequence number of the latest sample
};

/// Runs one move at a time into a SetPoint. RT-safe: noexcept, no allocation.
class MotionExecutor {
 public:
  MotionExecutor(const Kinematics& arm, const TrackerParams& params) noexcept
      : arm_(&arm), params_(&params) {}

  /// The model a set_arm() swapped in (between moves).
  void set_arm(const Kinematics& arm) noexcept { arm_ = &arm; }

  /// A straight move of the tip from the present set-point to `to_m`, then `settle_s` standing
  /// still and `reads` fresh force samples averaged. `guard_n` > 0 stops the profile early once
  /// |F| exceeds it.
  void begin_cartesian(const SetPoint& sp, Vec3 to_m, double v_m_s, double a_m_s2, double settle_s,
                       int reads, double t_now_s, double guard_n = 0.0) noexcept;
  /// A joint-space cosine move from the present set-point to `to_rad` over `duration_s`.
  void begin_joint(const SetPoint& sp, const JointVector& to_rad, double duration_s,
                   double t_now_s) noexcept;
  /// Forgets the move (idle: run() reports kDone).
  void clear() noexcept { move_ = Move{}; }

  /// Advances the move by one tick, writing the set-point.
  [[nodiscard]] MoveStatus run(const MotionInput& in, SetPoint& sp) noexcept;

  [[nodiscard]] const Move& move() const noexcept { return move_; }
  [[nodiscard]] MoveFailure failure() const noexcept { return failure_; }
  [[nodiscard]] Vec3 failed_target_m() const noexcept { return failed_target_m_; }

 private:
  /// Starts the planned move: its clock, settle time and deadline.
  void start(bool joint_space, double t_now_s, double settle_s) noexcept;
  [[nodiscard]] bool joints_reached(const JointVector& q_meas, const SetPoint& sp) const noexcept;
  MoveStatus fail(MoveFailure why) noexcept {
    failure_ = why;
    return MoveStatus::kFailed;
  }

  const Kinematics* arm_;
  const TrackerParams* params_;
  Move move_;
  MoveFailure failure_ = MoveFailure::kNone;
  Vec3 failed_target_m_;
};

}  // namespace contourd::tracker::detail
