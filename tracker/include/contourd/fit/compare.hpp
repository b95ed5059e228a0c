#pragma once
/// @file
/// The deviation of one outline from a reference along the reference's outward normal, and the
/// stretches where it exceeds a tolerance (flash stands out, a chip stands in). Pure; allocates.

#include <vector>

#include "contourd/fit/outline.hpp"

namespace contourd::fit {

/// At one reference point: + where the other outline stands outside the reference.
struct Deviation {
  double s_m;
  Vec2 p_m;
  double d_m;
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
};

/// `other` already in the reference's frame.
/// @throws std::invalid_argument for a tolerance that is not positive and finite.
Comparison compare_outlines(const Outline& reference, const Outline& other, double tolerance_m);

}  // namespace contourd::fit
