// Applying identified parameters to an arm description: the one place that says what each
// parameter means, so the fits, the store and the daemon's active model agree.

#include <cmath>
#include <stdexcept>
#include <string>

#include "contourd/calib/compliance_fit.hpp"
#include "contourd/calib/kinematic_fit.hpp"

namespace contourd::calib {
namespace {

void check_size(std::size_t got, std::size_t joints, const char* what) {
  if (got != 0 && got != joints) {
    throw std::invalid_argument(std::string("apply_parameters: ") + what + " has " +
                                std::to_string(got) + " values for an arm of " +
                                std::to_string(joints) +
                                " joints; give one per joint (base first) or none for nominal");
  }
}

}  // namespace

ArmSpec apply_parameters(const ArmSpec& nominal, std::span<const double> stiffness_nm_per_rad,
                         double probe_stiffness_n_per_m, std::span<const double> zero_offset_rad,
                         std::span<const Vec3> origin_error_m, const Vec3& tool_offset_error_m,
                         double tip_radius_error_m, std::span<const double> dead_band_rad) {
  const std::size_t n = nominal.joints.size();
  check_size(stiffness_nm_per_rad.size(), n, "stiffness_nm_per_rad");
  check_size(zero_offset_rad.size(), n, "zero_offset_rad");
  check_size(origin_error_m.size(), n, "origin_error_m");
  check_size(dead_band_rad.size(), n, "dead_band_rad");
  ArmSpec a = nominal;
  for (std::size_t i = 0; i < stiffness_nm_per_rad.size(); ++i) {
    if (!(stiffness_nm_per_rad[i] > 0.0)) {
      throw std::invalid_argument("apply_parameters: stiffness of joint " + std::to_string(i + 1) +
                                  " is " + std::to_string(stiffness_nm_per_rad[i]) +
                                  " N*m/rad; it must be > 0");
    }
    a.joints[i].stiffness_nm_per_rad = stiffness_nm_per_rad[i];
  }
  // 0 keeps the nominal probe: a compliance-only calibration may leave it out.
  if (probe_stiffness_n_per_m < 0.0) {
    throw std::invalid_argument("apply_parameters: probe stiffness " +
                                std::to_string(probe_stiffness_n_per_m) +
                                " N/m is negative; give a value > 0, or 0 for nominal");
  }
  if (probe_stiffness_n_per_m > 0.0) a.probe_stiffness_n_per_m = probe_stiffness_n_per_m;
  for (std::size_t i = 0; i < zero_offset_rad.size(); ++i) {
    a.joints[i].zero_offset_rad = nominal.joints[i].zero_offset_rad + zero_offset_rad[i];
  }
  for (std::size_t i = 0; i < origin_error_m.size(); ++i) {
    a.joints[i].origin_xyz_m = nominal.joints[i].origin_xyz_m + origin_error_m[i];
  }
  for (std::size_t i = 0; i < dead_band_rad.size(); ++i) {
    if (!(dead_band_rad[i] >= 0.0 && std::isfinite(dead_band_rad[i]))) {
      throw std::invalid_argument("apply_parameters: dead band of joint " + std::to_string(i + 1) +
                                  " is " + std::to_string(dead_band_rad[i]) +
                                  " rad; it must be finite and >= 0 (0: none)");
    }
    a.joints[i].dead_band_rad = dead_band_rad[i];
  }
  a.tool_offset_m = nominal.tool_offset_m + tool_offset_error_m;
  a.tip_radius_m = nominal.tip_radius_m + tip_radius_error_m;
  if (!(a.tip_radius_m > 0.0)) {
    throw std::invalid_argument(
        "apply_parameters: tip radius error " + std::to_string(tip_radius_error_m) +
        " m leaves no tip (nominal radius " + std::to_string(nominal.tip_radius_m) + " m)");
  }
  return a;
}

ArmSpec with_compliance(const ArmSpec& arm, const ComplianceResult& c) {
  if (!c.ok) return arm;
  return apply_parameters(arm, c.stiffness_nm_per_rad, c.probe_stiffness_n_per_m, {}, {}, {}, 0.0);
}

}  // namespace contourd::calib
