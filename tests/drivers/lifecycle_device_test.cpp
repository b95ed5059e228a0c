// LifecycleDevice: the transition guards, the hooks they call, the fault ledger and the log
// prefix, on a scripted device (each hook's result set by the test).
#include "contourd/drivers/lifecycle_device.hpp"

#include <gtest/gtest.h>

#include <string>
#include <system_error>
#include <vector>

namespace {

using contourd::drivers::DeviceState;
using contourd::drivers::ForceFault;
using contourd::drivers::LifecycleDevice;
using contourd::drivers::LifecycleGuards;

contourd::drivers::LogSink sink(std::vector<std::string>* lines) {
  return [lines](int, std::string line) { lines->push_back(std::move(line)); };
}

class ScriptedDevice final : public LifecycleDevice {
 public:
  explicit ScriptedDevice(std::vector<std::string>* lines, LifecycleGuards guards = {})
      : LifecycleDevice("dev: ", sink(lines), guards) {}

  std::error_code configure_result, activate_result, deactivate_result, reset_result, link;
  std::vector<std::string> calls;
  bool reset_reactivate = false;

 private:
  std::error_code check_link() override { return link; }
  std::error_code on_configure() override {
    calls.push_back("configure");
    return configure_result;
  }
  std::error_code on_activate() override {
    calls.push_back("activate");
    return activate_result;
  }
  void on_active() override { calls.push_back("active"); }
  std::error_code on_deactivate() override {
    calls.push_back("deactivate");
    return deactivate_result;
  }
  void on_inactive() override { calls.push_back("inactive"); }
  void on_cleanup() override { calls.push_back("cleanup"); }
  std::error_code on_reset(bool reactivate) override {
    calls.push_back("reset");
    reset_reactivate = reactivate;
    if (!reset_result) state = reactivate ? DeviceState::kActive : DeviceState::kInactive;
    return reset_result;
  }
};

const std::error_code kIo = std::make_error_code(std::errc::io_error);
const std::error_code kNotPermitted = std::make_error_code(std::errc::operation_not_permitted);

TEST(LifecycleDeviceTest, GoesThroughConfigureActivateDeactivateCleanup) {
  std::vector<std::string> lines;
  ScriptedDevice d(&lines);
  EXPECT_EQ(d.current_state(), DeviceState::kUnconfigured);
  EXPECT_FALSE(d.configure());
  EXPECT_EQ(d.current_state(), DeviceState::kInactive);
  EXPECT_FALSE(d.activate());
  EXPECT_EQ(d.current_state(), DeviceState::kActive);
  EXPECT_TRUE(d.was_active);
  EXPECT_FALSE(d.deactivate());
  EXPECT_EQ(d.current_state(), DeviceState::kInactive);
  EXPECT_FALSE(d.was_active);
  EXPECT_FALSE(d.cleanup());
  EXPECT_EQ(d.current_state(), DeviceState::kUnconfigured);
  EXPECT_EQ(d.calls, (std::vector<std::string>{"configure", "activate", "active", "deactivate",
                                               "inactive", "cleanup"}));
}

TEST(LifecycleDeviceTest, RefusesConfigureOfAConfiguredDeviceAndActivateOfAnUnconfiguredOne) {
  std::vector<std::string> lines;
  ScriptedDevice d(&lines);
  EXPECT_EQ(d.activate(), kNotPermitted);
  ASSERT_FALSE(d.configure());
  EXPECT_EQ(d.configure(), kNotPermitted);
  ASSERT_FALSE(d.activate());
  EXPECT_FALSE(d.activate());  // already active: no-op
  EXPECT_EQ(d.calls, (std::vector<std::string>{"configure", "activate", "active"}));
}

TEST(LifecycleDeviceTest, AFailedHookLeavesTheStateAlone) {
  std::vector<std::string> lines;
  ScriptedDevice d(&lines);
  d.configure_result = kIo;
  EXPECT_EQ(d.configure(), kIo);
  EXPECT_EQ(d.current_state(), DeviceState::kUnconfigured);
  d.configure_result = {};
  ASSERT_FALSE(d.configure());
  d.activate_result = kIo;
  EXPECT_EQ(d.activate(), kIo);
  EXPECT_EQ(d.current_state(), DeviceState::kInactive);
  EXPECT_FALSE(d.was_active);
}

TEST(LifecycleDeviceTest, AFaultIsLatchedOnceAndNamedByLastError) {
  std::vector<std::string> lines;
  ScriptedDevice d(&lines);
  ASSERT_FALSE(d.configure());
  ASSERT_FALSE(d.activate());
  EXPECT_TRUE(d.latch_fault("servo 3: overload"));
  EXPECT_FALSE(d.latch_fault("servo 3: overload"));
  EXPECT_TRUE(d.latch_fault("servo 4: overheating"));
  EXPECT_EQ(d.current_state(), DeviceState::kFault);
  EXPECT_EQ(d.last_error(), "servo 3: overload; servo 4: overheating");
  EXPECT_EQ(lines, (std::vector<std::string>{"dev: fault: servo 3: overload",
                                             "dev: fault: servo 4: overheating"}));
}

TEST(LifecycleDeviceTest, LastErrorIsTheCurrentErrorWhenNoFaultIsLatched) {
  std::vector<std::string> lines;
  ScriptedDevice d(&lines);
  d.set_error("saturated fz");
  EXPECT_EQ(d.last_error(), "saturated fz");
  EXPECT_TRUE(d.record_fault("link lost"));
  EXPECT_EQ(d.last_error(), "link lost");
  EXPECT_EQ(d.current_state(), DeviceState::kUnconfigured);  // record_fault: no state change
  d.clear_faults();
  EXPECT_EQ(d.last_error(), "saturated fz");
}

TEST(LifecycleDeviceTest, ForceFaultIsTheCurrentErrorsKindWhenNoFaultIsLatched) {
  std::vector<std::string> lines;
  ScriptedDevice d(&lines);
  EXPECT_EQ(d.force_fault(), ForceFault::kNone);
  d.set_error("saturated fz", ForceFault::kSaturated);
  EXPECT_EQ(d.force_fault(), ForceFault::kSaturated);
  EXPECT_TRUE(d.record_fault("link lost"));
  EXPECT_EQ(d.force_fault(), ForceFault::kNone);
  d.clear_faults();
  EXPECT_EQ(d.force_fault(), ForceFault::kSaturated);
  d.set_error("stale");
  EXPECT_EQ(d.force_fault(), ForceFault::kNone);
}

TEST(LifecycleDeviceTest, ResetOutsideAFaultDoesNothing) {
  std::vector<std::string> lines;
  ScriptedDevice d(&lines);
  ASSERT_FALSE(d.configure());
  ASSERT_FALSE(d.activate());
  EXPECT_FALSE(d.reset());
  EXPECT_EQ(d.current_state(), DeviceState::kActive);
  EXPECT_EQ(d.calls, (std::vector<std::string>{"configure", "activate", "active"}));
}

TEST(LifecycleDeviceTest, ResetInFaultLogsTheFaultAndKnowsTheDeviceWasActive) {
  std::vector<std::string> lines;
  ScriptedDevice d(&lines);
  ASSERT_FALSE(d.configure());
  ASSERT_FALSE(d.activate());
  d.latch_fault("bus-off");
  EXPECT_FALSE(d.reset());
  EXPECT_TRUE(d.reset_reactivate);
  EXPECT_EQ(d.current_state(), DeviceState::kActive);
  EXPECT_EQ(lines.back(), "dev: reset: bus-off");
}

TEST(LifecycleDeviceTest, ALinkKnownDownFaultsBeforeConfigureAndActivate) {
  std::vector<std::string> lines;
  ScriptedDevice d(&lines);
  d.link = kIo;
  EXPECT_EQ(d.configure(), kIo);
  EXPECT_EQ(d.activate(), kIo);
  EXPECT_TRUE(d.calls.empty());
}

TEST(LifecycleDeviceTest, SimulatorGuardsAllowConfigureAgainAndRefuseCleanupInFault) {
  std::vector<std::string> lines;
  ScriptedDevice d(&lines, {.configure_again_ok = true, .cleanup_refused_in_fault = true});
  ASSERT_FALSE(d.configure());
  EXPECT_FALSE(d.configure());
  EXPECT_EQ(d.current_state(), DeviceState::kInactive);
  d.latch_fault("link lost");
  EXPECT_EQ(d.configure(), kNotPermitted);
  EXPECT_EQ(d.cleanup(), kNotPermitted);
  EXPECT_EQ(d.current_state(), DeviceState::kFault);
}

TEST(LifecycleDeviceTest, CleanupUnconfiguresEvenInFaultByDefault) {
  std::vector<std::string> lines;
  ScriptedDevice d(&lines);
  ASSERT_FALSE(d.configure());
  d.latch_fault("node 2: heartbeat lost");
  EXPECT_FALSE(d.cleanup());
  EXPECT_EQ(d.current_state(), DeviceState::kUnconfigured);
}

}  // namespace
