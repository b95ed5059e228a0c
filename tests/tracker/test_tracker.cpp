// The tracker's state machine against the analytic cell: phases and their messages, the
// initialise/approach/search rules, the faults and their back-off, commands (abort, estop,
// reset, home, replay), and that step() never allocates.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <new>

#include "analytic_cell.hpp"
#include "contourd/tracker/replay.hpp"
#include "contourd/tracker/tracker.hpp"
#include "contourd/tracker/wording.hpp"
#include "limit_malloc.hpp"
#include "rig.hpp"

namespace contourd::tracker {
namespace {

using test::AnalyticCellOptions;
using test::RunStats;
using test_rig::any_message;
using test_rig::arm;
using test_rig::counted_step;
using test_rig::from_left;
using test_rig::Rig;
using ::testing::HasSubstr;

TEST(Tracker, NamesEveryPhaseAndFault) {
  EXPECT_STREQ(to_string(Phase::kTrace), "trace");
  EXPECT_STREQ(to_string(FaultCode::kJam), "jam");
  EXPECT_STREQ(to_string(FaultCode::kReplayForce), "replay_force");
}

TEST(Tracker, ReportsEveryTransitionWithAReasonAndValues) {
  TrackerParams p;
  p.mode = Mode::kStepwise;
  Rig rig("square-60", p);
  ASSERT_TRUE(rig.tracker.start(from_left()));
  TrackerOutput out;
  Phase last = Phase::kIdle;
  std::vector<std::string> seen;
  for (int i = 0; i < 400000; ++i) {
    rig.tracker.step(rig.cell.input(), out);
    if (out.phase != last) {
      EXPECT_TRUE(out.transition) << to_string(last) << " -> " << to_string(out.phase);
      const std::string message = word_transition(out.event);
      EXPECT_GT(message.size(), 10u) << to_string(out.phase);
      seen.push_back(message);
      last = out.phase;
    }
    rig.cell.step(0.001, out.q_cmd_rad, out.command_valid);
    if (out.phase == Phase::kDone || out.phase == Phase::kFault) break;
  }
  ASSERT_EQ(out.phase, Phase::kDone);
  // initialise, approach, acquire, trace, closed, retreat, done.
  ASSERT_EQ(seen.size(), 7u);
  double f_contact = 0.0, dist_mm = 0.0;
  EXPECT_EQ(
      std::sscanf(seen[2].c_str(), "contact at |F| = %lf N after %lf mm", &f_contact, &dist_mm), 2)
      << seen[2];
  EXPECT_GT(f_contact, p.f_contact_min_n);
  EXPECT_NEAR(dist_mm, 78.0, 2.0);  // start at x = -110 mm, wall at -30 mm, tip radius 2 mm
  EXPECT_THAT(seen[1], HasSubstr("bias"));
  EXPECT_THAT(seen[3], HasSubstr("in the band"));
  EXPECT_THAT(seen[4], HasSubstr("closed: re-entered the stop circle"));
}

TEST(Tracker, TakesAnotherArmModelOnlyWhileIdleWithoutAllocating) {
  Rig rig;
  TrackerOutput out;
  rig.tracker.step(rig.cell.input(), out);
  const Vec3 nominal_tip = out.tip_m;
  // A calibrated model: the tip 1 mm further along the last link's x axis.
  ArmSpec shifted = arm().spec();
  shifted.tool_offset_m.x += 0.001;
  const Kinematics calibrated(shifted);
  test::allocations::reset();
  test::allocations::arm();
  const bool taken = rig.tracker.set_arm(calibrated);
  test::allocations::disarm();
  ASSERT_TRUE(taken);
  EXPECT_EQ(test::allocations::counted(), 0);
  rig.tracker.step(rig.cell.input(), out);
  EXPECT_NEAR((out.tip_m - nominal_tip).norm(), 0.001, 1e-9)
      << "the measured tip is the new model's forward kinematics";

  ArmSpec fewer = arm().spec();
  fewer.joints.pop_back();
  fewer.home_rad.n = fewer.joints.size();
  const Kinematics other_arm(fewer);
  EXPECT_FALSE(rig.tracker.set_arm(other_arm)) << "another number of joints";

  ASSERT_TRUE(rig.tracker.start(from_left()));
  EXPECT_FALSE(rig.tracker.set_arm(arm())) << "a trace about to start keeps its model";
  for (int i = 0; i < 50; ++i) {
    rig.tracker.step(rig.cell.input(), out);
    rig.cell.step(0.001, out.q_cmd_rad, out.command_valid);
  }
  EXPECT_NE(out.phase, Phase::kIdle);
  EXPECT_FALSE(rig.tracker.set_arm(arm())) << "nor one that runs";
  const RunStats st = test::run_closed_loop(rig.tracker, rig.cell, 120.0);
  ASSERT_EQ(st.phase, Phase::kDone);
  EXPECT_TRUE(rig.tracker.set_arm(arm())) << "done: idle again";
}

TEST(Tracker, RefusesToStartWhileBusyAndAcceptsAfterDone) {
  Rig rig;
  ASSERT_TRUE(rig.tracker.start(from_left()));
  EXPECT_FALSE(rig.tracker.start(from_left()));
  EXPECT_FALSE(rig.tracker.home());
  const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 120.0);
  ASSERT_EQ(s.phase, Phase::kDone);
  EXPECT_TRUE(rig.tracker.start(from_left()));
}

TEST(Tracker, MeasuresBiasAndNoiseBeforeTheApproach) {
  AnalyticCellOptions o;
  o.bias_n = {0.8, -0.45};
  o.noise_sigma_n = 0.02;
  Rig rig("square-60", {}, o);
  ASSERT_TRUE(rig.tracker.start(from_left()));
  TrackerOutput out;
  for (int i = 0; i < 100000 && out.phase != Phase::kApproach; ++i) {
    rig.tracker.step(rig.cell.input(), out);
    rig.cell.step(0.001, out.q_cmd_rad, out.command_valid);
  }
  ASSERT_EQ(out.phase, Phase::kApproach);
  // 200 samples: the mean is within a few sigma / sqrt(200).
  EXPECT_NEAR(out.bias_n.x, 0.8, 0.006);
  EXPECT_NEAR(out.bias_n.y, -0.45, 0.006);
  EXPECT_NEAR(out.noise_sigma_n, 0.02, 0.004);
  // It stood at the start point at tracing height to measure.
  EXPECT_NEAR(rig.cell.tip_m().x, -0.110, 1e-4);
  EXPECT_NEAR(rig.cell.tip_m().z, TrackerParams{}.tracing_height_m, 1e-4);
}

TEST(Tracker, RefusesAContactThresholdThatNoiseWouldCross) {
  AnalyticCellOptions o;
  o.noise_sigma_n = 0.2;  // 5 sigma = 1 N > f_contact_min 0.5 N
  Rig rig("square-60", {}, o);
  ASSERT_TRUE(rig.tracker.start(from_left()));
  const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 60.0);
  EXPECT_EQ(s.phase, Phase::kFault);
  EXPECT_EQ(s.fault, FaultCode::kNoise);
  EXPECT_TRUE(any_message(s, "raise f_contact_min_n"));
}

