#pragma once
/// @file
/// The arm models the daemon uses: the nominal one and the calibrated ones it has made active.
/// The tracker thread holds a pointer to the model in use, so every Kinematics made here stays
/// alive until ArmModels is destroyed (after the tracker thread has stopped).

#include <cstdint>
#include <functional>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "contourd/daemon/store.hpp"
#include "contourd/tracker/kinematics.hpp"

namespace contourd::daemon {

/// The nominal arm with a stored calibration's parameters applied (calib::apply_parameters):
/// joint stiffnesses, probe stiffness, joint zero offsets, joint origin errors, tool offset and
/// tip radius errors (a list left empty keeps the nominal values).
/// @throws std::invalid_argument naming a list whose length does not match the arm's joints or
/// a value that leaves no valid arm.
[[nodiscard]] tracker::ArmSpec calibrated_arm(const tracker::ArmSpec& nominal,
                                              const CalibrationRecord& r);

/// Thread: the I/O thread.
class ArmModels {
 public:
  /// Hands a model to the tracker thread; false and `why` if it cannot take it now (moving).
  using Swap = std::function<bool(const tracker::Kinematics&, std::string& why)>;

  /// @throws std::invalid_argument as Kinematics does.
  explicit ArmModels(tracker::ArmSpec nominal);
  ~ArmModels();
  ArmModels(const ArmModels&) = delete;
  ArmModels& operator=(const ArmModels&) = delete;

  /// Where activate() sends a model; without one (before the tracker thread runs, in tests)
  /// only this side changes.
  void set_swap(Swap swap) { swap_ = std::move(swap); }

  [[nodiscard]] const tracker::Kinematics& nominal() const noexcept { return *models_.front(); }
  [[nodiscard]] const tracker::Kinematics& active() const noexcept { return *active_; }
  /// 0: the nominal model.
  [[nodiscard]] std::int64_t active_id() const noexcept { return active_id_; }
  /// "none" or "cal-<id>", as contours and locations record it.
  [[nodiscard]] std::string active_name() const;

  /// Builds the model of a done, ok record and makes it active, on the tracker thread too (only
  /// while it is idle: false and `why` otherwise, nothing changed). A record with id 0 makes
  /// the nominal model active.
  bool activate(const CalibrationRecord& r, std::string& why);

 private:
  std::vector<std::unique_ptr<const tracker::Kinematics>> models_;  ///< [0]: nominal
  const tracker::Kinematics* active_ = nullptr;
  std::int64_t active_id_ = 0;
  Swap swap_;
};

/// "none" for 0, else "cal-<id>".
[[nodiscard]] std::string calibration_name(std::int64_t id);

}  // namespace contourd::daemon
