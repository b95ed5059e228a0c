// The cell's own faults against the analytic cell: a stalled motor (following error -> jam
// naming the joint), a part that slides when pushed or is knocked mid-trace (part moved), and a
// force bias that drifts during a trace (reported at lift-off), readings that freeze in contact
// (sensor stale). Also that none of them allocates and that none fires on the sample parts traced
// as they are, the frozen-readings test not even without sensor noise.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "analytic_cell.hpp"
#include "contourd/tracker/tracker.hpp"
#include "contourd/tracker/wording.hpp"
#include "limit_malloc.hpp"
#include "rig.hpp"

namespace contourd::tracker {
namespace {

using test::AnalyticCellOptions;
using test::RunStats;
using test_rig::arm;
using test_rig::counted_step;
using test_rig::find_message;
using test_rig::from_left;
using test_rig::params_in;
using test_rig::Rig;

/// The largest following error and normal advance a run showed, and where the fault came.
struct Watch {
  double max_following_rad = 0.0;
  double max_advance_m = 0.0;
  double trace_path_m = 0.0;  ///< path recorded when the first kTrace tick was seen
};

TEST(CellFaults, NoneFiresOnTheSamplePartsInEitherMode) {
  // The margins the defaults keep on parts traced as they are (the figures are printed).
  for (const char* shape : {"square-60", "l-bracket", "disc-40"}) {
    for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
      const TrackerParams p = params_in(m);
      AnalyticCellOptions o;
      o.mu = 0.3;
      Rig rig(shape, p, o);
      ASSERT_TRUE(rig.tracker.start(from_left()));
      Watch w;
      const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 400.0, [&](const auto& out) {
        if (out.phase == Phase::kApproach || out.phase == Phase::kAcquire ||
            out.phase == Phase::kTrace) {
          w.max_following_rad = std::max(w.max_following_rad, out.following_error_rad);
        }
        w.max_advance_m = std::max(w.max_advance_m, out.normal_advance_m);
      });
      std::printf(
          "%-10s %-10s following error max %.2f mrad (bound %.1f)  advance max %.3f mm "
          "(bound %.1f)\n",
          shape, test::mode_name(m), w.max_following_rad * 1e3, p.following_error_max_rad * 1e3,
          w.max_advance_m * 1e3, p.part_moved_advance_m * 1e3);
      EXPECT_TRUE(s.closed) << shape << " " << test::mode_name(m);
      EXPECT_EQ(s.fault, FaultCode::kNone) << shape << " " << test::mode_name(m);
      EXPECT_EQ(s.phase, Phase::kDone);
      EXPECT_LT(w.max_following_rad, 0.5 * p.following_error_max_rad);
      EXPECT_LT(w.max_advance_m, 0.7 * p.part_moved_advance_m);
    }
  }
}

TEST(CellFaults, AStalledMotorIsAJamNamingTheJointAndTheArmBacksOff) {
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    const TrackerParams p = params_in(m);
    Rig rig("square-60", p);
    ASSERT_TRUE(rig.tracker.start(from_left()));
    bool stalled = false;
    double path_at_stall_m = 0.0, path_at_fault_m = -1.0;
    Vec2 tip_at_fault{};
    const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 400.0, [&](const auto& out) {
      // Joint 2 stops 20 mm into the trace; it stays stalled through the back-off only until the
      // fault is raised (the load comes off a motor pushed against a wall once the arm backs off).
      if (!stalled && out.phase == Phase::kTrace && out.path_length_m > 0.020) {
        stalled = true;
        path_at_stall_m = out.path_length_m;
        rig.cell.stall_joint(1, true);
      }
      if (stalled && out.fault != FaultCode::kNone && path_at_fault_m < 0.0) {
        path_at_fault_m = out.path_length_m;
        tip_at_fault = rig.cell.tip_m().xy();
        rig.cell.stall_joint(1, false);
      }
    });
    ASSERT_TRUE(stalled);
    EXPECT_EQ(s.fault, FaultCode::kJam) << test::mode_name(m);
    EXPECT_EQ(s.phase, Phase::kFault);
    const std::string msg = find_message(s, "jam: joint 2 of 5 following error");
    EXPECT_FALSE(msg.empty()) << test::mode_name(m);
    // Continuous: a streamed set-point outruns the motor; stepwise: a small held move is never
    // reached.
    EXPECT_NE(msg.find(m == Mode::kContinuous ? "> 1.146 deg (following_error_max_rad)"
                                              : "> 0.003 deg (move_tolerance_rad) for "
                                                "move_timeout_s 2.00 s"),
              std::string::npos)
        << msg;
    // It backed off: the tip ends farther from the part than where the fault was raised, and
    // above it.
    EXPECT_GT(rig.cell.signed_distance_m(rig.cell.tip_m().xy()),
              rig.cell.signed_distance_m(tip_at_fault) + 0.002);
    EXPECT_GT(rig.cell.tip_m().z, p.safe_height_m - 0.001);
    std::printf("%-10s stall -> jam after %.2f mm of recorded path: %s\n", test::mode_name(m),
                (path_at_fault_m - path_at_stall_m) * 1e3, msg.c_str());
  }
}

