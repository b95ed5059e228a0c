#pragma once
/// @file
/// The device lifecycle written once (as ros2_control's): the transition guards of configure /
/// activate / deactivate / cleanup / reset, the state, the fault ledger and last error, and the
/// log prefix. A driver's implementation derives from LifecycleDevice and overrides the on_*
/// hooks; its public Device methods forward to the ones here.
///
/// Guards: configure() only from unconfigured, activate() only from inactive (active: no-op),
/// reset() only in fault (otherwise a no-op, so an active device keeps running). A hook that
/// returns an error leaves the state to the hook (it may have faulted). check_link() runs
/// before configure and activate: a device that knows its link is down faults there.

#include <algorithm>
#include <atomic>
#include <mutex>
#include <string>
#include <system_error>
#include <vector>

#include "contourd/drivers/device.hpp"
#include "contourd/drivers/mailbox.hpp"

namespace contourd::drivers {

/// Where a device's guards differ from the drivers' (the simulator's devices).
struct LifecycleGuards {
  /// configure() of a configured (inactive or active) device succeeds and changes nothing.
  bool configure_again_ok = false;
  /// cleanup() in fault is refused (operation_not_permitted) instead of unconfiguring.
  bool cleanup_refused_in_fault = false;
};

class LifecycleDevice {
 public:
  LifecycleDevice(std::string log_prefix, LogSink sink, LifecycleGuards guards = {})
      : prefix_(std::move(log_prefix)), sink_(std::move(sink)), guards_(guards) {}
  virtual ~LifecycleDevice() = default;
  LifecycleDevice(const LifecycleDevice&) = delete;
  LifecycleDevice& operator=(const LifecycleDevice&) = delete;

  std::error_code configure() {
    if (auto ec = check_link()) return ec;
    if (state != DeviceState::kUnconfigured) {
      const bool again = guards_.configure_again_ok && state != DeviceState::kFault;
      return again ? std::error_code{} : not_permitted();
    }
    if (auto ec = on_configure()) return ec;
    state = DeviceState::kInactive;
    return {};
  }
  std::error_code activate() {
    if (auto ec = check_link()) return ec;
    if (state == DeviceState::kActive) return {};
    if (state != DeviceState::kInactive) return not_permitted();
    return enter_active();
  }
  std::error_code deactivate() {
    was_active = false;
    if (auto ec = on_deactivate()) return ec;
    if (state == DeviceState::kActive) {
      state = DeviceState::kInactive;
      on_inactive();
    }
    return {};
  }
  std::error_code cleanup() {
    if (guards_.cleanup_refused_in_fault && state == DeviceState::kFault) return not_permitted();
    on_cleanup();
    was_active = false;
    state = DeviceState::kUnconfigured;
    return {};
  }
  std::error_code reset() {
    if (state != DeviceState::kFault) return {};
    log(kLogNotice, "reset: " + last_error());
    return on_reset(was_active);
  }
  [[nodiscard]] DeviceState current_state() const noexcept { return state.load(); }

  /// The faults since the last clear_faults() ("; "-joined), else the current error.
  [[nodiscard]] std::string last_error() const {
    std::lock_guard lock(error_mutex_);
    std::string s;
    for (const auto& f : faults_) s += (s.empty() ? "" : "; ") + f;
    return s.empty() ? error_ : s;
  }
  /// The current, non-latched error or condition (a failed bring-up, a saturation), with the
  /// kind a force table gives it (force_fault()).
  void set_error(const std::string& text, ForceFault kind = ForceFault::kNone) {
    std::lock_guard lock(error_mutex_);
    error_ = text;
    error_kind_ = kind;
  }
  /// The kind of the condition last_error() describes: the current error's, unless latched
  /// faults (which carry no kind) take its place.
  [[nodiscard]] ForceFault force_fault() const {
    std::lock_guard lock(error_mutex_);
    return faults_.empty() ? error_kind_ : ForceFault::kNone;
  }
  [[nodiscard]] std::string error() const {
    std::lock_guard lock(error_mutex_);
    return error_;
  }
  /// Latches a fault: kept in the ledger until clear_faults() (the same text once), the state
  /// goes from active or inactive to fault, and "fault: TEXT" is logged. Returns false when the
  /// text was latched already.
  bool latch_fault(const std::string& text) {
    if (!record_fault(text)) return false;
    const auto s = state.load();
    if (s == DeviceState::kActive || s == DeviceState::kInactive) state = DeviceState::kFault;
    log(kLogError, "fault: " + text);
    return true;
  }
  /// Adds to the ledger only (no state change, no log). Returns false when already there.
  bool record_fault(const std::string& text) {
    std::lock_guard lock(error_mutex_);
    if (std::find(faults_.begin(), faults_.end(), text) != faults_.end()) return false;
    faults_.push_back(text);
    return true;
  }
  [[nodiscard]] bool has_faults() const {
    std::lock_guard lock(error_mutex_);
    return !faults_.empty();
  }
  void clear_faults() {
    std::lock_guard lock(error_mutex_);
    faults_.clear();
  }

  /// A log line with the device's prefix ("ft300 /dev/ttyUSB1: ...").
  void log(int level, const std::string& line) const {
    if (sink_) sink_(level, prefix_ + line);
  }
  [[nodiscard]] const std::string& log_prefix() const noexcept { return prefix_; }

  /// Lifecycle state: the lifecycle thread moves it; a driver's I/O thread may move it to
  /// fault (and, after a reconnect, back).
  std::atomic<DeviceState> state{DeviceState::kUnconfigured};
  /// Active before the fault or deactivate (reset() goes back to active). Lifecycle thread.
  bool was_active = false;

 protected:
  /// Before configure and activate: an error (after faulting) when the link is known down.
  virtual std::error_code check_link() { return {}; }
  /// configure: bring the link up and check the device. Success: inactive.
  virtual std::error_code on_configure() = 0;
  /// activate (and a reset that goes back to active): success: active, then on_active().
  virtual std::error_code on_activate() = 0;
  /// Runs once the state is active (start the cyclic I/O, log).
  virtual void on_active() {}
  /// deactivate: safe stop. Success: an active device becomes inactive, then on_inactive().
  virtual std::error_code on_deactivate() = 0;
  virtual void on_inactive() {}
  /// cleanup: release the link; the state becomes unconfigured whatever happens.
  virtual void on_cleanup() = 0;
  /// reset in fault: recover; sets the state it ends in. `reactivate`: it was active.
  virtual std::error_code on_reset(bool reactivate) = 0;

  /// on_activate(), then active (remembered for reset) and on_active().
  std::error_code enter_active() {
    if (auto ec = on_activate()) return ec;
    state = DeviceState::kActive;
    was_active = true;
    on_active();
    return {};
  }

 private:
  static std::error_code not_permitted() {
    return std::make_error_code(std::errc::operation_not_permitted);
  }

  std::string prefix_;
  LogSink sink_;
  LifecycleGuards guards_;
  mutable std::mutex error_mutex_;
  std::vector<std::string> faults_;
  std::string error_;
  ForceFault error_kind_ = ForceFault::kNone;
};

}  // namespace contourd::drivers
