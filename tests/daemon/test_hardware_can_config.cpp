// [hardware.arm] driver = "canopen" and [hardware.force] driver = "ati-can": the keys reach the
// drivers' configurations, bad values are refused naming file:line:key, the backend factory
// checks the node count against the arm model and names the bus when bring-up fails.
// (Linked into test_daemon_units; the documentation test there covers these drivers too.)
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <variant>

#include "contourd/daemon/backend.hpp"
#include "contourd/daemon/config.hpp"
#include "contourd/daemon/hardware_config.hpp"

namespace fs = std::filesystem;
using namespace contourd::daemon;
namespace canopen = contourd::drivers::canopen;
namespace ati = contourd::drivers::ati;

namespace {

fs::path can_temp_dir(const std::string& name) {
  const fs::path d =
      fs::temp_directory_path() / ("contourd-cancfg-" + name + "-" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

/// Loads `toml` from a file named c.toml; the ConfigError's text, or "" if it loaded.
std::string can_config_error(const std::string& toml) {
  const auto dir = can_temp_dir("err");
  std::ofstream(dir / "c.toml") << toml;
  std::string what;
  try {
    (void)load_config_file((dir / "c.toml").string());
  } catch (const ConfigError& e) {
    what = e.what();
  }
  fs::remove_all(dir);
  return what;
}

Config load(const std::string& toml, const std::string& name) {
  const auto dir = can_temp_dir(name);
  std::ofstream(dir / "c.toml") << toml;
  Config c = load_config_file((dir / "c.toml").string());
  fs::remove_all(dir);
  return c;
}

const char* const kArm =
    "[hardware.arm]\ndriver = \"canopen\"\nbus = \"unix:/tmp/bus.sock\"\nnode_ids = [1, 2, 3, 4, "
    "5]\n";
const char* const kForce = "[hardware.force]\ndriver = \"ati-can\"\nbus = \"can0\"\n";

}  // namespace

TEST(CanConfig, CanopenAndAtiKeysFillTheDriversConfigs) {
  const Config c = load(R"([backend]
type = "hardware"

[hardware.arm]
driver = "canopen"
bus = "unix:/run/cell/can.sock"
node_ids = [11, 12, 13, 14, 15]
zero_offset_counts = [0, 100, -200, 0, 5]
direction = [1, -1, 1, 1, -1]
gear_ratio = 100
counts_per_revolution = [131072, 131072, 65536, 131072, 131072]
upper_rad = 1.0
mode = "pp"
master_node_id = 100
sync_period_s = 0.003
node_heartbeat_period_s = 0.05
heartbeat_timeout_s = 0.5
master_heartbeat_period_s = 0.05
node_heartbeat_consumer_s = 0.4
boot_timeout_s = 2.0
boot_attempts = 5
sdo_timeout_s = 0.2
sdo_retries = 3
state_step_timeout_s = 1.0
following_error_window_counts = 5000
following_error_time_ms = 20
following_error_window_rad = 0.01
profile_velocity_counts_s = 200000
profile_acceleration_counts_s2 = 2000000
position_window_counts = 30
stale_command_timeout_s = 0.1
stale_state_timeout_s = 0.05
io_thread_rt_priority = 20

[hardware.force]
driver = "ati-can"
bus = "unix:/run/cell/can.sock"
base_id = 0x020
counts_per_force = 1000000.0
counts_per_torque = 1000.0
poll_period_s = 0.001
stale_timeout_s = 0.1
bias_on_activate = true
xy_matrix = [0, -1, 1, 0]
z_sign = -1
box_sample_rate_hz = 7000.0
)",
                        "full");
  ASSERT_EQ(c.hardware.arm.driver, "canopen");
  const auto& a = std::get<canopen::CanopenArmConfig>(c.hardware.arm.settings);
  EXPECT_EQ(a.bus, "unix:/run/cell/can.sock");
  ASSERT_EQ(a.joints.size(), 5U);
  EXPECT_EQ(a.joints[2].node_id, 13);
  EXPECT_EQ(a.joints[1].zero_offset_counts, 100);
  EXPECT_EQ(a.joints[2].zero_offset_counts, -200);
  EXPECT_EQ(a.joints[1].direction, -1);
  EXPECT_EQ(a.joints[0].direction, 1);
  EXPECT_EQ(a.joints[3].gear_ratio, 100.0);
  EXPECT_EQ(a.joints[2].counts_per_revolution, 65536);
  EXPECT_EQ(a.joints[0].counts_per_revolution, 131072);
  EXPECT_EQ(a.mode, canopen::CanopenMode::kProfilePosition);
  EXPECT_EQ(a.master_node_id, 100);
  EXPECT_EQ(a.sync_period_s, 0.003);
  EXPECT_EQ(a.node_heartbeat_period_s, 0.05);
  EXPECT_EQ(a.heartbeat_timeout_s, 0.5);
  EXPECT_EQ(a.master_heartbeat_period_s, 0.05);
  EXPECT_EQ(a.node_heartbeat_consumer_s, 0.4);
  EXPECT_EQ(a.boot_timeout_s, 2.0);
  EXPECT_EQ(a.boot_attempts, 5);
  EXPECT_EQ(a.sdo_timeout_s, 0.2);
  EXPECT_EQ(a.sdo_retries, 3);
  EXPECT_EQ(a.state_step_timeout_s, 1.0);
  EXPECT_EQ(a.following_error_window_counts, 5000U);
  EXPECT_EQ(a.following_error_time_ms, 20);
  EXPECT_EQ(a.following_error_window_rad, 0.01);
  EXPECT_EQ(a.profile_velocity_counts_s, 200000U);
  EXPECT_EQ(a.profile_acceleration_counts_s2, 2000000U);
  EXPECT_EQ(a.position_window_counts, 30U);
  EXPECT_EQ(a.stale_command_timeout_s, 0.1);
  EXPECT_EQ(a.stale_state_timeout_s, 0.05);
  EXPECT_EQ(a.io_thread_rt_priority, 20);
  EXPECT_TRUE(c.hardware.arm.lower_rad.empty());  // the arm model's
  ASSERT_EQ(c.hardware.arm.upper_rad.size(), 5U);
  EXPECT_EQ(c.hardware.arm.upper_rad[3], 1.0);
  EXPECT_EQ(c.hardware.arm.describe(), "canopen arm on unix:/run/cell/can.sock");

  ASSERT_EQ(c.hardware.force.driver, "ati-can");
  const auto& f = std::get<ati::AtiCanConfig>(c.hardware.force.settings);
  EXPECT_EQ(f.bus, "unix:/run/cell/can.sock");
  EXPECT_EQ(f.base_id, 0x020U);
  EXPECT_EQ(f.counts_per_force, 1000000.0);
  EXPECT_EQ(f.counts_per_torque, 1000.0);
  EXPECT_EQ(f.poll_period_s, 0.001);
  EXPECT_EQ(f.stale_timeout_s, 0.1);
  EXPECT_TRUE(f.bias_on_activate);
  EXPECT_EQ(f.xy_matrix[1], -1.0);
  EXPECT_EQ(f.xy_matrix[2], 1.0);
  EXPECT_EQ(f.z_sign, -1.0);
  EXPECT_EQ(f.box_sample_rate_hz, 7000.0);
  EXPECT_EQ(c.hardware.force.describe(), "ati-can force table 0x020 on unix:/run/cell/can.sock");
  EXPECT_NE(c.to_toml().find("/run/cell/can.sock"), std::string::npos) << c.to_toml();
}

TEST(CanConfig, OmittedKeysKeepTheDriversDefaults) {
  const Config c = load(std::string(kArm) + kForce, "defaults");
  const auto& a = std::get<canopen::CanopenArmConfig>(c.hardware.arm.settings);
  const canopen::CanopenArmConfig d;
  EXPECT_EQ(a.counts_per_revolution, d.counts_per_revolution);
  EXPECT_EQ(a.joints[4].node_id, 5);
  EXPECT_EQ(a.joints[4].counts_per_revolution, 0);  // the arm's
  EXPECT_EQ(a.joints[4].gear_ratio, 1.0);
  EXPECT_EQ(a.mode, canopen::CanopenMode::kCyclicSyncPosition);
  EXPECT_EQ(a.sync_period_s, d.sync_period_s);
  EXPECT_EQ(a.heartbeat_timeout_s, d.heartbeat_timeout_s);
  EXPECT_EQ(a.stale_state_timeout_s, d.stale_state_timeout_s);
  const auto& f = std::get<ati::AtiCanConfig>(c.hardware.force.settings);
  const ati::AtiCanConfig fd;
  EXPECT_EQ(f.bus, "can0");
  EXPECT_EQ(f.base_id, fd.base_id);
  EXPECT_EQ(f.poll_period_s, fd.poll_period_s);
  EXPECT_EQ(f.stale_timeout_s, fd.stale_timeout_s);
  EXPECT_FALSE(f.bias_on_activate);
  // One counts_per_revolution for all joints is the arm-wide value.
  const Config one = load(std::string(kArm) + "counts_per_revolution = 65536\n", "cpr");
  const auto& o = std::get<canopen::CanopenArmConfig>(one.hardware.arm.settings);
  EXPECT_EQ(o.counts_per_revolution, 65536);
  EXPECT_EQ(o.joints[0].counts_per_revolution, 0);
}

TEST(CanConfig, BadCanValuesNameFileLineAndKey) {
  struct Case {
    std::string toml, line, text;
  };
  const std::string arm = kArm;      // lines 1-4
  const std::string force = kForce;  // lines 1-3
  const std::vector<Case> cases{
      {"[hardware.arm]\ndriver = \"canopen\"\nnode_ids = [1]\nbus = \"can 0\"\n",
       "c.toml:4:", "hardware.arm.bus must be a SocketCAN interface name"},
      {"[hardware.arm]\ndriver = \"canopen\"\nbus = \"unix:\"\nnode_ids = [1]\n",
       "c.toml:3:", "needs a socket path"},
      {"[hardware.arm]\ndriver = \"canopen\"\nnode_ids = [1]\n", "c.toml:1:", "bus is required"},
      {"[hardware.arm]\ndriver = \"canopen\"\nbus = \"can0\"\n",
       "c.toml:1:", "node_ids is required"},
      {"[hardware.arm]\ndriver = \"canopen\"\nbus = \"can0\"\nnode_ids = [1, 2, 2]\n",
       "c.toml:4:", "node ID 2 appears twice"},
      {"[hardware.arm]\ndriver = \"canopen\"\nbus = \"can0\"\nnode_ids = [0]\n",
       "c.toml:4:", "hardware.arm.node_ids[] must be in 1..127"},
      {arm + "direction = [1, 1]\n",
       "c.toml:5:", "direction has 2 entries, hardware.arm.node_ids has 5"},
      {arm + "direction = 2\n", "c.toml:5:", "hardware.arm.direction entries must be 1 or -1"},
      {arm + "gear_ratio = 0\n", "c.toml:5:", "hardware.arm.gear_ratio entries must be > 0"},
      {arm + "counts_per_revolution = 1\n",
       "c.toml:5:", "hardware.arm.counts_per_revolution entries must be in 2.."},
      {arm + "mode = \"velocity\"\n", "c.toml:5:", "hardware.arm.mode must be \"csp\" or \"pp\""},
      {arm + "sync_period_s = 0.0015\n",
       "c.toml:5:", "hardware.arm.sync_period_s must be a whole number of milliseconds"},
      {arm + "sync_period_s = 0.5\n",
       "c.toml:5:", "hardware.arm.sync_period_s must be in 0.001..0.255"},
      {arm + "master_node_id = 3\n", "c.toml:5:", "node_id 3 is the master's node ID"},
      {arm + "\nheartbeat_timeout_s = 0.05\n",
       "c.toml:6:", "heartbeat_timeout_s must exceed node_heartbeat_period_s"},
      {arm + "boot_attempts = 0\n", "c.toml:5:", "hardware.arm.boot_attempts must be in 1..100"},
      {arm + "io_thread_rt_priority = 100\n",
       "c.toml:5:", "hardware.arm.io_thread_rt_priority must be in 0..99"},
      {arm + "sdo_timeout = 1\n", "c.toml:5:", "unknown key 'hardware.arm.sdo_timeout'"},
      {arm + "path = \"/dev/ttyUSB0\"\n", "c.toml:5:", "unknown key 'hardware.arm.path'"},
      {force + "base_id = 0x7FA\n", "c.toml:4:", "hardware.force.base_id must be in 0..2041"},
      {force + "counts_per_force = 0\n",
       "c.toml:4:", "hardware.force.counts_per_force must be a positive number"},
      {force + "poll_period_s = 0.01\nstale_timeout_s = 0.005\n",
       "c.toml:5:", "stale_timeout_s must exceed poll_period_s"},
      {force + "xy_matrix = [1, 0, 0]\n",
       "c.toml:4:", "hardware.force.xy_matrix must be an array of 4 numbers"},
      {force + "xy_matrix = [2, 0, 0, 2]\n", "c.toml:4:", "rotation or reflection"},
      {force + "z_sign = 0\n", "c.toml:4:", "hardware.force.z_sign must be 1 or -1"},
      {"[hardware.force]\ndriver = \"ati-can\"\n", "c.toml:1:", "bus is required"},
      {"[hardware.force]\ndriver = \"ati\"\n", "c.toml:2:", "\"ft300\", \"ati-can\"; got 'ati'"},
      {"[hardware.arm]\ndriver = \"cia402\"\n",
       "c.toml:2:", "\"dynamixel\", \"canopen\"; got 'cia402'"},
  };
  for (const auto& c : cases) {
    const std::string e = can_config_error(c.toml);
    EXPECT_NE(e.find(c.line), std::string::npos) << c.toml << "-> " << e;
    EXPECT_NE(e.find(c.text), std::string::npos) << c.toml << "-> " << e;
  }
}

TEST(CanConfig, NodeCountMustMatchTheArmModel) {
  const Config c = load(
      "[backend]\ntype = \"hardware\"\n[hardware.arm]\ndriver = \"canopen\"\nbus = \"can0\"\n"
      "node_ids = [1, 2, 3]\n[hardware.force]\ndriver = \"ati-can\"\nbus = \"can0\"\n",
      "count");
  try {
    (void)make_backend(c, contourd::tracker::default_arm());
    FAIL() << "accepted 3 nodes for a 5-joint arm";
  } catch (const ConfigError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("c.toml:6:"), std::string::npos) << what;
    EXPECT_NE(what.find("node_ids has 3 entries but the arm model has 5 joints"), std::string::npos)
        << what;
  }
}

TEST(CanConfig, BringUpFailureNamesTheDriverAndTheBus) {
  const auto dir = can_temp_dir("nobus");
  const std::string bus = "unix:" + (dir / "no-such-bus.sock").string();
  const Config c =
      load("[backend]\ntype = \"hardware\"\n[hardware.arm]\ndriver = \"canopen\"\nbus = \"" + bus +
               "\"\nnode_ids = [1, 2, 3, 4, 5]\nboot_timeout_s = 0.05\nboot_attempts = 1\n"
               "[hardware.force]\ndriver = \"ati-can\"\nbus = \"" +
               bus + "\"\n",
           "nobusload");
  try {
    (void)make_backend(c, contourd::tracker::default_arm());
    FAIL() << "brought up an arm on a bus that does not exist";
  } catch (const ConfigError& e) {
    FAIL() << "a missing bus is not a configuration error: " << e.what();
  } catch (const std::runtime_error& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("canopen arm on " + bus), std::string::npos) << what;
    EXPECT_NE(what.find("bring-up failed at configure"), std::string::npos) << what;
  }
  fs::remove_all(dir);
}