TEST(CellFaults, FrozenReadingsInContactAreASensorFaultAndTheArmBacksOff) {
  // The samples keep coming, their value repeats (the converter hangs, the link repeats its last
  // frame): while the trace walks on, the reading must change, and its not changing is the fault.
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    const TrackerParams p = params_in(m);
    AnalyticCellOptions o;
    o.mu = 0.3;
    Rig rig("square-60", p, o);
    ASSERT_TRUE(rig.tracker.start(from_left()));
    bool frozen = false;
    double t_freeze_s = 0.0, t_fault_s = -1.0;
    const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 400.0, [&](const auto& out) {
      if (!frozen && out.phase == Phase::kTrace && out.path_length_m > 0.020) {
        frozen = true;
        t_freeze_s = rig.cell.time_s();
        rig.cell.repeat_sensor(true);
      }
      if (frozen && out.fault != FaultCode::kNone && t_fault_s < 0.0) {
        t_fault_s = rig.cell.time_s();
      }
    });
    ASSERT_TRUE(frozen);
    EXPECT_EQ(s.fault, FaultCode::kSensorStale) << test::mode_name(m);
    EXPECT_EQ(s.phase, Phase::kFault);
    const std::string msg = find_message(s, "sensor stale: the readings have not changed");
    EXPECT_FALSE(msg.empty()) << test::mode_name(m);
    // Soon after the freeze: the unchanged time, or the time to travel the distance, whichever
    // comes later (the stepwise walk stands still while it settles and reads).
    const double detect_s = t_fault_s - t_freeze_s;
    EXPECT_GT(detect_s, p.sensor_frozen_s);
    EXPECT_LT(detect_s, p.sensor_frozen_s + (m == Mode::kContinuous ? 0.05 : 0.5))
        << test::mode_name(m);
    // Backed off along the last trusted normal, clear of the part, and rose; it never pressed
    // into the part.
    EXPECT_GT(s.gap_end_m, arm().spec().tip_radius_m + 2e-3) << test::mode_name(m);
    EXPECT_GT(rig.cell.tip_m().z, p.safe_height_m - 0.001);
    EXPECT_FALSE(s.collided);
    std::printf("%-10s frozen -> fault after %.3f s: %s\n", test::mode_name(m), detect_s,
                msg.c_str());
  }
}

TEST(CellFaults, FrozenReadingsAreNotSeenOnANoiseFreeSensor) {
  // A healthy sensor without noise: out of contact and standing still its reading repeats, and
  // none of that is frozen. The longest unchanged run with the tip travelling past
  // sensor_frozen_travel_m is printed; it must stay well below sensor_frozen_s.
  for (const char* shape : {"square-60", "l-bracket", "disc-40"}) {
    for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
      for (const double mu : {0.0, 0.3}) {
        const TrackerParams p = params_in(m);
        AnalyticCellOptions o;
        o.mu = mu;
        o.noise_sigma_n = 0.0;
        Rig rig(shape, p, o);
        ASSERT_TRUE(rig.tracker.start(from_left()));
        double longest_s = 0.0, longest_moving_s = 0.0;
        const RunStats s =
            test::run_closed_loop(rig.tracker, rig.cell, 400.0, [&](const TrackerOutput& out) {
              longest_s = std::max(longest_s, out.force_unchanged_s);
              if (out.force_unchanged_travel_m > p.sensor_frozen_travel_m)
                longest_moving_s = std::max(longest_moving_s, out.force_unchanged_s);
            });
        std::printf(
            "%-10s %-10s mu %.1f noise-free: longest unchanged reading in contact %.3f s, with "
            "the tip travelling > %.1f mm %.3f s (bound %.2f s)\n",
            shape, test::mode_name(m), mu, longest_s, p.sensor_frozen_travel_m * 1e3,
            longest_moving_s, p.sensor_frozen_s);
        EXPECT_TRUE(s.closed) << shape << " " << test::mode_name(m) << " mu " << mu;
        EXPECT_EQ(s.fault, FaultCode::kNone) << shape << " " << test::mode_name(m) << " mu " << mu;
        EXPECT_LT(longest_moving_s, 0.5 * p.sensor_frozen_s) << shape << " " << test::mode_name(m);
      }
    }
  }
}