TEST(Tracker, FailsTheApproachPastTheMaximumDistanceAndRises) {
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    TrackerParams p;
    p.mode = m;
    p.approach_max_distance_m = 0.040;  // the square's edge is 80 mm away
    Rig rig("square-60", p);
    ASSERT_TRUE(rig.tracker.start(from_left()));
    const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 120.0);
    EXPECT_EQ(s.fault, FaultCode::kApproachFailed);
    EXPECT_EQ(s.phase, Phase::kFault);
    EXPECT_TRUE(any_message(s, "no contact within approach_max_distance 40 mm"));
    EXPECT_NEAR(s.tip_end_m.z, p.safe_height_m, 1e-3);
    EXPECT_NEAR(s.tip_at_fault_m.x, -0.070, 1.5e-3);  // it went 40 mm
  }
}

TEST(Tracker, RefusesAStartPointThatTouchesThePartAndBacksOff) {
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    TrackerParams p;
    p.mode = m;
    Rig rig("square-60", p);
    TraceRequest r;
    // The tip (radius 2 mm) is commanded 0.6 mm into the square's left wall (x = -30 mm): with
    // the arm's compliance in series that is about 2-3 N, which the bias would otherwise swallow.
    r.start_m = {-0.030 - 0.002 + 0.0006, 0.0};
    r.heading_rad = 0.0;
    ASSERT_TRUE(rig.tracker.start(r));
    const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 60.0);
    EXPECT_EQ(s.phase, Phase::kFault);
    EXPECT_EQ(s.fault, FaultCode::kApproachFailed);
    EXPECT_TRUE(any_message(s, "start blocked")) << s.messages.back();
    EXPECT_EQ(s.points.size(), 0u);
    // Backed off the wall (away from +x) and rose to the safe height.
    EXPECT_LT(s.tip_end_m.x, r.start_m.x - 1e-3);
    EXPECT_NEAR(s.tip_end_m.z, TrackerParams{}.safe_height_m, 1e-3);
  }
}

