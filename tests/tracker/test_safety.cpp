// The cell's safety envelope in the tracker (safety.hpp): a force above the safety force in any
// phase stops the arm and backs it off along the force, whatever the procedure; the command
// limiter bounds each joint's step per cycle, and today's procedures stay below its bounds.
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <string>
#include <vector>

#include "analytic_cell.hpp"
#include "contourd/tracker/replay.hpp"
#include "contourd/tracker/safety.hpp"
#include "contourd/tracker/tracker.hpp"
#include "contourd/tracker/wording.hpp"
#include "rig.hpp"

namespace contourd::tracker {
namespace {

using test_rig::arm;
using test_rig::from_left;
using test_rig::Rig;

constexpr double kDt = 0.001;
constexpr double kSpikeN = 40.0;  // above the default safety force (25 N)

/// What a run with one force spike showed.
struct SpikeRun {
  bool spiked = false;
  Phase phase_at_spike = Phase::kIdle;
  Vec3 tip_at_spike_m;
  Vec2 away;  ///< unit direction of the spike's force on the probe
  Phase phase = Phase::kIdle;
  FaultCode fault = FaultCode::kNone;
  Vec3 tip_end_m;
  std::vector<std::string> messages;
  bool limited = false;               ///< the limiter clamped a command at some tick
  bool limited_before_spike = false;  ///< ... at some tick before the spike
};

/// Steps the tracker against the cell; once `when(out)` holds, adds a spike of kSpikeN whose
/// force on the probe points along `away_of(tip)` (unit), and runs on until the tracker rests.
SpikeRun run_with_spike(Rig& rig, const std::function<bool(const TrackerOutput&)>& when,
                        const std::function<Vec2(Vec3)>& away_of, double spike_n = kSpikeN,
                        double t_max_s = 200.0) {
  SpikeRun r;
  TrackerOutput out;
  const double t0 = rig.cell.time_s();
  int settled = 0;
  while (rig.cell.time_s() - t0 < t_max_s) {
    rig.tracker.step(rig.cell.input(), out);
    if (out.transition)
      r.messages.push_back(std::string(to_string(out.phase)) + ": " + word_transition(out.event));
    r.limited = r.limited || out.command_limited;
    r.limited_before_spike = r.limited_before_spike || (out.command_limited && !r.spiked);
    rig.cell.step(kDt, out.q_cmd_rad, out.command_valid);
    if (!r.spiked && when(out)) {
      r.spiked = true;
      r.phase_at_spike = out.phase;
      r.tip_at_spike_m = rig.cell.tip_m();
      r.away = away_of(r.tip_at_spike_m).normalized();
      // The table measures the force on the part: minus the force on the probe.
      rig.cell.add_spike(r.away * -spike_n, 0.020);
    }
    const bool resting = out.phase == Phase::kFault || out.phase == Phase::kDone;
    if (r.spiked && resting && ++settled > 50) break;
  }
  r.phase = out.phase;
  r.fault = out.fault;
  r.tip_end_m = rig.cell.tip_m();
  return r;
}

bool has_message(const SpikeRun& r, const std::string& needle) {
  for (const auto& m : r.messages)
    if (m.find(needle) != std::string::npos) return true;
  return false;
}

/// The arm ended still in kFault (kSafetyForce), having moved along the force on the probe by
/// at least the retreat's back-off and hardly across it, and risen to the safe height.
void expect_backed_off(const SpikeRun& r, Phase expected_phase) {
  ASSERT_TRUE(r.spiked);
  EXPECT_EQ(r.phase_at_spike, expected_phase);
  EXPECT_EQ(r.phase, Phase::kFault);
  EXPECT_EQ(r.fault, FaultCode::kSafetyForce);
  EXPECT_TRUE(has_message(r, "safety force: |F| = "))
      << (r.messages.empty() ? "" : r.messages.back());
  EXPECT_TRUE(has_message(r, std::string("during ") + to_string(expected_phase)));
  const Vec2 moved = r.tip_end_m.xy() - r.tip_at_spike_m.xy();
  const double along_m = moved.dot(r.away);
  const double across_m = std::fabs(moved.cross(r.away));
  EXPECT_GT(along_m, TrackerParams{}.retreat_backoff_m - 0.2e-3) << to_string(expected_phase);
  EXPECT_LT(across_m, 1.0e-3) << to_string(expected_phase);
  EXPECT_GT(r.tip_end_m.z, TrackerParams{}.safe_height_m - 1e-3);
}

/// Away from the table centre (the sample parts sit there), in the table plane.
Vec2 outward(Vec3 tip) { return tip.xy().normalized(); }

TEST(SafetyForce, InIdleStopsBacksOffAlongTheForceAndFaults) {
  Rig rig;
  int ticks = 0;
  const SpikeRun r = run_with_spike(
      rig, [&](const TrackerOutput&) { return ++ticks == 100; },
      [](Vec3) {
        return Vec2{0.0, -1.0};
      });
  expect_backed_off(r, Phase::kIdle);
}

TEST(SafetyForce, AFiniteReadingBeyondTheSensorRangeCountsInIdle) {
  // Idle has no sensing guard: nothing else would act on a 300 N reading.
  Rig rig;
  int ticks = 0;
  const SpikeRun r = run_with_spike(
      rig, [&](const TrackerOutput&) { return ++ticks == 100; },
      [](Vec3) {
        return Vec2{1.0, 0.0};
      },
      3.0 * TrackerParams{}.f_sensor_range_n);
  expect_backed_off(r, Phase::kIdle);
}

TEST(SafetyForce, InRetreatBacksOffAlongTheForceAndFaults) {
  Rig rig;
  ASSERT_TRUE(rig.tracker.start(from_left()));
  bool aborted = false;
  const SpikeRun r = run_with_spike(
      rig,
      [&](const TrackerOutput& o) {
        if (!aborted && o.phase == Phase::kTrace && o.path_length_m > 0.010) {
          aborted = true;
          rig.tracker.abort();
        }
        // Rising, clear of the part: the spike is all the force there is.
        return o.phase == Phase::kRetreat && !rig.cell.in_contact() &&
               rig.cell.tip_m().z > TrackerParams{}.tracing_height_m + 0.010;
      },
      outward);
  expect_backed_off(r, Phase::kRetreat);
}

TEST(SafetyForce, InHomingBacksOffAlongTheForceAndFaults) {
  Rig rig;
  JointVector q;
  ASSERT_TRUE(arm().inverse(Vec3{0.05, 0.08, 0.02}, arm().spec().home_rad, q));
  rig.cell.reset(q);
  ASSERT_TRUE(rig.tracker.home());
  int ticks = 0;
  const SpikeRun r = run_with_spike(
      rig, [&](const TrackerOutput& o) { return o.phase == Phase::kHoming && ++ticks == 400; },
      [](Vec3) {
        return Vec2{-0.6, 0.8};
      });
  expect_backed_off(r, Phase::kHoming);
}

TEST(SafetyForce, InReplayBacksOffAlongTheForceAndFaults) {
  Rig rig;
  ASSERT_TRUE(rig.tracker.start(from_left()));
  const test::RunStats traced = test::run_closed_loop(rig.tracker, rig.cell, 120.0);
  ASSERT_TRUE(traced.closed);
  const ReplayPlan plan = plan_replay(traced.points, arm(), ReplayOptions{}, kDt);
  ASSERT_TRUE(rig.tracker.start_replay(&plan));
  // Above the replay's own force limit too: the cell's safety force takes the fault.
  const SpikeRun r = run_with_spike(
      rig, [&](const TrackerOutput& o) { return o.replay_progress > 0.3; }, outward);
  expect_backed_off(r, Phase::kReplay);
  // The replay's own commands pass. The back-off from a fast replay may be held to the
  // limiter's step (observed: one clamp, in the retreat two cycles after the spike).
  EXPECT_FALSE(r.limited_before_spike) << "the limiter clamped a replay at its full speed";
}

TEST(SafetyForce, BelowItNothingHappensInIdle) {
  // A push below the safety force in idle is not a fault (the jam force is a trace's, not idle's).
  Rig rig;
  TrackerOutput out;
  for (int i = 0; i < 200; ++i) {
    if (i == 50) rig.cell.add_spike(Vec2{0.0, 20.0}, 0.020);
    rig.tracker.step(rig.cell.input(), out);
    rig.cell.step(kDt, out.q_cmd_rad, out.command_valid);
  }
  EXPECT_EQ(out.phase, Phase::kIdle);
  EXPECT_EQ(out.fault, FaultCode::kNone);
}

TEST(SafetyForce, AnEStopHoldsEvenAboveIt) {
  Rig rig;
  TrackerOutput out;
  rig.tracker.step(rig.cell.input(), out);
  rig.tracker.estop();
  for (int i = 0; i < 200; ++i) {
    if (i == 50) rig.cell.add_spike(Vec2{0.0, kSpikeN}, 0.020);
    rig.tracker.step(rig.cell.input(), out);
    rig.cell.step(kDt, out.q_cmd_rad, out.command_valid);
  }
  EXPECT_EQ(out.phase, Phase::kFault);
  EXPECT_EQ(out.fault, FaultCode::kEStop);
}

TEST(SafetyLimits, RefusesUnusableLimits) {
  EXPECT_STREQ(to_string(FaultCode::kSafetyForce), "safety_force");
  EXPECT_EQ(static_cast<int>(FaultCode::kSafetyForce), 16);
  EXPECT_EQ(safety_limits_issue(SafetyLimits{}), nullptr);
  SafetyLimits s;
  s.f_safety_n = 0.0;
  EXPECT_NE(std::string(safety_limits_issue(s)).find("f_safety_n"), std::string::npos);
  s = {};
  s.joint_speed_max_rad_s = std::nan("");
  EXPECT_NE(std::string(safety_limits_issue(s)).find("joint_speed_max_rad_s"), std::string::npos);
  s = {};
  s.joint_step_max_rad = -1.0;
  EXPECT_NE(std::string(safety_limits_issue(s)).find("joint_step_max_rad"), std::string::npos);
  EXPECT_THROW(Tracker(arm(), TrackerParams{}, s), std::invalid_argument);
  Tracker t(arm(), TrackerParams{});
  EXPECT_FALSE(t.set_safety(s));
  EXPECT_DOUBLE_EQ(t.safety().joint_step_max_rad, SafetyLimits{}.joint_step_max_rad);
}

TEST(CommandLimiter, ClampsAStepJumpToThePerCycleBoundPerJoint) {
  SafetyLimits s;
  s.joint_speed_max_rad_s = 3.0;
  s.joint_step_max_rad = 0.010;
  JointVector q0;
  q0.n = 3;
  q0[0] = 0.1;
  q0[1] = -0.2;
  q0[2] = 0.3;
  JointVector cmd = q0;
  cmd[0] += 0.5;    // a jump up
  cmd[1] -= 0.5;    // a jump down
  cmd[2] += 0.001;  // within the bound
  CommandLimiter lim;
  JointVector out;
  EXPECT_TRUE(lim.limit(cmd, q0, 0.001, s, out));
  EXPECT_DOUBLE_EQ(out[0], q0[0] + 0.003);  // 3 rad/s for 1 ms
  EXPECT_DOUBLE_EQ(out[1], q0[1] - 0.003);
  EXPECT_DOUBLE_EQ(out[2], q0[2] + 0.001);
  // The next cycle goes on from the command sent, not from the one asked for.
  EXPECT_TRUE(lim.limit(cmd, q0, 0.001, s, out));
  EXPECT_NEAR(out[0], q0[0] + 0.006, 1e-15);
  EXPECT_NEAR(out[1], q0[1] - 0.006, 1e-15);
  // A long cycle: the step bound, not speed times time.
  EXPECT_TRUE(lim.limit(cmd, q0, 0.100, s, out));
  EXPECT_NEAR(out[0], q0[0] + 0.016, 1e-15);
  // Back to where the arm is measured: always let through, however far.
  JointVector meas = q0;
  meas[0] = q0[0] - 0.2;
  JointVector hold = meas;
  EXPECT_FALSE(lim.limit(hold, meas, 0.001, s, out));
  EXPECT_DOUBLE_EQ(out[0], meas[0]);
  // Not finite: the previous command is held.
  JointVector bad = hold;
  bad[1] = std::nan("");
  (void)lim.limit(bad, meas, 0.001, s, out);
  EXPECT_DOUBLE_EQ(out[1], hold[1]);
}

TEST(CommandLimiter, BoundsEveryTrackerCommandAndTodaysProceduresStayBelowIt) {
  // Homing with a joint speed bound below what it commands: every output step within the bound.
  JointVector q;
  ASSERT_TRUE(arm().inverse(Vec3{0.05, 0.08, 0.02}, arm().spec().home_rad, q));
  SafetyLimits slow;
  slow.joint_speed_max_rad_s = 0.2;
  {
    Rig rig;
    ASSERT_TRUE(rig.tracker.set_safety(slow));
    rig.cell.reset(q);
    ASSERT_TRUE(rig.tracker.home());
    TrackerOutput out;
    JointVector prev = rig.cell.input().q_rad;
    bool limited = false;
    double worst_rad = 0.0;
    for (int i = 0; i < 3000; ++i) {
      rig.tracker.step(rig.cell.input(), out);
      if (out.command_valid) {
        for (std::size_t j = 0; j < out.q_cmd_rad.n; ++j)
          worst_rad = std::max(worst_rad, std::fabs(out.q_cmd_rad[j] - prev[j]));
        prev = out.q_cmd_rad;
      }
      limited = limited || out.command_limited;
      rig.cell.step(kDt, out.q_cmd_rad, out.command_valid);
    }
    EXPECT_TRUE(limited);
    EXPECT_LE(worst_rad, slow.joint_speed_max_rad_s * kDt + 1e-12);
    EXPECT_GT(worst_rad, 0.5 * slow.joint_speed_max_rad_s * kDt);
  }
  // The default bounds: homing and a whole continuous trace are never clamped.
  {
    Rig rig;
    rig.cell.reset(q);
    ASSERT_TRUE(rig.tracker.home());
    bool limited = false;
    const test::RunStats h = test::run_closed_loop(
        rig.tracker, rig.cell, 60.0, [&](const TrackerOutput& o) { limited |= o.command_limited; });
    EXPECT_EQ(h.phase, Phase::kIdle);
    EXPECT_FALSE(limited);
    ASSERT_TRUE(rig.tracker.start(from_left()));
    const test::RunStats s =
        test::run_closed_loop(rig.tracker, rig.cell, 120.0,
                              [&](const TrackerOutput& o) { limited |= o.command_limited; });
    EXPECT_TRUE(s.closed);
    EXPECT_FALSE(limited);
  }
}

}  // namespace
}  // namespace contourd::tracker
