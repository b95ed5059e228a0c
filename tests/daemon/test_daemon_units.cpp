// Unit tests of the daemon library: configuration, parameters, store.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <thread>
#include <variant>

#include "contourd/daemon/backend.hpp"
#include "contourd/daemon/config.hpp"
#include "contourd/daemon/params_map.hpp"
#include "contourd/daemon/store.hpp"
#include "contourd/rt/spsc_ring.hpp"

namespace fs = std::filesystem;
using namespace contourd::daemon;

namespace {

std::vector<fs::path>& temp_dirs() {
  static std::vector<fs::path> d;
  return d;
}

// Removes the temporary directories when every test passed.
class TempDirCleanup : public ::testing::Environment {
 public:
  void TearDown() override {
    if (!::testing::UnitTest::GetInstance()->Passed()) return;
    std::error_code ec;
    for (const auto& d : temp_dirs()) fs::remove_all(d, ec);
  }
};
::testing::Environment* const kCleanup = ::testing::AddGlobalTestEnvironment(new TempDirCleanup);

fs::path temp_dir(const std::string& name) {
  const fs::path d =
      fs::temp_directory_path() / ("contourd-unit-" + name + "-" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  temp_dirs().push_back(d);
  return d;
}

fs::path write_file(const fs::path& p, const std::string& text) {
  std::ofstream(p) << text;
  return p;
}

std::string read_file(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

std::string config_error(const std::string& toml) {
  const auto dir = temp_dir("cfg");
  const auto f = write_file(dir / "c.toml", toml);
  try {
    (void)load_config_file(f.string());
  } catch (const ConfigError& e) {
    return e.what();
  }
  return "";
}

Config from_args(std::vector<const char*> args) {
  args.insert(args.begin(), "contourd");
  CommandLine cmd;
  return parse_command_line(static_cast<int>(args.size()), args.data(), cmd);
}

}  // namespace

// ---------------------------------------------------------------------------------------------

TEST(Config, ShippedExampleParsesToTheDefaults) {
  const Config c = load_config_file(CONTOURD_SOURCE_DIR "/systemd/contourd.toml");
  const Config d;
  EXPECT_EQ(c.daemon.log_level, d.daemon.log_level);
  EXPECT_EQ(c.api.max_frame_bytes, d.api.max_frame_bytes);
  EXPECT_EQ(c.api.socket_mode, 0660U);
  EXPECT_EQ(c.loop.period_s, d.loop.period_s);
  EXPECT_EQ(c.store.batch_points, d.store.batch_points);
  EXPECT_EQ(c.io.max_queued_bytes, d.io.max_queued_bytes);
  EXPECT_EQ(c.io.idle_timeout_s, d.io.idle_timeout_s);
  EXPECT_EQ(c.io.max_clients_per_uid, d.io.max_clients_per_uid);
  EXPECT_EQ(c.io.reserve_slots, d.io.reserve_slots);
  EXPECT_EQ(c.io.handshake_timeout_s, d.io.handshake_timeout_s);
  EXPECT_FALSE(c.tls.enabled());  // [tls] is documented, its keys commented out
  EXPECT_EQ(c.sim.speed, d.sim.speed);
  EXPECT_TRUE(c.api.listen.empty());
  EXPECT_TRUE(c.store.db_path.empty());
}

TEST(Config, ShippedExampleDocumentsEveryTrackerParameter) {
  const std::string text = read_file(CONTOURD_SOURCE_DIR "/systemd/contourd.toml");
  for (const auto& name : param_names())
    EXPECT_NE(text.find("# " + name + " = "), std::string::npos) << name << " is not documented";
}

TEST(Config, ParameterTableCoversEveryTrackerParamsField) {
  // Drift check: every scalar field of TrackerParams (params.hpp) must be settable by name.
  const std::string header =
      read_file(CONTOURD_SOURCE_DIR "/tracker/include/contourd/tracker/params.hpp");
  const auto begin = header.find("struct TrackerParams");
  const auto end = header.find("\n};", begin);
  ASSERT_NE(begin, std::string::npos);
  const std::string body = header.substr(begin, end - begin);
  // Lines "  double name = ...", "  int name = ...", "  bool name = ...".
  std::set<std::string> fields;
  std::istringstream lines(body);
  for (std::string line; std::getline(lines, line);) {
    std::istringstream words(line);
    std::string type, name, eq;
    if (!(words >> type >> name >> eq) || eq != "=") continue;
    if (type == "double" || type == "int" || type == "bool") fields.insert(name);
  }
  ASSERT_GT(fields.size(), 20U);
  const auto& names = param_names();
  const std::set<std::string> table(names.begin(), names.end());
  EXPECT_EQ(fields, table);
}

TEST(Config, UnknownKeyIsRejectedWithFileLineAndName) {
  const std::string e = config_error("[daemon]\nlog_level = \"info\"\n\n[api]\nmax_clientz = 3\n");
  EXPECT_NE(e.find("c.toml:5:"), std::string::npos) << e;
  EXPECT_NE(e.find("unknown key 'api.max_clientz'"), std::string::npos) << e;
}

TEST(Config, UnknownSectionAndUnknownParameterAreRejected) {
  EXPECT_NE(config_error("[deamon]\n").find("unknown key 'deamon'"), std::string::npos);
  const std::string e = config_error("[tracker.params]\nstep_mm = 1.0\n");
  EXPECT_NE(e.find("c.toml:2:"), std::string::npos) << e;
  EXPECT_NE(e.find("tracker.params.step_mm"), std::string::npos) << e;
}

TEST(Config, BadValuesAreRejectedWithTheReason) {
  std::string e = config_error("[tracker]\nperiod_s = 5.0\n");
  EXPECT_NE(e.find("c.toml:2:"), std::string::npos) << e;
  EXPECT_NE(e.find("tracker.period_s must be in"), std::string::npos) << e;
  e = config_error("[tracker]\nperiod_s = 0.005\n");  // above the default motion_dt_max_s
  EXPECT_NE(e.find("motion_dt_max_s = 0.004 s is below [tracker] period_s = 0.005 s"),
            std::string::npos)
      << e;
  EXPECT_EQ(config_error("[tracker]\nperiod_s = 0.005\n[tracker.params]\nmotion_dt_max_s = 0.01\n"),
            "");
  e = config_error("[daemon]\nlog_level = \"loud\"\n");
  EXPECT_NE(e.find("log_level must be one of"), std::string::npos) << e;
  e = config_error("[api]\nmax_clients = \"many\"\n");
  EXPECT_NE(e.find("api.max_clients must be an integer"), std::string::npos) << e;
  e = config_error("[tracker.params]\nbias_samples = 2.5\n");
  EXPECT_NE(e.find("bias_samples must be an integer"), std::string::npos) << e;
  e = config_error("[sim]\nspeed = \"fast\"\n");
  EXPECT_NE(e.find("sim speed must be 'max'"), std::string::npos) << e;
}

TEST(Config, IoSectionIsReadAndItsBoundsNamed) {
  const auto dir = temp_dir("cfg-io");
  const auto f = write_file(dir / "c.toml",
                            "[io]\nrequests_per_batch = 8\nmax_queued_bytes = 131072\n"
                            "idle_timeout_s = 2.5\nwrite_timeout_s = 4\nmax_clients_per_uid = 3\n"
                            "reserve_slots = 2\nreserve_timeout_s = 1.5\naccept_backoff_s = 0.02\n"
                            "log_interval_s = 60\n");
  const Config c = load_config_file(f.string());
  EXPECT_EQ(c.io.requests_per_batch, 8U);
  EXPECT_EQ(c.io.max_queued_bytes, 131072U);
  EXPECT_EQ(c.io.idle_timeout_s, 2.5);
  EXPECT_EQ(c.io.write_timeout_s, 4.0);
  EXPECT_EQ(c.io.max_clients_per_uid, 3U);
  EXPECT_EQ(c.io.reserve_slots, 2U);
  EXPECT_EQ(c.io.reserve_timeout_s, 1.5);
  EXPECT_EQ(c.io.accept_backoff_s, 0.02);
  EXPECT_EQ(c.io.log_interval_s, 60.0);
  // The effective configuration carries them (GetConfig, --check-config).
  EXPECT_NE(c.to_toml().find("max_clients_per_uid = 3"), std::string::npos) << c.to_toml();

  std::string e = config_error("[io]\nmax_queued_bytes = 100\n");
  EXPECT_NE(e.find("c.toml:2:"), std::string::npos) << e;
  EXPECT_NE(e.find("io.max_queued_bytes"), std::string::npos) << e;
  e = config_error("[io]\nidle_timeout_s = 0.001\n");
  EXPECT_NE(e.find("io.idle_timeout_s must be in 0.05..86400 s, got 0.001"), std::string::npos)
      << e;
  e = config_error("[io]\nreserve_slots = 0\n");
  EXPECT_NE(e.find("io.reserve_slots"), std::string::npos) << e;
  e = config_error("[io]\nidle_timeout = 3\n");
  EXPECT_NE(e.find("unknown key 'io.idle_timeout'"), std::string::npos) << e;
}

TEST(Config, SyntaxErrorNamesFileAndLine) {
  const std::string e = config_error("[daemon]\nlog_level = \n");
  EXPECT_NE(e.find("c.toml:2:"), std::string::npos) << e;
}

const char* const kHardwareToml = R"([backend]
type = "hardware"

[hardware.arm]
driver = "dynamixel"
path = "/tmp/no-such-dxl"
baud = 57600
ids = [11, 12, 13, 14, 15]
zero_offset_counts = [2048, 2000, 2100, 2048, 1024]
direction = [1, -1, 1, 1, -1]
gear_ratio = 2.5
extended_position = true
upper_rad = 1.0
retries = 4
cycle_period_s = 0.002

[hardware.force]
driver = "ft300"
path = "/tmp/no-such-ft300"
mode = "poll"
poll_period_s = 0.005
xy_matrix = [0, -1, 1, 0]
)";

TEST(Config, HardwareSectionsFillTheDriversConfigs) {
  const auto dir = temp_dir("hw");
  const auto f = write_file(dir / "hw.toml", kHardwareToml);
  const Config c = from_args({"--config", f.c_str()});
  EXPECT_EQ(c.backend, "hardware");
  ASSERT_EQ(c.hardware.arm.driver, "dynamixel");
  const auto& a = std::get<contourd::drivers::dynamixel::ArmConfig>(c.hardware.arm.settings);
  EXPECT_EQ(a.serial.path, "/tmp/no-such-dxl");
  EXPECT_EQ(a.serial.baud, 57600U);
  ASSERT_EQ(a.joints.size(), 5U);
  EXPECT_EQ(a.joints[2].id, 13);
  EXPECT_EQ(a.joints[1].zero_offset_counts, 2000);
  EXPECT_EQ(a.joints[4].direction, -1);
  EXPECT_EQ(a.joints[3].gear_ratio, 2.5);
  EXPECT_EQ(a.retries, 4);
  EXPECT_TRUE(a.extended_position);
  EXPECT_EQ(a.cycle_period_s, 0.002);
  EXPECT_TRUE(c.hardware.arm.lower_rad.empty());  // the arm model's
  ASSERT_EQ(c.hardware.arm.upper_rad.size(), 5U);
  EXPECT_EQ(c.hardware.arm.upper_rad[4], 1.0);
  ASSERT_EQ(c.hardware.force.driver, "ft300");
  const auto& fc = std::get<contourd::drivers::ft300::ForceConfig>(c.hardware.force.settings);
  EXPECT_EQ(fc.serial.path, "/tmp/no-such-ft300");
  EXPECT_EQ(fc.serial.baud, 19200U);  // the FT 300's default
  EXPECT_EQ(fc.mode, contourd::drivers::ft300::AcquisitionMode::kPolled);
  EXPECT_EQ(fc.poll_period_s, 0.005);
  EXPECT_EQ(fc.xy_matrix[1], -1.0);
  // --sim overrides the file's backend; the effective config echoes the hardware section.
  const Config sim = from_args({"--config", f.c_str(), "--sim"});
  EXPECT_EQ(sim.backend, "sim");
  EXPECT_NE(c.to_toml().find("no-such-dxl"), std::string::npos) << c.to_toml();
}

TEST(Config, ShippedExampleDocumentsEveryHardwareKey) {
  // Each driver's block in systemd/contourd.toml starts with '## driver "NAME"' and runs to the
  // next '## driver' or section header; every key the parser accepts must be set or shown
  // commented ("# key = ") in it.
  const std::string text = read_file(CONTOURD_SOURCE_DIR "/systemd/contourd.toml");
  auto block_of = [&](const std::string& driver) -> std::string {
    const auto begin = text.find("## driver \"" + driver + "\"");
    if (begin == std::string::npos) return "";
    auto end = std::min(text.find("\n## driver \"", begin + 1), text.find("\n[", begin + 1));
    return text.substr(begin, end == std::string::npos ? std::string::npos : end - begin);
  };
  auto documented = [](const std::string& block, const std::string& key) {
    return block.find("\n" + key + " = ") != std::string::npos ||
           block.find("\n# " + key + " = ") != std::string::npos;
  };
  ASSERT_FALSE(arm_driver_names().empty());
  for (const auto& d : arm_driver_names()) {
    const std::string block = block_of(d);
    ASSERT_FALSE(block.empty()) << "arm driver " << d << " has no '## driver \"" << d
                                << "\"' block";
    EXPECT_TRUE(documented(block, "driver")) << d;
    for (const auto& k : arm_driver_keys(d))
      EXPECT_TRUE(documented(block, k)) << "hardware.arm." << k << " (" << d << ")";
  }
  ASSERT_FALSE(force_driver_names().empty());
  for (const auto& d : force_driver_names()) {
    const std::string block = block_of(d);
    ASSERT_FALSE(block.empty()) << "force driver " << d << " has no '## driver \"" << d
                                << "\"' block";
    EXPECT_TRUE(documented(block, "driver")) << d;
    for (const auto& k : force_driver_keys(d))
      EXPECT_TRUE(documented(block, k)) << "hardware.force." << k << " (" << d << ")";
  }
}

TEST(Config, BadHardwareValuesNameFileLineAndKey) {
  std::string e = config_error(
      "[hardware.arm]\ndriver = \"dynamixel\"\npath = \"/dev/x\"\nids = [1]\nbaud = 12345\n");
  EXPECT_NE(e.find("c.toml:5:"), std::string::npos) << e;
  EXPECT_NE(e.find("hardware.arm.baud must be a standard termios rate"), std::string::npos) << e;
  e = config_error("[hardware.arm]\ndriver = \"herkulex\"\n");
  EXPECT_NE(e.find("c.toml:2:"), std::string::npos) << e;
  EXPECT_NE(e.find("hardware.arm.driver must be one of \"dynamixel\""), std::string::npos) << e;
  e = config_error("[hardware.arm]\npath = \"/dev/x\"\n");
  EXPECT_NE(e.find("needs driver = "), std::string::npos) << e;
  e = config_error(
      "[hardware.arm]\ndriver = \"dynamixel\"\npath = \"/dev/x\"\nids = [1]\nbaudrate = 1\n");
  EXPECT_NE(e.find("c.toml:5:"), std::string::npos) << e;
  EXPECT_NE(e.find("unknown key 'hardware.arm.baudrate'"), std::string::npos) << e;
  e = config_error("[hardware.arm]\ndriver = \"dynamixel\"\npath = \"/dev/x\"\nids = [1, 2, 1]\n");
  EXPECT_NE(e.find("ID 1 appears twice"), std::string::npos) << e;
  e = config_error(
      "[hardware.arm]\ndriver = \"dynamixel\"\npath = \"/dev/x\"\nids = [1, 2]\ndirection = [1, 1, "
      "1]\n");
  EXPECT_NE(e.find("c.toml:5:"), std::string::npos) << e;
  EXPECT_NE(e.find("direction has 3 entries, hardware.arm.ids has 2"), std::string::npos) << e;
  e = config_error("[hardware.arm]\ndriver = \"dynamixel\"\nids = [1]\n");
  EXPECT_NE(e.find("path is required"), std::string::npos) << e;
  e = config_error("[hardware.force]\ndriver = \"ft300\"\npath = \"/dev/y\"\nmode = \"burst\"\n");
  EXPECT_NE(e.find("c.toml:4:"), std::string::npos) << e;
  EXPECT_NE(e.find("hardware.force.mode must be \"stream\" or \"poll\""), std::string::npos) << e;
  e = config_error(
      "[hardware.force]\ndriver = \"ft300\"\npath = \"/dev/y\"\nxy_matrix = [2, 0, 0, 2]\n");
  EXPECT_NE(e.find("rotation or reflection"), std::string::npos) << e;
  e = config_error("[hardware.table]\n");
  EXPECT_NE(e.find("unknown key 'hardware.table'"), std::string::npos) << e;
  e = config_error("[backend]\ntype = \"hardware\"\n");
  EXPECT_NE(e.find("c.toml:2:"), std::string::npos) << e;
  EXPECT_NE(e.find("needs a [hardware.arm] section"), std::string::npos) << e;
}

TEST(Backend, HardwareJointCountMustMatchTheArmModel) {
  const auto dir = temp_dir("hwjoints");
  const auto f = write_file(
      dir / "c.toml",
      "[backend]\ntype = \"hardware\"\n[hardware.arm]\ndriver = \"dynamixel\"\npath = \"/tmp/x\"\n"
      "ids = [1, 2, 3]\n[hardware.force]\ndriver = \"ft300\"\npath = \"/tmp/y\"\n");
  const Config c = from_args({"--config", f.c_str()});
  try {
    (void)make_backend(c, contourd::tracker::default_arm());
    FAIL() << "accepted 3 servo IDs for a 5-joint arm";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("c.toml:6:"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("ids has 3 entries but the arm model has 5 joints"),
              std::string::npos)
        << e.what();
  }
}

TEST(Backend, AGearedJointInPositionModeIsRefusedNamingExtendedPosition) {
  const auto dir = temp_dir("hwgear");
  const auto f = write_file(
      dir / "c.toml",
      "[backend]\ntype = \"hardware\"\n[hardware.arm]\ndriver = \"dynamixel\"\npath = \"/tmp/x\"\n"
      "ids = [1, 2, 3, 4, 5]\ngear_ratio = 4\n[hardware.force]\ndriver = \"ft300\"\npath = "
      "\"/tmp/y\"\n");
  const Config c = from_args({"--config", f.c_str()});
  try {
    (void)make_backend(c, contourd::tracker::default_arm());
    FAIL() << "accepted a 4:1 joint range in single-turn position mode";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("c.toml:3:"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("needs extended_position"), std::string::npos) << e.what();
  }
}

TEST(Backend, HardwareBringUpFailureNamesTheDeviceAndPath) {
  const auto dir = temp_dir("hwpath");
  const std::string missing = (dir / "no-such-tty").string();
  const auto f =
      write_file(dir / "c.toml",
                 "[backend]\ntype = \"hardware\"\n[hardware.arm]\ndriver = \"dynamixel\"\n"
                 "path = \"" +
                     missing +
                     "\"\nids = [1, 2, 3, 4, 5]\n"
                     "[hardware.force]\ndriver = \"ft300\"\npath = \"/tmp/y\"\n");
  const Config c = from_args({"--config", f.c_str()});
  try {
    (void)make_backend(c, contourd::tracker::default_arm());
    FAIL() << "brought up a missing device";
  } catch (const ConfigError& e) {
    FAIL() << "a missing device is not a configuration error: " << e.what();
  } catch (const std::runtime_error& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("dynamixel arm on " + missing), std::string::npos) << what;
    EXPECT_NE(what.find("bring-up failed at configure"), std::string::npos) << what;
  }
}

