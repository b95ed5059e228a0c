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
  /// Probe axis (unit) in the last link's frame.
  Vec3 probe_axis_link_{0.0, 0.0, 1.0};
};

}  // namespace contourd::tracker
