// The [safety] envelope in the daemon: read from the configuration, checked for consistency,
// reported, and every request parameter beyond it refused naming the limit and the value.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "contourd/daemon/api_convert.hpp"
#include "contourd/daemon/calibrate_options.hpp"
#include "contourd/daemon/config.hpp"
#include "contourd/daemon/locate_options.hpp"
#include "contourd/daemon/safety.hpp"
#include "contourd/tracker/arm_model.hpp"

namespace fs = std::filesystem;
namespace v1 = contour::v1;
using namespace contourd::daemon;

namespace {

const contourd::tracker::Kinematics& kin() {
  static const contourd::tracker::Kinematics k(contourd::tracker::default_arm());
  return k;
}

fs::path config_path(const std::string& toml) {
  const fs::path p =
      fs::temp_directory_path() / ("contourd-safety-" + std::to_string(::getpid()) + ".toml");
  std::ofstream(p) << toml;
  return p;
}

std::string config_error(const std::string& toml) {
  const fs::path p = config_path(toml);
  std::string what;
  try {
    (void)load_config_file(p.string());
  } catch (const ConfigError& e) {
    what = e.what();
  }
  fs::remove(p);
  return what;
}

bool contains(const std::string& s, const std::string& needle) {
  return s.find(needle) != std::string::npos;
}

std::optional<RequestError> trace_with(const std::string& name, double value,
                                       const SafetyConfig& s = {}) {
  v1::StartTrace m;
  (*m.mutable_params())[name] = value;
  TraceStart out;
  return to_trace_start(m, TraceDefaults{}, kin(), out, s);
}

}  // namespace

TEST(SafetyConfig, ReadsTheSectionAndReportsIt) {
  const fs::path p = config_path(
      "[safety]\nf_jam_max_n = 15.0\nf_safety_n = 18.0\nspeed_max_m_s = 0.2\nx_min_m = -0.1\n"
      "joint_step_max_rad = 0.005\n");
  const Config c = load_config_file(p.string());
  fs::remove(p);
  EXPECT_DOUBLE_EQ(c.safety.f_jam_max_n, 15.0);
  EXPECT_DOUBLE_EQ(c.safety.tracker.f_safety_n, 18.0);
  EXPECT_DOUBLE_EQ(c.safety.speed_max_m_s, 0.2);
  EXPECT_DOUBLE_EQ(c.safety.tracker.x_min_m, -0.1);
  EXPECT_DOUBLE_EQ(c.safety.tracker.joint_step_max_rad, 0.005);
  const auto m = safety_to_map(c.safety);
  EXPECT_DOUBLE_EQ(m.at("f_safety_n"), 18.0);
  EXPECT_DOUBLE_EQ(m.at("joint_step_max_rad"), 0.005);
  EXPECT_DOUBLE_EQ(m.at("sensor_stale_max_s"), SafetyConfig{}.sensor_stale_max_s);
  EXPECT_DOUBLE_EQ(m.at("sensor_frozen_max_s"), SafetyConfig{}.sensor_frozen_max_s);
  EXPECT_TRUE(contains(c.to_toml(), "[safety]"));
  EXPECT_TRUE(contains(c.to_toml(), "f_jam_max_n = 15"));
}

TEST(SafetyConfig, TheShippedExampleGivesTheDefaults) {
  const Config c = load_config_file(CONTOURD_SOURCE_DIR "/systemd/contourd.toml");
  EXPECT_EQ(safety_to_map(c.safety), safety_to_map(SafetyConfig{}));
}

TEST(SafetyConfig, RefusesBadValuesAndAnInconsistentEnvelope) {
  EXPECT_TRUE(contains(config_error("[safety]\nf_jam_maks_n = 3.0\n"),
                       "unknown key 'safety.f_jam_maks_n'"));
  EXPECT_TRUE(contains(config_error("[safety]\nspeed_max_m_s = -1.0\n"),
                       "safety.speed_max_m_s must be positive"));
  const std::string e = config_error("[safety]\nf_safety_n = 15.0\n");
  EXPECT_TRUE(contains(e, "f_safety_n (15 N) must be above safety.f_jam_max_n (20 N)")) << e;
  EXPECT_TRUE(contains(config_error("[safety]\nx_min_m = 0.3\n"), "x_min_m (0.3) must be below"));
  // The trace defaults must lie inside the envelope, whichever section comes first.
  const std::string d =
      config_error("[tracker.params]\nf_jam_n = 30.0\n[safety]\nf_safety_n = 40\n");
  EXPECT_TRUE(contains(d, "[tracker.params] f_jam_n = 30 N is beyond")) << d;
  EXPECT_TRUE(contains(d, "f_jam_max_n = 20 N")) << d;
  EXPECT_TRUE(contains(config_error("[safety]\nsensor_frozen_max_s = 0\n"),
                       "safety.sensor_frozen_max_s must be positive"));
  const std::string f = config_error("[tracker.params]\nsensor_frozen_s = 0.6\n");
  EXPECT_TRUE(contains(f, "[tracker.params] sensor_frozen_s = 0.6 s is beyond")) << f;
  EXPECT_TRUE(contains(f, "sensor_frozen_max_s = 0.5 s")) << f;
}

