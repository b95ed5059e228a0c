#pragma once
/// @file
/// The arm model: an ArmSpec read from URDF (target contourd::arm_model, which carries the URDF
/// parser stack so the tracker's algorithm does not), and the default arm compiled in.

#include <string_view>

#include "contourd/tracker/arm_spec.hpp"

namespace contourd::tracker {

/// Parses a URDF document describing a serial chain of revolute joints ending in a link named
/// `tool_link` (the probe tip's centre is that link's origin, or the origin of a fixed joint's
/// child named so). Stiffnesses and masses not present in URDF take the defaults of JointSpec.
/// @throws std::invalid_argument naming the element and the problem (not a chain, a joint type
/// other than revolute/fixed, missing limits, more than kMaxJoints joints, unparsable XML).
ArmSpec parse_urdf(std::string_view urdf_xml, std::string_view tool_link = "probe_tip");

/// The shipped default arm: 5 revolute joints (base yaw, shoulder pitch, elbow pitch, wrist
/// pitch, wrist roll), the paper's kind of 5-DOF arm, with stiffnesses chosen so a 3 N contact
/// deflects the tip by well over 0.1 mm/N along the arm's radial axis. Reaches every probe
/// position with |x|, |y| <= 150 mm at tracing height with the probe vertical.
ArmSpec default_arm();

/// The URDF text of the default arm (the same description default_arm() returns).
std::string_view default_arm_urdf();

}  // namespace contourd::tracker
