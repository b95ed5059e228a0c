#pragma once
/// @file
/// The description of a serial arm with its probe: joints, limits, stiffnesses, masses, the base
/// pose in the table frame (T: origin at the force table's centre, z up) and the home pose.
/// Plain data; arm_model.hpp reads it from URDF, kinematics.hpp computes with it.

#include <string>
#include <vector>

#include "contourd/tracker/types.hpp"

namespace contourd::tracker {

/// One revolute joint of a serial chain, as a URDF joint plus what URDF does not carry.
struct JointSpec {
  std::string name;
  Vec3 origin_xyz_m;    ///< joint frame origin in the parent link frame (URDF <origin xyz>)
  Vec3 origin_rpy_rad;  ///< joint frame orientation in the parent link frame (URDF <origin rpy>)
  Vec3 axis{0.0, 0.0, 1.0};  ///< rotation axis in the joint frame, unit length
  double lower_rad = 0.0;    ///< joint limits
  double upper_rad = 0.0;
  double velocity_limit_rad_s = 1.0;
  double effort_limit_nm = 50.0;
  /// Torsional stiffness between motor and link (the encoder reads the motor side), N*m/rad.
  double stiffness_nm_per_rad = 1000.0;
  /// Damping of that spring, N*m*s/rad.
  double damping_nms_per_rad = 1.0;
  /// Mass and inertia of the child link (for the simulator), kg and kg*m^2 (diagonal, link frame).
  double child_mass_kg = 0.5;
  Vec3 child_inertia_kgm2{0.001, 0.001, 0.001};
  Vec3 child_com_m;  ///< centre of mass of the child link in its frame
  /// The joint's angle in the model is the encoder reading plus this (a calibrated encoder
  /// zero error; the same sign as a simulated cell's zero_offset_deg), rad.
  double zero_offset_rad = 0.0;
  /// Dead band (backlash) of the motor-link coupling, its whole width: loaded, the link rests
  /// half of it beyond the spring's deflection, on the side its load torque turns it to. Zero
  /// (none) unless a calibration found one, rad.
  double dead_band_rad = 0.0;
};

/// A whole arm with its probe.
struct ArmSpec {
  std::string name;
  Vec3 base_xyz_m;            ///< base frame origin in the table frame
  double base_yaw_rad = 0.0;  ///< base frame rotation about z relative to the table frame
  std::vector<JointSpec> joints;
  /// Centre of the probe tip in the last link's frame. The probe axis runs from this point to
  /// the last link's origin (the last link's +z axis if the offset is zero).
  Vec3 tool_offset_m;
  /// Radius of the probe's spherical tip.
  double tip_radius_m = 0.002;
  /// Lateral stiffness of the probe itself (in series with the arm), N/m.
  double probe_stiffness_n_per_m = 20000.0;
  /// Joint positions of the safe home pose.
  JointVector home_rad;
};

}  // namespace contourd::tracker
