#pragma once
/// @file
/// Kinematic calibration: joint zero offsets, in-plane joint origin errors, the tool offset and
/// the tip radius, fitted by Levenberg-Marquardt to loaded touches of solids of known outline.

#include <span>
#include <string>
#include <vector>

#include "contourd/calib/readings.hpp"

namespace contourd::calib {

struct KinematicOptions {
  int max_iterations = 50;
  /// RMS residual above this after the fit: the touched solids are not the ones described.
  double residual_max_m = 3e-4;
  /// Condition number of the scaled Jacobian of the identifiable parameters above this: refused.
  double condition_max = 1e6;
  /// Standard deviation of a touch's residual (encoder and force noise, surface finish): weighs
  /// the touches against the parameters' priors.
  double touch_sigma_m = 2e-5;
  /// Fit again with the residuals' RMS as the noise where they are larger (a stronger pull
  /// towards nominal where the model leaves much unexplained). The posterior errors are always
  /// widened by the residuals.
  bool widen_noise = false;
};

struct KinematicResult {
  bool ok = false;
  std::string message;
  std::vector<double> zero_offset_rad, zero_offset_sigma_rad;  ///< per joint
  std::vector<Vec3> origin_error_m;                            ///< per joint, added to origin_xyz_m
  Vec3 tool_offset_error_m;
  double tip_radius_error_m = 0;
  /// Per joint: the dead band (backlash, whole width) the loaded touches show, and its error;
  /// `calibrated` carries it (JointSpec::dead_band_rad). Zero for a joint not fitted.
  std::vector<double> dead_band_rad, dead_band_sigma_rad;
  std::vector<std::string> unidentifiable, warnings;
  double condition_number = 0, residual_before_m = 0, residual_after_m = 0;
  ArmSpec calibrated;  ///< `arm` with all of it applied
};

/// Maximum a posteriori LM over the parameters, each with a prior about nominal: residual of each
/// reading = signed distance of FK(q) + C(q)F plus the joints' dead bands (the tip centre at
/// rest, Kinematics::deflection_xy) from solids_m[group.solid] minus the tip radius. The bands
/// are fitted from none, whatever `arm` carries.
KinematicResult fit_kinematics(const ArmSpec& arm, std::span<const std::vector<Vec2>> solids_m,
                               std::span<const ContactGroup> groups,
                               const KinematicOptions& options = {});

/// The arm with a stored calibration's parameters applied (what the daemon makes active).
/// Stiffnesses and dead bands (whole widths, rad, >= 0) replace the nominal's, the others are
/// added to it; an empty list keeps the nominal's values.
/// @throws std::invalid_argument for a list of the wrong length or a value that makes no arm.
ArmSpec apply_parameters(const ArmSpec& nominal, std::span<const double> stiffness_nm_per_rad,
                         double probe_stiffness_n_per_m, std::span<const double> zero_offset_rad,
                         std::span<const Vec3> origin_error_m, const Vec3& tool_offset_error_m,
                         double tip_radius_error_m, std::span<const double> dead_band_rad = {});

}  // namespace contourd::calib
