#pragma once
/// @file
/// The deviation of one outline from a reference along the reference's outward normal, and the
/// stretches where it exceeds a tolerance (flash stands out, a chip stands in), only where both
/// outlines were measured. Pure; allocates.

#include <vector>

#include "contourd/fit/outline.hpp"

namespace contourd::fit {

/// At one reference point: + where the other outline stands outside the reference.
struct Deviation {
  double s_m;
  Vec2 p_m;
  double d_m;
  /// false: not compared here (the reference's own normal or the other's crossing lies on a gap
  /// between measured points); d_m is then 0 and the station counts in no figure.
  bool measured = true;
};

struct Feature {
  enum class Kind { kOut, kIn } kind;
  Vec2 peak_m;      ///< the reference point at the largest |deviation| of the stretch
  double s_m;       ///< arc length of the peak on the reference
  double length_m;  ///< along the reference, where |deviation| > tolerance
  double height_m;  ///< the largest |deviation| of the stretch (positive)
};

struct Comparison {
  std::vector<Deviation> deviations;              ///< one per reference point
  double rms_m = 0, max_out_m = 0, max_in_m = 0;  ///< max_in_m is positive (a depth)
  std::vector<Feature> features;                  ///< largest first
  /// Reference length not compared: its own gaps and the stations marked not measured.
  double unmeasured_length_m = 0.0;
};

struct CompareOptions {
  /// An edge longer than this many times its outline's median edge is a gap (a chord the tracer
  /// drew across a corner without points), not a measured stretch of surface.
  double gap_ratio = 4.0;
  /// ... and longer than this, so a coarsely sampled but uniform outline has no gaps.
  double gap_min_m = 0.001;
  /// An edge ending at a point where the outline turns more than this is a chord across a
  /// corner, not measured surface either. A polygon whose vertices are the true corners (not a
  /// trace) wants pi here.
  double corner_turn_rad = 45.0 * 3.14159265358979323846 / 180.0;
  /// Two stretches of the same kind closer than this (along the reference, measured in between)
  /// are one feature: a defect the other outline's sampling split. About the tip radius.
  double merge_gap_m = 0.002;
};

/// `other` already in the reference's frame.
/// @throws std::invalid_argument for a tolerance that is not positive and finite, or options
/// that are not (gap_ratio >= 1, gap_min_m >= 0, merge_gap_m >= 0, corner_turn_rad > 0).
Comparison compare_outlines(const Outline& reference, const Outline& other, double tolerance_m,
                            const CompareOptions& options = {});

}  // namespace contourd::fit