TEST(Config, FlagsOverrideTheFile) {
  const auto dir = temp_dir("flags");
  const auto f = write_file(
      dir / "c.toml",
      "[api]\nlisten = [\"unix:/tmp/a.sock\", \"tcp:127.0.0.1:7450\"]\n"
      "[store]\ndb = \"/tmp/file.db\"\n[daemon]\nlog_level = \"warn\"\n[sim]\nspeed = 2\n");
  const Config c = from_args({"--config", f.c_str(), "--db", "/tmp/flag.db", "--listen",
                              "unix:/tmp/b.sock", "--sim-speed", "max", "--log-level=debug"});
  EXPECT_EQ(c.store.db_path, "/tmp/flag.db");
  ASSERT_EQ(c.api.listen.size(), 1U);
  EXPECT_EQ(c.api.listen[0].to_string(), "unix:/tmp/b.sock");
  EXPECT_EQ(c.sim.speed, 0.0);
  EXPECT_EQ(c.daemon.log_level, "debug");
  const Config file_only = from_args({"--config", f.c_str()});
  EXPECT_EQ(file_only.api.listen.size(), 2U);
  EXPECT_EQ(file_only.sim.speed, 2.0);
}

TEST(Config, UnknownFlagIsRejected) {
  EXPECT_THROW((void)from_args({"--simulate"}), ConfigError);
  EXPECT_THROW((void)from_args({"--db"}), ConfigError);
  EXPECT_THROW((void)from_args({"--sim-speed", "-3"}), ConfigError);
}

