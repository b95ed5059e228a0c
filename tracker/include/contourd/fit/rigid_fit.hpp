#pragma once
/// @file
/// Least-squares fit of a rigid planar pose carrying a known outline onto measured contact
/// points, with the covariance of the result and the residuals. Pure: no I/O, no threads; not
/// for the tracker thread (it allocates).

#include <array>
#include <cstddef>
#include <optional>
#include <span>
#include <vector>

#include "contourd/fit/outline.hpp"

namespace contourd::fit {

struct FitOptions {
  int max_iterations = 50;
  double measurement_sigma_m = 2e-5;  ///< prior sigma of one touch along the normal
  double huber_m = 0.0;               ///< 0: plain least squares; > 0: Huber weights beyond it
};

struct FitResult {
  Pose2 pose;
  /// x, y (m), theta (rad): sigma^2 (J^T J)^-1 with sigma = max(prior, a-posteriori). Rows and
  /// columns of an undetermined component are zero.
  double covariance[3][3] = {};
  /// 1 sigma; 0 for an undetermined component, infinite while the touches (too few, or all on
  /// one line) do not fix a component the outline would.
  double sigma_x_m = 0, sigma_y_m = 0, sigma_theta_rad = 0;
  /// x, y, theta fixed by the touches and the outline; an undetermined one is held at its
  /// initial value.
  bool determined[3] = {true, true, true};
  std::vector<double> residuals_m;  ///< per contact: signed distance from the fitted outline
  double rms_m = 0.0;
  std::size_t worst = 0;  ///< index of the largest |residual|
  int iterations = 0;
  bool converged = false;
  /// The sigma used for the covariance (the larger of the prior and the a-posteriori).
  double sigma_used_m = 0.0;
};

/// Levenberg-Marquardt (Eigen) of the pose carrying `reference` onto the contacts: the residual
/// of contact i is its signed distance (+ outside) from `reference.transformed(pose)`.
/// With no contacts the result is `initial`, not converged.
FitResult fit_rigid(const Outline& reference, std::span<const Vec2> contacts_m,
                    const Pose2& initial, const FitOptions& options = {});

/// Which pose components the outline as a whole can fix (false: a disc's rotation), from the
/// information matrix of the outline sampled densely along its arc length: a component is
/// undetermined where that matrix, with the rotation scaled by the outline's radius of gyration,
/// has an eigenvalue below `ratio_min` of the largest. Pose-independent.
[[nodiscard]] std::array<bool, 3> outline_determined(const Outline& reference,
                                                     double ratio_min = 1e-2);

/// A Gaussian prior on the pose (a rough placement): regularises a fit with fewer touches than
/// components. Not part of fit_rigid's answer; the locate planner uses it to plan.
struct PosePrior {
  Pose2 mean;
  double sigma_xy_m = 0.030;
  double sigma_theta_rad = 0.35;
};

/// fit_rigid with only the components in `free` adjusted (the others held at `initial`) and an
/// optional prior added to the cost (the covariance then includes it). fit_rigid is this with the
/// outline's own undetermined components fixed and no prior.
FitResult fit_rigid_with(const Outline& reference, std::span<const Vec2> contacts_m,
                         const Pose2& initial, const std::array<bool, 3>& free,
                         const std::optional<PosePrior>& prior, const FitOptions& options = {});

}  // namespace contourd::fit