TEST(Tracker, SearchesParallelLinesUntilOneTouches) {
  TrackerParams p;
  Rig rig("square-60", p, {}, Vec2{0.0, 0.075});  // y 45..105 mm: lines 0, +-15, +-30 miss
  TraceRequest r;
  r.search = true;
  r.heading_rad = 0.0;
  r.search_half_width_m = 0.120;
  r.search_spacing_m = 0.015;
  ASSERT_TRUE(rig.tracker.start(r));
  const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 600.0);
  EXPECT_TRUE(s.closed);
  EXPECT_EQ(s.phase, Phase::kDone);
  EXPECT_TRUE(any_message(s, "on line 6 of 17")) << s.messages[2];
  EXPECT_FALSE(s.collided);
}

TEST(Tracker, SearchFailsOnlyWhenEveryLineMisses) {
  TrackerParams p;
  Rig rig("square-60", p, {}, Vec2{0.0, 0.075});
  TraceRequest r;
  r.search = true;
  r.search_half_width_m = 0.030;  // lines at 0, +-15, +-30 mm: all below the part
  r.search_spacing_m = 0.015;
  ASSERT_TRUE(rig.tracker.start(r));
  const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 600.0);
  EXPECT_EQ(s.fault, FaultCode::kApproachFailed);
  EXPECT_TRUE(any_message(s, "no contact on any of 5 search lines"));
}

/// Runs a trace until `points` points are recorded, then calls `inject`, then runs to the end.
template <typename Inject>
RunStats trace_then(Rig& rig, std::uint32_t points, Inject&& inject, double t_max = 300.0) {
  bool done = false;
  return test::run_closed_loop(rig.tracker, rig.cell, t_max, [&](const TrackerOutput& o) {
    if (!done && o.points >= points) {
      done = true;
      inject(o);
    }
  });
}