TEST(Config, NonLoopbackTcpIsRefusedWithoutTlsNamingTheTlsKeys) {
  try {
    (void)from_args({"--listen", "tcp:0.0.0.0:7450"});
    FAIL();
  } catch (const ConfigError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("remote access needs the authenticated transport (TLS)"), std::string::npos)
        << what;
    EXPECT_NE(what.find("[tls] cert_file and key_file"), std::string::npos) << what;
    EXPECT_NE(what.find("--tls-cert-file"), std::string::npos) << what;
  }
  EXPECT_THROW((void)from_args({"--listen", "tcp:192.168.1.5:7450"}), ConfigError);
  // Parsed alone, any host is an address; whether it may be used depends on [tls].
  EXPECT_EQ(parse_listen_address("tcp:192.168.1.5:7450").host, "192.168.1.5");
  EXPECT_EQ(parse_listen_address("tcp:127.0.0.1:7450").port, 7450);
  EXPECT_EQ(parse_listen_address("tcp:[::1]:7450").host, "::1");
  EXPECT_EQ(parse_listen_address("tcp:localhost:1").host, "localhost");
  EXPECT_THROW((void)parse_listen_address("tcp:127.0.0.1:0"), ConfigError);
  EXPECT_THROW((void)parse_listen_address("udp:x"), ConfigError);
}

