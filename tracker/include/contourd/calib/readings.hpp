#pragma once
/// @file
/// What the calibration fits take: loaded touch readings grouped by contact point. SI units
/// throughout (m, rad, N); joints are 1-based only in parameter names ("stiffness_j5").

#include <cstddef>
#include <vector>

#include "contourd/tracker/arm_spec.hpp"
#include "contourd/tracker/types.hpp"

namespace contourd::calib {

using tracker::ArmSpec;
using tracker::JointVector;
using tracker::Vec2;
using tracker::Vec3;

/// One loaded reading: the measured joints (encoder angles) and the bias-corrected force the
/// probe feels from the part, table frame.
struct Reading {
  JointVector q_rad;
  Vec2 f_n;
  /// Added to the tip centre at rest beyond C(q) F: what the wall's unmeasured vertical friction
  /// force bends the arm by (set_z_friction_offsets); zero when it is not modelled.
  Vec2 offset_m;
};

/// Readings at one fixed contact point on solid `solid` (one touch loaded to several forces).
struct ContactGroup {
  std::size_t solid = 0;
  std::vector<Reading> readings;
  /// The wall's outward unit normal at the contact, table frame (set_contact_normals); zero:
  /// the compliance fit takes the direction of the group's mean force, which friction along the
  /// wall tilts.
  Vec2 normal;
};

}  // namespace contourd::calib