TEST(Tracker, BacksOffAtOnceWhenJammed) {
  // Continuous: a force that stays above f_jam past the impact reflex's hold is a jam (a brief
  // one is an impact: ContinuousTraceMeetsABriefForceAboveTheJamLimitWithTheReflex).
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    TrackerParams p;
    p.mode = m;
    Rig rig("square-60", p);
    ASSERT_TRUE(rig.tracker.start(from_left()));
    double gap_at_jam = 0.0;
    double gap_min_after = 1.0;
    bool jammed = false;
    const RunStats s =
        test::run_closed_loop(rig.tracker, rig.cell, 300.0, [&](const TrackerOutput& o) {
          if (o.points == 40 && !jammed) {
            jammed = true;
            const double hold_s = m == Mode::kContinuous ? 4.0 * p.impact_hold_s : 0.010;
            rig.cell.add_spike(o.f_corrected_n.normalized() * 12.0, hold_s);  // force jumps to 15 N
            gap_at_jam = rig.cell.signed_distance_m(rig.cell.tip_m().xy());
          } else if (jammed && o.phase == Phase::kRetreat) {
            const double g = rig.cell.signed_distance_m(rig.cell.tip_m().xy());
            gap_min_after = std::min(gap_min_after, g);
          }
        });
    EXPECT_EQ(s.fault, FaultCode::kJam) << test::mode_name(m);
    EXPECT_EQ(s.phase, Phase::kFault);
    EXPECT_TRUE(any_message(s, "jam: |F| = ")) << s.messages.back();
    EXPECT_TRUE(any_message(s, "> f_jam 10 N, backing off"));
    // Never pushed further into the part, backed off clear of it, then rose.
    EXPECT_GE(gap_min_after, gap_at_jam - 0.1e-3);
    EXPECT_GT(s.gap_end_m, arm().spec().tip_radius_m + 2e-3);
    EXPECT_NEAR(s.tip_end_m.z, p.safe_height_m, 1e-3);
  }
}

TEST(Tracker, ContinuousTraceMeetsABriefForceAboveTheJamLimitWithTheReflex) {
  TrackerParams p;
  p.mode = Mode::kContinuous;
  Rig rig("square-60", p);
  ASSERT_TRUE(rig.tracker.start(from_left()));
  bool hit = false;
  Vec3 tip_sp_at_hit_m;
  double moved_back_m = 0.0;  // the set-point's step away along the force at the reflex
  Vec2 u;
  const RunStats s =
      test::run_closed_loop(rig.tracker, rig.cell, 300.0, [&](const TrackerOutput& o) {
        if (o.points == 40 && !hit) {
          hit = true;
          u = o.f_corrected_n.normalized();
          rig.cell.add_spike(u * 12.0, 0.010);  // 15 N for 10 ms: an impact
          tip_sp_at_hit_m = arm().tip_position(o.q_cmd_rad);
        } else if (hit && moved_back_m == 0.0 && o.transition &&
                   o.event.code == TransitionCode::kImpactReflex) {
          moved_back_m = -(arm().tip_position(o.q_cmd_rad) - tip_sp_at_hit_m).xy().dot(u);
        }
      });
  EXPECT_EQ(s.fault, FaultCode::kNone) << s.messages.back();
  EXPECT_TRUE(s.closed);
  const std::string m = test_rig::find_message(s, "impact: |F| = ");
  EXPECT_NE(m.find("> f_jam 10 N"), std::string::npos) << m;
  EXPECT_NE(m.find("(reflex 1 of 20)"), std::string::npos) << m;
  EXPECT_FALSE(any_message(s, "jam: |F| = "));
  // The set-point stepped back along the force (from the motors, which lag the set-point).
  EXPECT_GT(moved_back_m, 0.0);
  EXPECT_LE(moved_back_m, p.impact_backoff_max_m + 1e-3);
}

TEST(Tracker, WithoutTheReflexABriefForceAboveTheJamLimitIsAJam) {
  TrackerParams p;
  p.mode = Mode::kContinuous;
  p.impact_reflex_max = 0;
  Rig rig("square-60", p);
  ASSERT_TRUE(rig.tracker.start(from_left()));
  bool hit = false;
  const RunStats s =
      test::run_closed_loop(rig.tracker, rig.cell, 300.0, [&](const TrackerOutput& o) {
        if (o.points == 40 && !hit) {
          hit = true;
          rig.cell.add_spike(o.f_corrected_n.normalized() * 12.0, 0.010);
        }
      });
  EXPECT_EQ(s.fault, FaultCode::kJam);
  EXPECT_FALSE(any_message(s, "impact: "));
}