TEST(Config, EffectiveTomlReadsBack) {
  const auto dir = temp_dir("toml");
  Config c = from_args({"--listen", "tcp:127.0.0.1:7451", "--db", "/tmp/x.db", "--sim-speed", "3"});
  c.trace.param_overrides["step_m"] = 0.002;
  (void)set_param(c.trace.params, "step_m", 0.002);
  const auto f = write_file(dir / "round.toml", c.to_toml());
  const Config back = load_config_file(f.string());
  EXPECT_EQ(back.api.listen.at(0).to_string(), "tcp:127.0.0.1:7451");
  EXPECT_EQ(back.sim.speed, 3.0);
  EXPECT_EQ(back.trace.params.step_m, 0.002);
}

TEST(Config, StoreKeysReadBackAndAnUnsetDbIsLeftOut) {
  const auto dir = temp_dir("toml-store");
  const auto f = write_file(dir / "store.toml", "[store]\nmin_free_mb = 200\nkeep_contours = 50\n");
  const Config c = load_config_file(f.string());
  EXPECT_EQ(c.store.min_free_mb, 200U);
  EXPECT_EQ(c.store.keep_contours, 50U);
  // Before resolve_paths the db is unset: db = '' would not read back ("must not be empty").
  const std::string text = c.to_toml();
  EXPECT_EQ(text.find("db = "), std::string::npos) << text;
  const Config back = load_config_file(write_file(dir / "back.toml", text).string());
  EXPECT_EQ(back.store.min_free_mb, 200U);
  EXPECT_EQ(back.store.keep_contours, 50U);
  EXPECT_TRUE(back.store.db_path.empty());
}

