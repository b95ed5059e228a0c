#pragma once
/// @file
/// The serial arm: its description (from URDF plus stiffnesses) and its kinematics.
/// Frames: the table frame T (origin at the force table's centre, z up). The arm's base pose
/// in T is part of the description. The tool point is the centre of the probe's spherical tip.

#include <array>

// arm_model.hpp for the callers that take the default arm or parse URDF through this header.
#include "contourd/tracker/arm_model.hpp"
#include "contourd/tracker/arm_spec.hpp"
#include "contourd/tracker/types.hpp"

namespace contourd::tracker {

/// The tip force along a joint's lever below which the side of its dead band the link rests on
/// is uncertain: the side is smoothed over it, so a joint carrying almost no load does not jump
/// from one side to the other, N.
inline constexpr double kDeadBandSideForce_n = 0.05;

/// Which side of its dead band a joint's link rests on, -1 to 1: a smooth sign of its load
/// torque, torque_nm / sqrt(torque_nm^2 + (kDeadBandSideForce_n * lever_m)^2), lever_m being
/// the length of the joint's tip Jacobian column in the plane (0 if it has none).
[[nodiscard]] double dead_band_side(double torque_nm, double lever_m) noexcept;

/// Forward kinematics, Jacobian, inverse kinematics and compliance of an ArmSpec.
/// RT-safe: every member function is noexcept and allocation-free once constructed.
class Kinematics {
 public:
  /// @throws std::invalid_argument if the spec has no joints or more than kMaxJoints.
  explicit Kinematics(ArmSpec spec);

  [[nodiscard]] const ArmSpec& spec() const noexcept { return spec_; }
  [[nodiscard]] std::size_t joint_count() const noexcept { return spec_.joints.size(); }

  /// Probe tip centre in the table frame for joint positions q.
  [[nodiscard]] Vec3 tip_position(const JointVector& q) const noexcept;

  /// Probe axis (unit vector from tip centre up the probe) in the table frame.
  [[nodiscard]] Vec3 tool_axis(const JointVector& q) const noexcept;

  /// Positional Jacobian d(tip)/dq, rows x, y, z; columns are joints. `out[r][c]`.
  void position_jacobian(const JointVector& q, double (&out)[3][kMaxJoints]) const noexcept;

  /// Joint positions that put the tip centre at p_tip_m with the probe vertical (pointing down),
  /// searched from `seed` (the current joints: the nearest solution is returned).
  /// @return false if unreachable within tolerance or outside the joint limits; `out` is then
  /// unspecified.
  [[nodiscard]] bool inverse(const Vec3& p_tip_m, const JointVector& seed,
                             JointVector& out) const noexcept;

  /// Cartesian compliance at the tip in the table's x-y plane, m/N:
  /// C(q) = J K_q^-1 J^T + I / K_probe, restricted to x and y.
  [[nodiscard]] Mat2 compliance_xy(const JointVector& q) const noexcept;

  /// Where each joint's dead band puts the tip in the table's x-y plane under the force
  /// f_probe_n on the probe (N; the opposite of what the table measures), m: the sum over the
  /// joints of their lever J_i times half their band, on the side of their load torque
  /// J_i^T f (dead_band_side). Zero for an arm without dead bands.
  [[nodiscard]] Vec2 dead_band_xy(const JointVector& q, Vec2 f_probe_n) const noexcept;

  /// The loaded tip's offset in x-y from its unloaded position FK(q) under the force f_probe_n
  /// on the probe, m: C(q) f plus dead_band_xy. The recorded contact point is FK(q) + this.
  [[nodiscard]] Vec2 deflection_xy(const JointVector& q, Vec2 f_probe_n) const noexcept;

  /// True if every joint is inside its limits.
  [[nodiscard]] bool within_limits(const JointVector& q) const noexcept;

 private:
  /// One rigid transform, row-major rotation then translation (kept free of Eigen here).
  using Frame = std::array<double, 12>;

  ArmSpec spec_;
  /// Fixed transform of each joint's frame in its parent link's frame, precomputed from the
  /// spec; the first one includes the base pose in the table frame.
  std::array<Frame, kMaxJoints> origin_frames_{};
  /// Unit joint axes and 1/stiffness, precomputed.
  std::array<Vec3, kMaxJoints> axes_{};
  std::array<double, kMaxJoints> compliance_rad_per_nm_{};
  /// Half of each joint's dead band, and whether any joint has one.
  std::array<double, kMaxJoints> half_dead_band_rad_{};
  bool has_dead_band_ = false;
  /// Probe axis (unit) in the last link's frame.
  Vec3 probe_axis_link_{0.0, 0.0, 1.0};
};

}  // namespace contourd::tracker