// A sensor drifting while the probe approaches through free space (0.1 N/s, twenty times what a
// warming sensor drifts, so that it shows within one approach): the bias follows the free-space
// reading, so contact is made at the part (78 mm from the start); with the tracking off
// (bias_track_tau_s = 0) the drift alone reads as contact before the part is reached.
TEST(Tracker, TheBiasFollowsAFreeSpaceDriftWhileApproaching) {
  for (const double tau_s : {TrackerParams{}.bias_track_tau_s, 0.0}) {
    TrackerParams p;
    p.mode = Mode::kContinuous;
    p.bias_track_tau_s = tau_s;
    Rig rig("square-60", p);
    const Vec2 bias0_n = rig.cell.bias_n();
    ASSERT_TRUE(rig.tracker.start(from_left()));
    double t_approach_s = -1.0;
    const RunStats s =
        test::run_closed_loop(rig.tracker, rig.cell, 300.0, [&](const TrackerOutput& o) {
          if (o.phase != Phase::kApproach) return;  // drifts only while approaching
          if (t_approach_s < 0.0) t_approach_s = rig.cell.time_s();
          rig.cell.set_bias(bias0_n + Vec2{0.1, 0.0} * (rig.cell.time_s() - t_approach_s));
        });
    const std::string m = test_rig::find_message(s, "contact at |F| = ");
    ASSERT_FALSE(m.empty());
    const double after_mm = std::atof(m.substr(m.find(" after ") + 7).c_str());
    if (tau_s > 0.0) {
      EXPECT_NEAR(after_mm, 78.0, 1.5) << m;
      EXPECT_EQ(s.fault, FaultCode::kNone) << s.messages.back();
      EXPECT_TRUE(s.closed);
    } else {
      EXPECT_LT(after_mm, 70.0) << m;
    }
  }
}

TEST(Tracker, FaultsWhenTheSensorStopsAndBacksOff) {
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    TrackerParams p;
    p.mode = m;
    Rig rig("square-60", p);
    ASSERT_TRUE(rig.tracker.start(from_left()));
    const RunStats s =
        trace_then(rig, 30, [&](const TrackerOutput&) { rig.cell.freeze_sensor(true); });
    EXPECT_EQ(s.fault, FaultCode::kSensorStale) << test::mode_name(m);
    EXPECT_TRUE(any_message(s, "sensor stale: no new force sample for"));
    EXPECT_GT(s.gap_end_m, arm().spec().tip_radius_m + 2e-3);
    EXPECT_NEAR(s.tip_end_m.z, p.safe_height_m, 1e-3);
  }
}

TEST(Tracker, ASensorDeviceInFaultIsStaleInTheNextCycleAndBacksOff) {
  // The sensor's driver in fault (its link lost) is not walked on until sensor_stale_s runs out;
  // samples that merely stop coming (a device that says nothing is wrong) still wait for it.
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    TrackerParams p;
    p.mode = m;
    for (const bool device_fault : {true, false}) {
      Rig rig("square-60", p);
      ASSERT_TRUE(rig.tracker.start(from_left()));
      bool injected = false;
      int cycles = 0;  // tracker cycles from the cause to the first output with the fault
      bool faulted = false;
      const RunStats s =
          test::run_closed_loop(rig.tracker, rig.cell, 300.0, [&](const TrackerOutput& o) {
            if (injected && !faulted) {
              ++cycles;
              faulted = o.fault != FaultCode::kNone;
            }
            if (!injected && o.points >= 30) {
              injected = true;
              if (device_fault)
                rig.cell.sensor_device_fault(true);
              else
                rig.cell.freeze_sensor(true);
            }
          });
      const char* what = device_fault ? "device in fault" : "samples stopped";
      ASSERT_TRUE(faulted) << test::mode_name(m) << " " << what;
      EXPECT_EQ(s.fault, FaultCode::kSensorStale) << test::mode_name(m) << " " << what;
      if (device_fault) {
        EXPECT_EQ(cycles, 1) << test::mode_name(m);
        EXPECT_TRUE(any_message(s, "sensor stale: the force sensor's device is in fault"))
            << test::mode_name(m);
      } else {
        // The last fresh sample came up to one sample period (2 ms) before the cause.
        EXPECT_GT(cycles * 0.001, p.sensor_stale_s - 0.0025) << test::mode_name(m);
        EXPECT_TRUE(any_message(s, "sensor stale: no new force sample for"));
      }
      // Backed off clear of the part and rose, as for any stale sensor.
      EXPECT_GT(s.gap_end_m, arm().spec().tip_radius_m + 2e-3) << test::mode_name(m) << what;
      EXPECT_NEAR(s.tip_end_m.z, p.safe_height_m, 1e-3) << test::mode_name(m) << " " << what;
      EXPECT_FALSE(s.collided);
    }
  }
}