TEST(ParamsMap, SetsByNameAndChecksKinds) {
  contourd::tracker::TrackerParams p;
  EXPECT_EQ(set_param(p, "step_m", 0.004), "");
  EXPECT_EQ(p.step_m, 0.004);
  EXPECT_EQ(set_param(p, "estimate_friction", 0.0), "");
  EXPECT_FALSE(p.estimate_friction);
  EXPECT_NE(set_param(p, "estimate_friction", 0.5), "");
  EXPECT_NE(set_param(p, "max_points", 10.5), "");
  EXPECT_NE(set_param(p, "nope", 1.0).find("unknown tracker parameter"), std::string::npos);
  EXPECT_NE(set_param(p, "step_m", std::nan("")), "");
  EXPECT_EQ(params_to_map(p).at("step_m"), 0.004);
  EXPECT_EQ(params_to_map(p).size(), param_names().size());
}

// ---------------------------------------------------------------------------------------------

namespace {
contourd::tracker::ContourPoint point(std::uint32_t seq, double x, double y) {
  contourd::tracker::ContourPoint p;
  p.seq = seq;
  p.t_s = seq * 0.01;
  p.p_m = {x, y};
  p.p_raw_m = {x + 0.001, y};
  p.f_table_n = {1.0, 2.0};
  p.n_in = {1.0, 0.0};
  p.q_rad.n = 5;
  for (std::size_t i = 0; i < 5; ++i) p.q_rad.v[i] = 0.1 * static_cast<double>(i) + seq;
  return p;
}
}  // namespace

