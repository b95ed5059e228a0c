// Placeholder while the ATI CAN driver lands (issue 7): validate() is real, the factory refuses.
#include "contourd/drivers/ati/force_driver.hpp"

#include <cmath>
#include <stdexcept>
#include <string>

#include "contourd/drivers/ati/netft_can.hpp"

namespace contourd::drivers::ati {

void validate(const AtiCanConfig& c) {
  auto positive = [](double v, const char* name) {
    if (!(v > 0.0) || !std::isfinite(v)) {
      throw std::invalid_argument(std::string("ati can: ") + name + " must be > 0 (is " +
                                  std::to_string(v) + ")");
    }
  };
  if (c.bus.empty()) throw std::invalid_argument("ati can: bus is empty (\"can0\" or \"unix:PATH\")");
  if (c.base_id > kMaxBaseId) {
    throw std::invalid_argument("ati can: base_id " + std::to_string(c.base_id) +
                                " leaves no room for the replies at base + 5, base + 6 (max 0x7F9)");
  }
  positive(c.counts_per_force, "counts_per_force");
  positive(c.counts_per_torque, "counts_per_torque");
  positive(c.poll_period_s, "poll_period_s");
  positive(c.stale_timeout_s, "stale_timeout_s");
  if (c.stale_timeout_s <= c.poll_period_s) {
    throw std::invalid_argument("ati can: stale_timeout_s must exceed poll_period_s");
  }
  positive(c.box_sample_rate_hz, "box_sample_rate_hz");
  for (double v : c.xy_matrix) {
    if (!std::isfinite(v)) throw std::invalid_argument("ati can: xy_matrix must be finite");
  }
  if (c.z_sign != 1.0 && c.z_sign != -1.0) throw std::invalid_argument("ati can: z_sign must be +1 or -1");
}

std::unique_ptr<ForceSensor> make_ati_can_sensor(AtiCanConfig config) {
  validate(config);
  throw std::runtime_error("ati can on " + config.bus + ": driver not built yet (issue 7 in progress)");
}

}  // namespace contourd::drivers::ati
