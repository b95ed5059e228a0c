#pragma once
/// @file
/// Global registration of a reference outline onto measured points (a full trace of a placed
/// part): the pose that carries the reference onto them, found without a starting guess.
/// Pure; allocates; not for the tracker thread.

#include <numbers>
#include <span>
#include <vector>

#include "contourd/fit/outline.hpp"

namespace contourd::fit {

struct RegisterOptions {
  double rotation_step_rad = 2.0 * std::numbers::pi / 180.0;  ///< of the initial rotation sweep
  int icp_iterations = 50;
  /// Other poses whose RMS is within this ratio of the best's are alternatives (symmetry).
  double symmetric_rms_ratio = 1.2;
  /// Fraction of the measured points (the largest residuals) left out of each ICP step, so a
  /// local difference (flash, a chip) does not pull the pose.
  double trim_fraction = 0.2;
};

struct Registration {
  Pose2 pose;                               ///< carries `reference` onto `measured`
  double rms_m = 0.0;                       ///< of the measured points against the moved reference
  bool determined[3] = {true, true, true};  ///< x, y, theta
  std::vector<Pose2> alternatives;          ///< other poses within symmetric_rms_ratio of the best
};

/// Global: initial alignment over all rotations (centroids, then a rotation sweep), then ICP
/// (point-to-line). Pose taken: the best, or among equally good ones the nearest to `near`.
/// @throws std::invalid_argument with fewer than 3 measured points or a non-finite one.
Registration register_outline(const Outline& reference, std::span<const Vec2> measured_m,
                              const Pose2& near = {}, const RegisterOptions& options = {});

}  // namespace contourd::fit