TEST(SafetyEnvelope, StartTraceParametersBeyondItAreRefusedNamingTheLimit) {
  EXPECT_FALSE(trace_with("f_jam_n", 15.0).has_value());  // inside: accepted
  const auto jam = trace_with("f_jam_n", 1e6);
  ASSERT_TRUE(jam.has_value());
  EXPECT_EQ(jam->code, v1::Error::INVALID_ARGUMENT);
  EXPECT_EQ(jam->field, "start_trace.params.f_jam_n");
  EXPECT_TRUE(contains(jam->message, "f_jam_n = 1e+06 N")) << jam->message;
  EXPECT_TRUE(contains(jam->message, "[safety] f_jam_max_n = 20 N")) << jam->message;

  const auto stale = trace_with("sensor_stale_s", 1e6);
  ASSERT_TRUE(stale.has_value());
  EXPECT_EQ(stale->field, "start_trace.params.sensor_stale_s");
  EXPECT_TRUE(contains(stale->message, "sensor_stale_max_s = 0.2 s")) << stale->message;

  // The frozen-readings time: inside the tracker's own range (0, 1] s but beyond the cell's cap.
  EXPECT_FALSE(trace_with("sensor_frozen_s", 0.45).has_value());
  const auto frozen = trace_with("sensor_frozen_s", 0.8);
  ASSERT_TRUE(frozen.has_value());
  EXPECT_EQ(frozen->code, v1::Error::INVALID_ARGUMENT);
  EXPECT_EQ(frozen->field, "start_trace.params.sensor_frozen_s");
  EXPECT_TRUE(contains(frozen->message, "sensor_frozen_s = 0.8 s")) << frozen->message;
  EXPECT_TRUE(contains(frozen->message, "[safety] sensor_frozen_max_s = 0.5 s")) << frozen->message;
  SafetyConfig strict;
  strict.sensor_frozen_max_s = 0.2;
  const auto strict_frozen = trace_with("sensor_frozen_s", 0.25, strict);
  ASSERT_TRUE(strict_frozen.has_value());
  EXPECT_TRUE(contains(strict_frozen->message, "sensor_frozen_max_s = 0.2 s"))
      << strict_frozen->message;

  const struct {
    const char* param;
    double value;
    const char* limit;
  } cases[] = {
      {"f_touch_n", 9.0, "f_contact_max_n"},         {"f_band_max_n", 9.0, "f_contact_max_n"},
      {"transit_speed_m_s", 0.5, "speed_max_m_s"},   {"tangential_speed_m_s", 0.3, "speed_max_m_s"},
      {"transit_accel_m_s2", 2.0, "accel_max_m_s2"}, {"safe_height_m", 0.2, "z_max_m"}};
  for (const auto& k : cases) {
    const auto e = trace_with(k.param, k.value);
    ASSERT_TRUE(e.has_value()) << k.param;
    EXPECT_EQ(e->field, std::string("start_trace.params.") + k.param);
    EXPECT_TRUE(contains(e->message, std::string("[safety] ") + k.limit)) << e->message;
  }
  // A narrower envelope refuses what the default one takes.
  SafetyConfig narrow;
  narrow.tracker.z_min_m = 0.012;
  const auto low = trace_with("f_jam_n", 10.0, narrow);  // tracing height 10 mm < 12 mm
  ASSERT_TRUE(low.has_value());
  EXPECT_EQ(low->field, "start_trace.params.tracing_height_m");
  EXPECT_TRUE(contains(low->message, "z_min_m = 0.012 m")) << low->message;
}

TEST(SafetyEnvelope, AStartPointOutsideTheWorkspaceBoxIsRefused) {
  SafetyConfig s;
  s.tracker.x_min_m = -0.100;
  v1::StartTrace m;
  m.set_start_x_mm(-120.0);
  m.set_start_y_mm(0.0);
  TraceStart out;
  const auto e = to_trace_start(m, TraceDefaults{}, kin(), out, s);
  ASSERT_TRUE(e.has_value());
  EXPECT_EQ(e->field, "start_trace.start_x_mm");
  EXPECT_TRUE(contains(e->message, "start point (-120.0, 0.0) mm is outside")) << e->message;
  EXPECT_TRUE(contains(e->message, "-100.0 .. 250.0 mm")) << e->message;
  EXPECT_FALSE(to_trace_start(m, TraceDefaults{}, kin(), out, SafetyConfig{}).has_value());
}