TEST(CellFaults, AMotorThatStaysStalledKeepsTheJamIsHeldAndTheOthersBackOffAndRise) {
  // The base motor stalls mid-trace and stays so: the retreat cannot move it. The jam stays the
  // fault; that drive is held where it stopped, the others back off and rise clear of the part,
  // without allocating.
  for (const std::size_t joint : {std::size_t{0}, std::size_t{1}}) {
    for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
      const TrackerParams p = params_in(m);
      Rig rig("square-60", p);
      ASSERT_TRUE(rig.tracker.start(from_left()));
      TrackerOutput out;
      long allocs = 0;
      bool stalled = false;
      double gap_at_fault_m = -1.0;
      JointVector q_stall{};
      std::vector<std::string> messages;
      for (int i = 0; i < 400000; ++i) {
        allocs += counted_step(rig, out);
        if (out.transition) messages.push_back(word_transition(out.event));
        if (!stalled && out.phase == Phase::kTrace && out.path_length_m > 0.02) {
          stalled = true;
          rig.cell.stall_joint(joint, true);
          q_stall = rig.cell.q_motor();
        }
        if (out.fault != FaultCode::kNone && gap_at_fault_m < 0.0)
          gap_at_fault_m = rig.cell.signed_distance_m(rig.cell.tip_m().xy());
        rig.cell.step(0.001, out.q_cmd_rad, out.command_valid);
        if (out.phase == Phase::kDone || out.phase == Phase::kFault) break;
      }
      const std::string what = std::string(test::mode_name(m)) + " joint " + std::to_string(joint);
      ASSERT_TRUE(stalled) << what;
      EXPECT_EQ(out.phase, Phase::kFault) << what;
      EXPECT_EQ(out.fault, FaultCode::kJam) << what;
      EXPECT_EQ(allocs, 0) << what;
      std::string end;
      for (const auto& msg : messages)
        if (msg.find("held where it stalled") != std::string::npos) end = msg;
      EXPECT_FALSE(end.empty()) << what;
      // The held drive did not move; the tip did not press further in, and rose clear.
      EXPECT_NEAR(rig.cell.q_motor()[joint], q_stall[joint], 1e-9) << what;
      EXPECT_GE(rig.cell.signed_distance_m(rig.cell.tip_m().xy()), gap_at_fault_m - 1e-4) << what;
      EXPECT_FALSE(rig.cell.in_contact()) << what;
      if (joint == 0) {
        EXPECT_GT(rig.cell.tip_m().z, p.safe_height_m - 0.001) << what;
      }
      std::printf("%s: %s (tip z %.1f mm)\n", what.c_str(), end.c_str(), rig.cell.tip_m().z * 1e3);
    }
  }
}

TEST(CellFaults, APartThatSlidesWhenPushedIsPartMovedWhereItWasNoticed) {
  // An unclamped part held by friction alone (0.24 kg at mu 0.4 gives way at about 1 N, below
  // the band): every push moves it, the force never settles in the band.
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    const TrackerParams p = params_in(m);
    Rig rig("square-60", p);
    rig.cell.set_sliding(0.94);
    ASSERT_TRUE(rig.tracker.start(from_left()));
    Vec2 shift_at_fault{};
    bool faulted = false;
    const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 400.0, [&](const auto& out) {
      if (!faulted && out.fault != FaultCode::kNone) {
        faulted = true;
        shift_at_fault = rig.cell.part_shift_m();
      }
    });
    EXPECT_EQ(s.fault, FaultCode::kPartMoved) << test::mode_name(m);
    const std::string msg = find_message(s, "part moved: the probe advanced");
    ASSERT_FALSE(msg.empty()) << test::mode_name(m) << " " << s.messages.back();
    // Noticed within a few millimetres of the part's travel.
    EXPECT_GT(shift_at_fault.norm(), p.part_moved_advance_m * 0.9);
    EXPECT_LT(shift_at_fault.norm(), 3.0 * p.part_moved_advance_m);
    std::printf("%-10s sliding part: moved %.2f mm before the fault: %s\n", test::mode_name(m),
                shift_at_fault.norm() * 1e3, msg.c_str());
  }
}