TEST(Store, RoundTripsContoursAndPoints) {
  const auto dir = temp_dir("store");
  Store s((dir / "c.db").string());
  EXPECT_EQ(s.schema_version(), Store::kSchemaVersion);
  ContourMeta m;
  m.name = "a";
  m.params.step_m = 0.0025;
  m.params.mode = contourd::tracker::Mode::kStepwise;
  m.joint_count = 5;
  const auto id = s.create_contour(m);
  std::vector<contourd::tracker::ContourPoint> pts = {point(0, 0, 0), point(1, 0.01, 0),
                                                      point(2, 0.01, 0.01), point(3, 0, 0.01)};
  s.append_points(id, pts);
  s.finish_contour(id, true, true, 0, "", 4.5);
  const auto got = s.get(id);
  ASSERT_TRUE(got);
  EXPECT_FALSE(got->in_progress);
  EXPECT_TRUE(got->closed);
  EXPECT_EQ(got->point_count, 4U);
  EXPECT_NEAR(got->perimeter_m, 0.04, 1e-12);
  EXPECT_EQ(got->params.step_m, 0.0025);
  EXPECT_EQ(got->params.mode, contourd::tracker::Mode::kStepwise);
  const auto back = s.points(id, 1, 2);
  ASSERT_EQ(back.size(), 2U);
  EXPECT_EQ(back[0].seq, 1U);
  EXPECT_EQ(back[1].q_rad.n, 5U);
  EXPECT_EQ(back[1].q_rad.v[4], pts[2].q_rad.v[4]);
  EXPECT_EQ(back[1].p_raw_m.x, pts[2].p_raw_m.x);
  EXPECT_TRUE(s.remove(id));
  EXPECT_FALSE(s.get(id));
  EXPECT_TRUE(s.points(id, 0, 10).empty());
}