TEST(Tracker, FaultsOnAnOutOfRangeReading) {
  Rig rig;
  ASSERT_TRUE(rig.tracker.start(from_left()));
  const RunStats s = trace_then(rig, 30, [&](const TrackerOutput&) {
    rig.cell.add_spike(Vec2{300.0, 0.0}, 0.004);
  });
  EXPECT_EQ(s.fault, FaultCode::kSensorRange);
  EXPECT_TRUE(any_message(s, "beyond f_sensor_range_n 100 N"));
  EXPECT_GT(s.gap_end_m, arm().spec().tip_radius_m + 2e-3);

  Rig nan_rig;
  ASSERT_TRUE(nan_rig.tracker.start(from_left()));
  const RunStats n = trace_then(nan_rig, 30, [&](const TrackerOutput&) {
    nan_rig.cell.add_spike(Vec2{std::numeric_limits<double>::quiet_NaN(), 0.0}, 0.004);
  });
  EXPECT_EQ(n.fault, FaultCode::kSensorRange);
  EXPECT_TRUE(any_message(n, "is not finite"));
  EXPECT_GT(n.gap_end_m, arm().spec().tip_radius_m + 2e-3);
}

TEST(Tracker, FaultsWithLostContactWhenThePartIsRemoved) {
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    TrackerParams p;
    p.mode = m;
    Rig rig("square-60", p);
    ASSERT_TRUE(rig.tracker.start(from_left()));
    std::uint32_t max_bisections = 0;
    bool removed = false;
    const RunStats s =
        test::run_closed_loop(rig.tracker, rig.cell, 300.0, [&](const TrackerOutput& o) {
          if (!removed && o.points >= 50) {
            removed = true;
            rig.cell.remove_part();
          }
          max_bisections = std::max(max_bisections, o.bisections);
        });
    EXPECT_EQ(s.fault, FaultCode::kLostContact) << test::mode_name(m);
    EXPECT_EQ(max_bisections, static_cast<std::uint32_t>(p.max_bisections));
    EXPECT_TRUE(any_message(s, "after 6 bisections (max_bisections), backing off"));
    EXPECT_NEAR(s.tip_end_m.z, p.safe_height_m, 1e-3);
    EXPECT_FALSE(s.closed);
  }
}

TEST(Tracker, HoldsOnAWorkspaceFault) {
  Rig rig;
  TraceRequest r;
  r.start_m = {0.60, 0.0};  // out of reach
  ASSERT_TRUE(rig.tracker.start(r));
  const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 60.0);
  EXPECT_EQ(s.fault, FaultCode::kWorkspace);
  EXPECT_EQ(s.phase, Phase::kFault);
  EXPECT_TRUE(any_message(s, "unreachable or outside the joint limits; holding"));
}

TEST(Tracker, TimesOutAMoveThatDoesNotComplete) {
  // The arm stops following (a servo that no longer moves): the move never completes.
  TrackerParams p;
  p.mode = Mode::kStepwise;
  p.move_timeout_s = 0.5;
  AnalyticCellOptions slow;
  slow.velocity_scale = 1e-6;
  Rig stuck("square-60", p, slow);
  ASSERT_TRUE(stuck.tracker.start(from_left()));
  const RunStats t = test::run_closed_loop(stuck.tracker, stuck.cell, 60.0);
  EXPECT_EQ(t.fault, FaultCode::kTimeout);
  EXPECT_TRUE(any_message(t, "move not completed within move_timeout_s 0.50 s"));
}