TEST(SafetyEnvelope, ReplayLocateAndCalibrateOptionsBeyondItAreRefused) {
  v1::StartReplay rp;
  rp.set_mode(v1::REPLAY_MODE_CONTACT);
  rp.set_process_force_n(9.0);
  ReplayStart rs;
  const auto r = to_replay_start(rp, rs, SafetyConfig{});
  ASSERT_TRUE(r.has_value());
  EXPECT_EQ(r->field, "start_replay.process_force_n");
  EXPECT_TRUE(contains(r->message, "process_force_n = 9 N")) << r->message;
  EXPECT_TRUE(contains(r->message, "f_contact_max_n = 8 N")) << r->message;
  rp.set_process_force_n(6.0);
  EXPECT_FALSE(to_replay_start(rp, rs, SafetyConfig{}).has_value());

  SafetyConfig slow;
  slow.speed_max_m_s = 0.010;
  v1::LocatePart lp;
  (*lp.mutable_params())["touch_speed_mm_s"] = 20.0;
  LocateSetup ls;
  const auto l = to_locate_setup(lp, 0.002, ls, slow);
  ASSERT_TRUE(l.has_value());
  EXPECT_EQ(l->field, "locate_part.params.touch_speed_mm_s");
  EXPECT_TRUE(contains(l->message, "touch_speed_mm_s = 20 mm/s")) << l->message;
  EXPECT_TRUE(contains(l->message, "speed_max_m_s (in mm/s) = 10 mm/s")) << l->message;
  EXPECT_FALSE(to_locate_setup(lp, 0.002, ls, SafetyConfig{}).has_value());
  v1::LocatePart far;
  far.set_near_x_mm(400.0);
  const auto n = to_locate_setup(far, 0.002, ls, SafetyConfig{});
  ASSERT_TRUE(n.has_value());
  EXPECT_EQ(n->field, "locate_part.near_x_mm");

  v1::Calibrate cm;
  (*cm.mutable_params())["force_max_n"] = 9.0;
  CalibrateSetup cs;
  contourd::tracker::TrackerParams tp;
  const auto c = to_calibrate_setup(cm, tp, cs, SafetyConfig{});
  ASSERT_TRUE(c.has_value());
  EXPECT_EQ(c->field, "calibrate.params.force_max_n");
  EXPECT_TRUE(contains(c->message, "force_max_n = 9 N")) << c->message;
  (*cm.mutable_params())["force_max_n"] = 6.0;
  (*cm.mutable_params())["touch_speed_mm_s"] = 20.0;
  const auto cs2 = to_calibrate_setup(cm, tp, cs, slow);
  ASSERT_TRUE(cs2.has_value());
  EXPECT_EQ(cs2->field, "calibrate.params.touch_speed_mm_s");
}

TEST(SafetyEnvelope, LocateAndCalibrateShareOneRangeCheck) {
  // Both word a value outside an option's range the same way.
  v1::LocatePart lp;
  (*lp.mutable_params())["touch_speed_mm_s"] = 60.0;
  LocateSetup ls;
  const auto l = to_locate_setup(lp, 0.002, ls);
  v1::Calibrate cm;
  (*cm.mutable_params())["touch_speed_mm_s"] = 60.0;
  CalibrateSetup cs;
  const auto c = to_calibrate_setup(cm, contourd::tracker::TrackerParams{}, cs);
  ASSERT_TRUE(l.has_value() && c.has_value());
  EXPECT_EQ(l->message, "touch_speed_mm_s must be above 0 and at most 50, got 60");
  EXPECT_EQ(c->message, l->message);
  (*lp.mutable_params())["touches_max"] = 3.5;
  lp.mutable_params()->erase("touch_speed_mm_s");
  const auto t = to_locate_setup(lp, 0.002, ls);
  ASSERT_TRUE(t.has_value());
  EXPECT_EQ(t->message, "touches_max must be an integer in 3 .. 50, got 3.5");
}

TEST(SafetyEnvelope, TheSafetyForceFaultHasItsNameAndWireCode) {
  EXPECT_STREQ(fault_name(16), "safety_force");
  EXPECT_EQ(fault_to_proto(static_cast<int>(contourd::tracker::FaultCode::kSafetyForce)),
            v1::FAULT_SAFETY_FORCE);
  EXPECT_EQ(static_cast<int>(v1::FAULT_SAFETY_FORCE), 16);
}
