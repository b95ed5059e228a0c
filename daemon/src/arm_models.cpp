#include "contourd/daemon/arm_models.hpp"

#include <fmt/format.h>

#include <stdexcept>

#include "contourd/calib/kinematic_fit.hpp"

namespace contourd::daemon {

tracker::ArmSpec calibrated_arm(const tracker::ArmSpec& nominal, const CalibrationRecord& r) {
  return calib::apply_parameters(nominal, r.stiffness_nm_per_rad, r.probe_stiffness_n_per_m,
                                 r.zero_offset_rad, r.origin_error_m, r.tool_offset_error_m,
                                 r.tip_radius_error_m, r.dead_band_rad);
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