TEST(Store, MarksContoursLeftInProgressAsInterrupted) {
  const auto dir = temp_dir("interrupt");
  const auto path = (dir / "c.db").string();
  std::int64_t id = 0;
  {
    Store s(path);
    ContourMeta m;
    m.name = "crashed";
    m.joint_count = 5;
    id = s.create_contour(m);
    s.append_points(id, std::vector{point(0, 0, 0), point(1, 0.001, 0)});
  }
  Store s(path);
  EXPECT_EQ(s.mark_interrupted(), 1);
  const auto got = s.get(id);
  ASSERT_TRUE(got);
  EXPECT_FALSE(got->in_progress);
  EXPECT_FALSE(got->complete);
  EXPECT_EQ(got->fault, static_cast<int>(StoredFault::kCrash));
  EXPECT_EQ(got->point_count, 2U);
  EXPECT_EQ(s.mark_interrupted(), 0);
}

TEST(Store, RefusesADatabaseFromANewerVersion) {
  const auto dir = temp_dir("newer");
  const auto path = (dir / "c.db").string();
  { Store s(path); }
  {
    // Bump user_version behind the store's back.
    std::string cmd = "sqlite3 '" + path + "' 'PRAGMA user_version = 99'";
    if (std::system(cmd.c_str()) != 0) GTEST_SKIP() << "sqlite3 command-line tool not available";
  }
  try {
    Store s(path);
    FAIL() << "opened a newer schema";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("newer"), std::string::npos) << e.what();
  }
}

TEST(StoreWriter, WritesBatchesAndEndsContoursInOrder) {
  const auto dir = temp_dir("writer");
  Store s((dir / "c.db").string());
  ContourMeta m;
  m.joint_count = 5;
  const auto id = s.create_contour(m);
  contourd::rt::SpscRing<StoreRecord> ring(1024);
  StoreWriter w(s, ring, 16, 0.01);
  for (std::uint32_t i = 0; i < 500; ++i) {
    StoreRecord r;
    r.contour_id = id;
    r.point = point(i, 0.001 * i, 0);
    while (!ring.try_push(r)) std::this_thread::yield();
  }
  StoreRecord end;
  end.kind = StoreRecord::Kind::kEnd;
  end.contour_id = id;
  end.closed = false;
  end.fault = 1;
  contourd::tracker::Transition jam;
  jam.code = contourd::tracker::TransitionCode::kJam;
  jam.value[0] = 31.5;
  jam.value[1] = 30.0;
  end.note = TrackerNote::of(jam);
  while (!ring.try_push(end)) std::this_thread::yield();
  w.stop();
  const auto got = s.get(id);
  ASSERT_TRUE(got);
  EXPECT_EQ(got->point_count, 500U);
  EXPECT_FALSE(got->in_progress);
  EXPECT_EQ(got->fault, 1);
  EXPECT_EQ(got->fault_message, "jam: |F| = 31.5 N > f_jam 30 N, backing off");
  EXPECT_NEAR(got->perimeter_m, 0.499, 1e-9);
  EXPECT_EQ(w.ended(), 1U);
}

