#pragma once
/// @file
/// Rigid-body maths of a serial arm, once for the tracker's kinematics, the URDF reader and the
/// simulator: URDF rpy <-> rotation, rotation about a joint axis, and the frames of an ArmSpec's
/// chain. Eigen-typed, so it lives in target contourd::rigid_body, outside the tracker's public
/// headers (which carry no third-party types). Header-only: the tracker calls axis_rotation()
/// on every tick, and inline keeps that on the stack without a call across libraries.

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>

#include "contourd/tracker/arm_spec.hpp"
#include "contourd/tracker/types.hpp"

namespace contourd::rigid_body {

using Frame = Eigen::Isometry3d;

inline Eigen::Vector3d to_eigen(const tracker::Vec3& v) noexcept { return {v.x, v.y, v.z}; }
inline tracker::Vec3 to_vec3(const Eigen::Vector3d& v) noexcept { return {v.x(), v.y(), v.z()}; }

/// URDF rpy: fixed-axis roll about x, then pitch about y, then yaw about z (Rz Ry Rx).
inline Eigen::Matrix3d rpy_rotation(double roll_rad, double pitch_rad, double yaw_rad) noexcept {
  using V3 = Eigen::Vector3d;
  return (Eigen::AngleAxisd(yaw_rad, V3::UnitZ()) * Eigen::AngleAxisd(pitch_rad, V3::UnitY()) *
          Eigen::AngleAxisd(roll_rad, V3::UnitX()))
      .toRotationMatrix();
}

inline Eigen::Matrix3d rpy_rotation(const tracker::Vec3& rpy_rad) noexcept {
  return rpy_rotation(rpy_rad.x, rpy_rad.y, rpy_rad.z);
}

/// The URDF rpy of a rotation matrix (the inverse of rpy_rotation for |pitch| < pi/2).
inline tracker::Vec3 rotation_rpy(const Eigen::Matrix3d& r) noexcept {
  return {std::atan2(r(2, 1), r(2, 2)), std::atan2(-r(2, 0), std::hypot(r(2, 1), r(2, 2))),
          std::atan2(r(1, 0), r(0, 0))};
}

/// Rotation by angle_rad about unit_axis (Rodrigues; one sin and one cos).
inline Eigen::Matrix3d axis_rotation(const Eigen::Vector3d& unit_axis, double angle_rad) noexcept {
  const Eigen::Vector3d& a = unit_axis;
  const double c = std::cos(angle_rad), s = std::sin(angle_rad), v = 1.0 - c;
  Eigen::Matrix3d r;
  r << c + a.x() * a.x() * v, a.x() * a.y() * v - a.z() * s, a.x() * a.z() * v + a.y() * s,
      a.y() * a.x() * v + a.z() * s, c + a.y() * a.y() * v, a.y() * a.z() * v - a.x() * s,
      a.z() * a.x() * v - a.y() * s, a.z() * a.y() * v + a.x() * s, c + a.z() * a.z() * v;
  return r;
}

inline Frame frame(const Eigen::Matrix3d& rotation, const Eigen::Vector3d& translation) noexcept {
  Frame f = Frame::Identity();
  f.linear() = rotation;
  f.translation() = translation;
  return f;
}

/// The arm's base frame in the table frame (base_xyz_m, then base_yaw_rad about z).
inline Frame base_frame(const tracker::ArmSpec& arm) noexcept {
  return frame(Eigen::AngleAxisd(arm.base_yaw_rad, Eigen::Vector3d::UnitZ()).toRotationMatrix(),
               to_eigen(arm.base_xyz_m));
}

/// A joint's frame in its parent link's frame (the URDF <origin>), before the joint's rotation.
inline Frame joint_origin(const tracker::JointSpec& joint) noexcept {
  return frame(rpy_rotation(joint.origin_rpy_rad), to_eigen(joint.origin_xyz_m));
}

/// The child link's frame in the joint's frame at joint position q_rad.
inline Frame joint_motion(const Eigen::Vector3d& unit_axis, double q_rad) noexcept {
  return frame(axis_rotation(unit_axis, q_rad), Eigen::Vector3d::Zero());
}

}  // namespace contourd::rigid_body