TEST(CellFaults, APartKnockedMidTraceIsPartMovedWhenTheTraceMissesItsStart) {
  // The part is knocked 5 mm along +x while the probe walks its top face (a move along the face:
  // the force hardly changes), so the trace goes round a displaced outline and passes its start
  // 5 mm off: outside the 3 mm stop circle.
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    const TrackerParams p = params_in(m);
    Rig rig("square-60", p);
    ASSERT_TRUE(rig.tracker.start(from_left()));
    bool knocked = false;
    const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 400.0, [&](const auto& out) {
      if (!knocked && out.phase == Phase::kTrace && out.tip_m.y > 0.029 && out.tip_m.x > -0.010) {
        knocked = true;
        rig.cell.shift_part({0.005, 0.0});
      }
    });
    ASSERT_TRUE(knocked);
    EXPECT_EQ(s.fault, FaultCode::kPartMoved) << test::mode_name(m);
    EXPECT_FALSE(s.closed);
    const std::string msg = find_message(s, "part moved: the trace came back past its start");
    ASSERT_FALSE(msg.empty()) << test::mode_name(m);
    std::printf("%-10s knocked part: %s\n", test::mode_name(m), msg.c_str());
  }
}

TEST(CellFaults, BiasDriftPastTheContactMarginIsReportedAtLiftOffAndTheFreshBiasKept) {
  for (const bool drifting : {false, true}) {
    TrackerParams p;
    Rig rig("square-60", p);
    const Vec2 b0 = rig.cell.bias_n();
    ASSERT_TRUE(rig.tracker.start(from_left()));
    TrackerOutput last;
    const RunStats s = test::run_closed_loop(rig.tracker, rig.cell, 400.0, [&](const auto& out) {
      // A sensor drifting 0.1 N/s along x while it traces (a sensor warming up): over a trace
      // of several seconds, past the 0.25 N margin.
      if (drifting && out.phase == Phase::kTrace) {
        rig.cell.set_bias(rig.cell.bias_n() + Vec2{0.1 * 0.001, 0.0});
      }
      last = out;
    });
    EXPECT_TRUE(s.closed);
    EXPECT_EQ(s.fault, FaultCode::kNone);
    const std::string msg = find_message(s, "bias drift:");
    if (!drifting) {
      EXPECT_TRUE(msg.empty()) << msg;
      continue;
    }
    ASSERT_FALSE(msg.empty());
    const double drift_n = (rig.cell.bias_n() - b0).norm();
    std::printf("drift %.3f N over the trace: %s\n", drift_n, msg.c_str());
    EXPECT_GT(drift_n, 0.25);
    EXPECT_NE(msg.find("> contact margin 0.2"), std::string::npos) << msg;  // 0.5 - 5 x 0.05 N
    // The fresh bias is the drifted one (not corrected beyond that).
    EXPECT_NEAR(last.bias_n.x, rig.cell.bias_n().x, 0.03);
    EXPECT_NEAR(last.bias_n.y, rig.cell.bias_n().y, 0.03);
    EXPECT_EQ(s.messages.back().rfind("done: done:", 0), 0u) << s.messages.back();
  }
}

TEST(CellFaults, TheFaultPathsNeverAllocate) {
  for (int which = 0; which < 3; ++which) {
    TrackerParams p;
    Rig rig("square-60", p);
    if (which == 1) rig.cell.set_sliding(0.94);
    ASSERT_TRUE(rig.tracker.start(from_left()));
    TrackerOutput out;
    long allocs = 0;
    for (int i = 0; i < 400000; ++i) {
      allocs += counted_step(rig, out);
      if (which == 0 && out.phase == Phase::kTrace && out.path_length_m > 0.02) {
        rig.cell.stall_joint(0, true);
      }
      if (which == 2 && out.phase == Phase::kTrace) {
        rig.cell.set_bias(rig.cell.bias_n() + Vec2{0.0, 0.05 * 0.001});
      }
      rig.cell.step(0.001, out.q_cmd_rad, out.command_valid);
      if (out.fault != FaultCode::kNone) rig.cell.stall_joint(0, false);
      if (out.phase == Phase::kDone || out.phase == Phase::kFault) break;
    }
    const FaultCode expected[] = {FaultCode::kJam, FaultCode::kPartMoved, FaultCode::kNone};
    EXPECT_EQ(out.fault, expected[which]) << which;
    EXPECT_EQ(allocs, 0) << which;
  }
}

}  // namespace
}  // namespace contourd::tracker
