#include "contourd/daemon/arm_models.hpp"

#include <fmt/format.h>

#include <stdexcept>

namespace contourd::daemon {

namespace {

void check_length(const char* what, std::size_t n, std::size_t joints) {
  if (n != 0 && n != joints)
    throw std::invalid_argument(fmt::format(
        "calibration: {} has {} values for an arm of {} joints; it was made on another arm", what,
        n, joints));
}

}  // namespace

tracker::ArmSpec calibrated_arm(const tracker::ArmSpec& nominal, const CalibrationRecord& r) {
  const std::size_t n = nominal.joints.size();
  check_length("stiffness_nm_per_rad", r.stiffness_nm_per_rad.size(), n);
  check_length("zero_offset_rad", r.zero_offset_rad.size(), n);
  check_length("origin_error_m", r.origin_error_m.size(), n);
  tracker::ArmSpec arm = nominal;
  for (std::size_t j = 0; j < r.stiffness_nm_per_rad.size(); ++j)
    arm.joints[j].stiffness_nm_per_rad = r.stiffness_nm_per_rad[j];
  for (std::size_t j = 0; j < r.origin_error_m.size(); ++j)
    arm.joints[j].origin_xyz_m = arm.joints[j].origin_xyz_m + r.origin_error_m[j];
  if (r.probe_stiffness_n_per_m > 0.0) arm.probe_stiffness_n_per_m = r.probe_stiffness_n_per_m;
  arm.tool_offset_m = arm.tool_offset_m + r.tool_offset_error_m;
  arm.tip_radius_m += r.tip_radius_error_m;
  return arm;
}

std::string calibration_name(std::int64_t id) {
  return id == 0 ? std::string("none") : fmt::format("cal-{}", id);
}

ArmModels::ArmModels(tracker::ArmSpec nominal) {
  models_.push_back(std::make_unique<const tracker::Kinematics>(std::move(nominal)));
  active_ = models_.front().get();
}

ArmModels::~ArmModels() = default;

std::string ArmModels::active_name() const { return calibration_name(active_id_); }

bool ArmModels::activate(const CalibrationRecord& r, std::string& why) {
  const tracker::Kinematics* model = models_.front().get();
  std::unique_ptr<const tracker::Kinematics> made;
  if (r.id != 0) {
    if (!r.done) {
      why = fmt::format("calibration {} is still running", r.id);
      return false;
    }
    if (!r.ok) {
      why = fmt::format("calibration {} was refused: {}", r.id, r.message);
      return false;
    }
    try {
      made = std::make_unique<const tracker::Kinematics>(calibrated_arm(nominal().spec(), r));
    } catch (const std::exception& e) {
      why = e.what();
      return false;
    }
    model = made.get();
  }
  if (swap_ && !swap_(*model, why)) return false;
  // Kept even when it replaces nothing: the tracker thread may still point at it.
  if (made) models_.push_back(std::move(made));
  active_ = model;
  active_id_ = r.id;
  return true;
}

}  // namespace contourd::daemon
