#pragma once
/// @file
/// The hardware backend: an arm driver and a force-table driver that do their own I/O, and the
/// steady clock their samples are stamped with. Real time (not lock-step): advance() does nothing.

#include <memory>
#include <stdexcept>
#include <string>

#include "contourd/drivers/device.hpp"
#include "contourd/drivers/mailbox.hpp"

namespace contourd::drivers {

class HardwareBackend final : public Backend {
 public:
  /// `clock` must be the one the drivers were configured with (their configs' default is
  /// SteadyClock::instance(), as here). @throws std::invalid_argument for a null device.
  HardwareBackend(std::unique_ptr<Arm> arm, std::unique_ptr<ForceSensor> force,
                  const Clock& clock = SteadyClock::instance())
      : arm_(std::move(arm)), force_(std::move(force)), clock_(clock) {
    if (!arm_ || !force_)
      throw std::invalid_argument("HardwareBackend: arm and force sensor are required");
  }
  [[nodiscard]] Arm& arm() noexcept override { return *arm_; }
  [[nodiscard]] ForceSensor& force_sensor() noexcept override { return *force_; }
  [[nodiscard]] const Clock& clock() const noexcept override { return clock_; }
  [[nodiscard]] std::string name() const override { return "hardware"; }

 private:
  std::unique_ptr<Arm> arm_;
  std::unique_ptr<ForceSensor> force_;
  const Clock& clock_;
};

}  // namespace contourd::drivers
