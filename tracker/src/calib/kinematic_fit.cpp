#include "contourd/calib/kinematic_fit.hpp"

namespace contourd::calib {

KinematicResult fit_kinematics(const ArmSpec& arm, std::span<const std::vector<Vec2>> solids_m,
                               std::span<const ContactGroup> groups,
                               const KinematicOptions& options) {
  (void)solids_m;
  (void)groups;
  (void)options;
  KinematicResult r;
  r.message = "not built yet";
  r.calibrated = arm;
  return r;
}

}  // namespace contourd::calib