// The stored message of a fault keeps what the cause source says (a device's own text, as the
// status gives it); a contour that closed is not asked about.
TEST(StoreWriter, AddsTheFaultsCauseToTheStoredMessage) {
  const auto dir = temp_dir("writer-cause");
  Store s((dir / "c.db").string());
  ContourMeta m;
  m.joint_count = 5;
  const auto faulted = s.create_contour(m);
  const auto closed = s.create_contour(m);
  contourd::rt::SpscRing<StoreRecord> ring(64);
  StoreWriter w(s, ring, 16, 0.01);
  std::vector<int> asked;
  w.set_fault_cause([&asked](int fault) {
    asked.push_back(fault);
    return std::string("arm (canopen arm on can0): node 3 (joint 3): EMCY 0x8611");
  });
  const auto arm = static_cast<int>(contourd::tracker::FaultCode::kArm);
  for (const auto id : {faulted, closed}) {
    StoreRecord end;
    end.kind = StoreRecord::Kind::kEnd;
    end.contour_id = id;
    end.closed = id == closed;
    end.complete = id == closed;
    end.fault = id == faulted ? arm : 0;
    if (id == faulted) {
      contourd::tracker::Transition t;
      t.code = contourd::tracker::TransitionCode::kArmFault;
      t.phase = contourd::tracker::Phase::kTrace;
      end.note = TrackerNote::of(t);
    }
    while (!ring.try_push(end)) std::this_thread::yield();
  }
  w.stop();
  const auto got = s.get(faulted);
  ASSERT_TRUE(got);
  EXPECT_EQ(got->fault, arm);
  EXPECT_NE(got->fault_message.find("the arm driver reports a fault in trace"), std::string::npos)
      << got->fault_message;
  EXPECT_NE(got->fault_message.find(" [arm (canopen arm on can0): node 3 (joint 3): EMCY 0x8611]"),
            std::string::npos)
      << got->fault_message;
  EXPECT_EQ(asked, std::vector<int>{arm});
  const auto ok = s.get(closed);
  ASSERT_TRUE(ok);
  EXPECT_EQ(ok->fault_message, "");
}

TEST(TrackerNote, WordsATransitionAsTheTrackerSentenceAndTheDaemonsOwnEndsInFixedSentences) {
  contourd::tracker::Transition t;
  t.code = contourd::tracker::TransitionCode::kEStop;
  t.phase = contourd::tracker::Phase::kTrace;
  EXPECT_EQ(word(TrackerNote::of(t)),
            "estop: emergency stop, holding the measured position (was trace)");
  EXPECT_EQ(word(TrackerNote::of(TrackerNote::Kind::kShutdown)),
            "contourd stopped during the trace: retreated safely");
  EXPECT_EQ(word(TrackerNote::of(TrackerNote::Kind::kClientAbort)), "aborted by a client");
  EXPECT_EQ(word(TrackerNote{}), "");
  EXPECT_EQ(word(TrackerNote::of(contourd::tracker::Transition{})), "");
}

TEST(Backend, TheSimCellFileReachesTheSimulatorAndABadOneIsRefusedNamingTheField) {
  const auto dir = temp_dir("cell");
  const auto bad = write_file(dir / "short.json", R"({"joints": [{}, {}]})");
  const Config c = from_args({"--sim", "--cell", bad.c_str()});
  EXPECT_EQ(c.sim.cell, bad.string());
  EXPECT_NE(c.to_toml().find("short.json"), std::string::npos) << c.to_toml();
  try {
    (void)make_backend(c, contourd::tracker::default_arm());
    FAIL() << "accepted a cell file with 2 joints for a 5-joint arm";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("short.json: joints: has 2 entries, the arm has 5 joints"),
              std::string::npos)
        << e.what();
  }
  // Without the flag the cell is nominal and needs no file.
  EXPECT_NE(from_args({"--sim"}).to_toml().find("cell = 'nominal'"), std::string::npos);
}

TEST(Config, LeaseAndRestartSectionsFlagAndMarkerDefault) {
  const auto dir = temp_dir("lease");
  const auto f = write_file(dir / "l.toml",
                            "[lease]\ngrace_s = 0.75\n[restart]\nrequire_reset = false\n"
                            "marker = \"/tmp/cell.running\"\n");
  const Config c = load_config_file(f.string());
  EXPECT_EQ(c.lease.grace_s, 0.75);
  EXPECT_FALSE(c.restart.require_reset);
  EXPECT_EQ(c.restart.marker_path, "/tmp/cell.running");
  const Config d;
  EXPECT_EQ(d.lease.grace_s, 2.0);
  EXPECT_TRUE(d.restart.require_reset);
  const auto bad = write_file(dir / "bad.toml", "[lease]\ngrace_s = 100\n");
  try {
    (void)load_config_file(bad.string());
    FAIL() << "grace_s 100 accepted";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("bad.toml:2:"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("lease.grace_s must be in 0..60 s, got 100"),
              std::string::npos)
        << e.what();
  }
  EXPECT_EQ(from_args({"--lease-grace-s", "0.3"}).lease.grace_s, 0.3);
  EXPECT_THROW((void)from_args({"--lease-grace-s", "soon"}), ConfigError);
  Config r = from_args({"--db", "/tmp/x.db"});
  std::vector<std::string> notes;
  resolve_paths(r, notes);
  EXPECT_EQ(r.restart.marker_path, "/tmp/x.db.running");
  // The effective configuration reads back, marker and all.
  const auto round = write_file(dir / "round.toml", r.to_toml());
  EXPECT_EQ(load_config_file(round.string()).restart.marker_path, "/tmp/x.db.running");
}