TEST(Tracker, StopsAtTheDurationAndPointLimits) {
  {
    TrackerParams p;
    p.max_duration_s = 10.0;
    Rig rig("square-60", p);
    ASSERT_TRUE(rig.tracker.start(from_left()));
    const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 120.0);
    EXPECT_EQ(s.fault, FaultCode::kTimeout);
    EXPECT_TRUE(any_message(s, "> max_duration_s 10 s"));
  }
  {
    TrackerParams p;
    p.max_points = 20;
    Rig rig("square-60", p);
    ASSERT_TRUE(rig.tracker.start(from_left()));
    const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 120.0);
    EXPECT_EQ(s.fault, FaultCode::kLimit);
    EXPECT_EQ(s.points.size(), 20u);
    EXPECT_GT(s.gap_end_m, arm().spec().tip_radius_m + 2e-3);
  }
}

TEST(Tracker, EmergencyStopHoldsTheMeasuredPositionAtOnce) {
  Rig rig;
  ASSERT_TRUE(rig.tracker.start(from_left()));
  TrackerOutput out;
  JointVector q_at_stop;
  bool stopped = false;
  int held = 0;
  for (int i = 0; i < 200000; ++i) {
    const TrackerInput in = rig.cell.input();
    rig.tracker.step(in, out);
    if (stopped) {
      EXPECT_EQ(out.phase, Phase::kFault);
      EXPECT_EQ(out.fault, FaultCode::kEStop);
      for (std::size_t j = 0; j < q_at_stop.n; ++j) EXPECT_EQ(out.q_cmd_rad[j], q_at_stop[j]);
      if (++held > 3000) break;
    } else if (out.points == 30) {
      rig.tracker.estop();
      q_at_stop = in.q_rad;
      stopped = true;
    }
    rig.cell.step(0.001, out.q_cmd_rad, out.command_valid);
  }
  ASSERT_TRUE(stopped);
  EXPECT_TRUE(rig.tracker.reset_fault());
  EXPECT_EQ(rig.tracker.phase(), Phase::kIdle);
  EXPECT_FALSE(rig.tracker.reset_fault());
}

TEST(Tracker, HoldsWhenTheArmReportsAFault) {
  Rig rig;
  ASSERT_TRUE(rig.tracker.start(from_left()));
  const RunStats s = trace_then(rig, 10, [&](const TrackerOutput&) { rig.cell.set_arm_ok(false); });
  EXPECT_EQ(s.fault, FaultCode::kArm);
  EXPECT_EQ(s.phase, Phase::kFault);
  EXPECT_TRUE(any_message(s, "arm: the arm driver reports a fault"));
}

TEST(Tracker, AbortRetreatsToDoneWithoutClosing) {
  Rig rig;
  ASSERT_TRUE(rig.tracker.start(from_left()));
  const RunStats s = trace_then(rig, 40, [&](const TrackerOutput&) { rig.tracker.abort(); });
  EXPECT_EQ(s.phase, Phase::kDone);
  EXPECT_EQ(s.fault, FaultCode::kNone);
  EXPECT_FALSE(s.closed);
  EXPECT_TRUE(any_message(s, "abort: trace stopped by request"));
  EXPECT_GT(s.gap_end_m, arm().spec().tip_radius_m + 2e-3);
  EXPECT_NEAR(s.tip_end_m.z, TrackerParams{}.safe_height_m, 1e-3);
}

TEST(Tracker, ResetAfterAFaultAllowsANewTrace) {
  TrackerParams p;
  p.max_points = 10;
  Rig rig("square-60", p);
  ASSERT_TRUE(rig.tracker.start(from_left()));
  EXPECT_EQ(test::run_closed_loop(rig.tracker, rig.cell, 120.0).fault, FaultCode::kLimit);
  EXPECT_FALSE(rig.tracker.start(from_left()));
  ASSERT_TRUE(rig.tracker.reset_fault());
  ASSERT_TRUE(rig.tracker.start(from_left()));
  const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 120.0);
  EXPECT_EQ(s.fault, FaultCode::kLimit);
  EXPECT_EQ(s.points.size(), 10u);  // a fresh trace: counts from zero
}

