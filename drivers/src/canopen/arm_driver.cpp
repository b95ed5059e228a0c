// Placeholder while the CANopen master lands (issue 7): the factory refuses with a clear error.
#include <stdexcept>

#include "contourd/drivers/canopen/arm_driver.hpp"

namespace contourd::drivers::canopen {

std::unique_ptr<Arm> make_canopen_arm(CanopenArmConfig config) {
  validate(config);
  throw std::runtime_error("canopen arm on " + config.bus + ": driver not built yet (issue 7 in progress)");
}

}  // namespace contourd::drivers::canopen
