// A tick that comes late (the controller was not scheduled, the machine froze): the continuous
// trace integrates at most motion_dt_max_s of motion, so the set-point does not jump ahead of its
// force feedback, and the trace goes on and closes. The analytic cell is frozen with the
// controller (as when the whole machine stalls): only the tracker's clock jumps.
#include <gtest/gtest.h>

#include <cstdio>

#include "analytic_cell.hpp"
#include "contourd/tracker/tracker.hpp"
#include "contourd/tracker/wording.hpp"
#include "rig.hpp"

namespace contourd::tracker {
namespace {

using test_rig::arm;
using test_rig::from_left;
using test_rig::params_in;
using test_rig::Rig;

struct LateTick {
  double jump_m = 0.0;  ///< how far the commanded tip moved on the late tick
  bool closed = false;
  FaultCode fault = FaultCode::kNone;
};

/// Traces square-60 continuous; after 10 points one tick comes `late_s` late (the cell frozen
/// meanwhile), and the clock keeps that offset to the end.
LateTick trace_with_a_late_tick(double late_s, const TrackerParams& p) {
  Rig rig("square-60", p);
  EXPECT_TRUE(rig.tracker.start(from_left()));
  TrackerOutput out;
  LateTick r;
  int points = 0;
  double offset_s = 0.0;
  bool stalled = false;
  for (int tick = 0; tick < 120000; ++tick) {
    TrackerInput in = rig.cell.input();
    const Vec3 tip_before_m = arm().tip_position(out.q_cmd_rad);
    if (!stalled && out.phase == Phase::kTrace && points >= 10) {
      stalled = true;
      offset_s = late_s;
      in.t_s += offset_s;
      rig.tracker.step(in, out);
      r.jump_m = (arm().tip_position(out.q_cmd_rad) - tip_before_m).norm();
    } else {
      in.t_s += offset_s;
      rig.tracker.step(in, out);
    }
    if (out.transition && out.fault != FaultCode::kNone)
      std::printf("  %s: %s\n", to_string(out.phase), word_transition(out.event).c_str());
    if (out.point_recorded) ++points;
    if (out.phase == Phase::kDone || out.phase == Phase::kFault) break;
    rig.cell.step(0.001, out.q_cmd_rad, out.command_valid);
  }
  EXPECT_TRUE(stalled);
  r.closed = out.closed;
  r.fault = out.fault;
  return r;
}

TEST(LateTick, AStallPausesTheContinuousTraceInsteadOfJumpingAhead) {
  const TrackerParams p = params_in(Mode::kContinuous);
  const LateTick capped = trace_with_a_late_tick(0.040, p);
  TrackerParams uncapped_p = p;
  uncapped_p.motion_dt_max_s = 0.1;  // the whole 40 ms integrated in one tick
  const LateTick uncapped = trace_with_a_late_tick(0.040, uncapped_p);
  std::printf(
      "late tick of 40 ms (sensor_stale_s is 50 ms): the commanded tip moved %.3f mm "
      "(motion_dt_max_s %.3f s), "
      "%.3f mm uncapped\n",
      capped.jump_m * 1e3, p.motion_dt_max_s, uncapped.jump_m * 1e3);
  const double bound_m = (p.tangential_speed_m_s + p.normal_speed_max_m_s) * p.motion_dt_max_s;
  EXPECT_LE(capped.jump_m, bound_m);
  EXPECT_GT(uncapped.jump_m, 2.0 * bound_m);  // what the cap prevents
  EXPECT_TRUE(capped.closed);
  EXPECT_EQ(capped.fault, FaultCode::kNone);
}

}  // namespace
}  // namespace contourd::tracker