TEST(Tracker, HomesThroughTheSafeHeight) {
  Rig rig;
  JointVector q;
  ASSERT_TRUE(arm().inverse(Vec3{0.05, 0.08, 0.02}, arm().spec().home_rad, q));
  rig.cell.reset(q);
  ASSERT_TRUE(rig.tracker.home());
  double z_max_before_home = 0.0;
  const RunStats s =
      test::run_closed_loop(rig.tracker, rig.cell, 60.0, [&](const TrackerOutput& o) {
        if (o.phase == Phase::kHoming)
          z_max_before_home = std::max(z_max_before_home, rig.cell.tip_m().z);
      });
  EXPECT_EQ(s.phase, Phase::kIdle);
  EXPECT_GE(z_max_before_home, TrackerParams{}.safe_height_m - 1e-3);
  for (std::size_t j = 0; j < q.n; ++j)
    EXPECT_NEAR(rig.cell.q_motor()[j], arm().spec().home_rad[j], 1e-3);
}

TEST(Tracker, ReplaysATracedContourAndStopsOnForce) {
  Rig rig;
  ASSERT_TRUE(rig.tracker.start(from_left()));
  const RunStats traced = test::run_closed_loop(rig.tracker, rig.cell, 120.0);
  ASSERT_TRUE(traced.closed);
  ReplayOptions ro;
  ro.max_speed_m_s = 0.1;
  const ReplayPlan plan = plan_replay(traced.points, arm(), ro, 0.001);
  ASSERT_TRUE(rig.tracker.start_replay(&plan));
  double progress = 0.0, f_max = 0.0;
  const RunStats s =
      test::run_closed_loop(rig.tracker, rig.cell, 120.0, [&](const TrackerOutput& o) {
        progress = std::max(progress, o.replay_progress);
        if (o.phase == Phase::kReplay) f_max = std::max(f_max, rig.cell.force_on_probe_n().norm());
      });
  EXPECT_EQ(s.phase, Phase::kDone);
  EXPECT_EQ(s.fault, FaultCode::kNone);
  EXPECT_TRUE(any_message(s, "replay done"));
  EXPECT_DOUBLE_EQ(progress, 1.0);
  EXPECT_LT(f_max, plan.f_abort_n);
  EXPECT_FALSE(s.collided);

  // A force above the plan's limit half way round stops the replay and backs off.
  ASSERT_TRUE(rig.tracker.start_replay(&plan));
  bool spiked = false;
  const RunStats f =
      test::run_closed_loop(rig.tracker, rig.cell, 120.0, [&](const TrackerOutput& o) {
        if (!spiked && o.replay_progress > 0.5) {
          spiked = true;
          rig.cell.add_spike(Vec2{0.0, plan.f_abort_n + 2.0}, 0.01);
        }
      });
  EXPECT_EQ(f.fault, FaultCode::kReplayForce);
  EXPECT_EQ(f.phase, Phase::kFault);
  EXPECT_TRUE(any_message(f, "replay force: |F| = "));
  EXPECT_NEAR(f.tip_end_m.z, TrackerParams{}.safe_height_m, 1e-3);
}

TEST(Tracker, StepNeverAllocates) {
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    TrackerParams p;
    p.mode = m;
    Rig rig("l-bracket", p);
    ASSERT_TRUE(rig.tracker.start(from_left()));
    TrackerOutput out;
    long allocs = 0;
    std::uint32_t points = 0;
    for (int i = 0; i < 400000; ++i) {
      allocs += counted_step(rig, out);
      points = out.points;
      rig.cell.step(0.001, out.q_cmd_rad, out.command_valid);
      if (out.phase == Phase::kDone || out.phase == Phase::kFault) break;
    }
    EXPECT_EQ(out.phase, Phase::kDone);
    EXPECT_GT(points, 100u);
    EXPECT_EQ(allocs, 0) << test::mode_name(m);
  }
}

}  // namespace
}  // namespace contourd::tracker
