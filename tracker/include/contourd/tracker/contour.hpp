#pragma once
/// @file
/// The recorded contour point.

#include <cstdint>

#include "contourd/tracker/types.hpp"

namespace contourd::tracker {

/// One recorded contact point. Positions in the table frame.
struct ContourPoint {
  std::uint32_t seq = 0;  ///< 0, 1, 2, ... in recording order
  double t_s = 0.0;       ///< tracker time since the trace started
  /// Compensated contact point: FK(q) + C(q) F + r_tip n.
  Vec2 p_m;
  /// Raw contact point: FK(q) + r_tip n (joint sensors and tip radius alone).
  Vec2 p_raw_m;
  /// Bias-corrected horizontal force as measured by the table (the force on the part; the
  /// force on the probe is its opposite), N.
  Vec2 f_table_n;
  /// Unit surface normal pointing into the part (friction tilt removed), table frame.
  Vec2 n_in;
  /// Measured joint positions (motor-side encoders), rad.
  JointVector q_rad;
};

}  // namespace contourd::tracker
