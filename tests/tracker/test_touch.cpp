// The guarded touch (Tracker::start_touch) on the analytic cell: the contact point against the
// cell's own wall (the truth), the stop on the tick the threshold sample arrives, the miss, the
// faults during a touch, and no allocation.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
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
using test_rig::arm;
using test_rig::Rig;

/// What one touch did, seen from outside the tracker.
struct TouchRun {
  bool done = false;  ///< touch_done was set
  TouchResult result;
  int done_ticks = 0;  ///< ticks with touch_done set (one)
  Phase phase = Phase::kIdle;
  FaultCode fault = FaultCode::kNone;
  std::vector<std::string> messages;
  double max_force_n = 0.0;  ///< largest true contact force during the touch
  /// The set-point's largest advance along the direction after the tick whose input first held a
  /// fresh sample above f_contact_min, from the command of the tick before (NaN: never crossed).
  double advance_after_cross_m = std::numeric_limits<double>::quiet_NaN();
  Vec3 tip_end_m;       ///< true tip when it ended
  Vec3 tip_at_fault_m;  ///< true tip when the fault was raised
  bool fault_seen = false;
  long allocations = 0;
};

bool has(const TouchRun& r, const std::string& needle) {
  for (const auto& m : r.messages) {
    if (m.find(needle) != std::string::npos) return true;
  }
  return false;
}

/// Runs one touch to its end (done, fault) in lock-step at 1 kHz; `on_tick` may inject faults.
template <typename OnTick>
TouchRun run_touch(Rig& rig, const TouchRequest& req, OnTick&& on_tick, double t_max_s = 60.0) {
  TouchRun r;
  EXPECT_TRUE(rig.tracker.start_touch(req));
  const double f_min_n = rig.tracker.params().f_contact_min_n;
  TrackerOutput out;
  bool running = false;  // past the bias: the set-point moves along the line
  bool crossed = false;
  double along_prev_m = 0.0, along_cross_m = 0.0;
  std::uint64_t last_seq = 0;
  const double t0 = rig.cell.time_s();
  while (rig.cell.time_s() - t0 < t_max_s) {
    const TrackerInput in = rig.cell.input();
    r.allocations += test_rig::counted_step(rig, out);
    if (out.transition) {
      r.messages.push_back(std::string(to_string(out.phase)) + ": " + word_transition(out.event));
      if (out.event.code == TransitionCode::kTouchApproach) running = true;
    }
    if (out.touch_done) {
      ++r.done_ticks;
      r.done = true;
      r.result = out.touch;
    }
    const double along_m = arm().tip_position(out.q_cmd_rad).xy().dot(req.direction);
    const bool fresh = in.force.valid && in.force.seq != last_seq;
    last_seq = in.force.seq;
    if (running && !crossed && fresh && (in.force.f_n - out.bias_n).norm() > f_min_n) {
      crossed = true;
      along_cross_m = along_prev_m;
      r.advance_after_cross_m = along_m - along_cross_m;
    } else if (crossed) {
      r.advance_after_cross_m = std::max(r.advance_after_cross_m, along_m - along_cross_m);
    }
    along_prev_m = along_m;
    if (out.phase == Phase::kTouch) {
      r.max_force_n = std::max(r.max_force_n, rig.cell.force_on_probe_n().norm());
    }
    if (out.fault != FaultCode::kNone && !r.fault_seen) {
      r.fault_seen = true;
      r.tip_at_fault_m = rig.cell.tip_m();
    }
    rig.cell.step(0.001, out.q_cmd_rad, out.command_valid);
    on_tick(out);
    if (out.phase == Phase::kDone || out.phase == Phase::kFault || out.phase == Phase::kIdle) {
      break;
    }
  }
  r.phase = out.phase;
  r.fault = out.fault;
  r.tip_end_m = rig.cell.tip_m();
  return r;
}

TouchRun run_touch(Rig& rig, const TouchRequest& req) {
  return run_touch(rig, req, [](const TrackerOutput&) {});
}

/// 60 mm to the left of the table origin, 5 mm up, heading +x: square-60's left wall (x = -30 mm)
/// is 30 mm ahead of the start.
TouchRequest at_left_wall() {
  TouchRequest r;
  r.start_m = {-0.060, 0.005};
  r.direction = {1.0, 0.0};
  r.travel_max_m = 0.040;
  return r;
}

/// The inward normal of the cell's outline edge nearest `p` (the outline is counter-clockwise).
Vec2 inward_normal_of_nearest_edge(const test::AnalyticCell& cell, Vec2 p) {
  const std::vector<Vec2>& o = cell.outline();
  double best_m = std::numeric_limits<double>::infinity();
  Vec2 n;
  for (std::size_t i = 0; i < o.size(); ++i) {
    const Vec2 a = o[i], b = o[(i + 1) % o.size()];
    const Vec2 ab = b - a;
    const double s = std::clamp((p - a).dot(ab) / ab.dot(ab), 0.0, 1.0);
    const double d_m = (a + ab * s - p).norm();
    if (d_m < best_m) {
      best_m = d_m;
      n = ab.normalized().perp_ccw();  // a counter-clockwise outline's inside is on its left
    }
  }
  return n;
}

TEST(Touch, FindsTheWallWhereTheCellHasIt) {
  const double r_tip_m = arm().spec().tip_radius_m;
  // The cell's compliance as the model has it, and 30 % above it. The arm's compliance is the
  // largest term (|C F| is about 0.16 mm at the 0.5 N threshold), so the second case lands
  // 0.3 |C F| off; the wall of the cell's part is the truth either way.
  for (const double scale : {1.0, 1.3}) {
    AnalyticCellOptions o;
    o.compliance_scale = scale;
    o.bias_n = {0.41, -0.27};
    o.seed = 7;
    Rig rig("square-60", {}, o);
    const TouchRun r = run_touch(rig, at_left_wall());
    ASSERT_TRUE(r.done) << (r.messages.empty() ? "" : r.messages.back());
    EXPECT_EQ(r.done_ticks, 1);
    EXPECT_EQ(r.phase, Phase::kDone);
    EXPECT_EQ(r.fault, FaultCode::kNone);
    ASSERT_TRUE(r.result.found);
    const ContourPoint& pt = r.result.point;
    const double d_m = rig.cell.signed_distance_m(pt.p_m);
    const double raw_m = rig.cell.signed_distance_m(pt.p_raw_m);
    const Vec2 c_f_m = arm().compliance_xy(pt.q_rad) * pt.f_table_n;
    std::printf(
        "touch (compliance x%.1f): point (%.4f, %.4f) mm (wall x -30), d %+.4f mm, raw "
        "%+.4f mm, |C F| %.4f mm, |F| %.2f N, travel %.3f mm\n",
        scale, pt.p_m.x * 1e3, pt.p_m.y * 1e3, d_m * 1e3, raw_m * 1e3, c_f_m.norm() * 1e3,
        pt.f_table_n.norm(), r.result.travel_m * 1e3);
    // Left: the model's compliance error on C F, the contact spring's give (0.5 N at 200 N/mm)
    // and the noise of four samples through C.
    EXPECT_LT(std::fabs(d_m), (scale - 1.0) * c_f_m.norm() + 1.5e-5) << scale;
    EXPECT_LT(std::fabs(d_m), 0.5 * std::fabs(raw_m)) << scale;
    // The wall is at y = 5 mm less the tip's sideways deflection.
    EXPECT_NEAR(pt.p_m.y, 0.005, scale * c_f_m.norm() + 1e-5);
    EXPECT_GT(pt.n_in.x, 0.99);  // the force on the part, along the wall's inward normal
    EXPECT_GT(pt.f_table_n.norm(), rig.tracker.params().f_contact_min_n);
    // The compensated tip centre's travel to the wall.
    EXPECT_NEAR(r.result.travel_m, 0.030 - r_tip_m, 1e-4);
    // Backed off along -direction by the back-off and the deflection, at the tracing height.
    EXPECT_FALSE(rig.cell.in_contact());
    EXPECT_NEAR(r.tip_end_m.z, rig.tracker.params().tracing_height_m, 1e-4);
    EXPECT_GT(-0.030 - r_tip_m - r.tip_end_m.x, rig.tracker.params().retreat_backoff_m - 1e-4);
    EXPECT_FALSE(rig.cell.collided());
    EXPECT_TRUE(has(r, "touch done: contact point"));
    EXPECT_TRUE(has(r, "noise sigma"));
  }
}

TEST(Touch, StopsOnTheTickTheThresholdSampleArrives) {
  for (const double speed_m_s : {0.005, 0.010}) {
    Rig rig("square-60");
    TouchRequest req = at_left_wall();
    req.speed_m_s = speed_m_s;
    const TouchRun r = run_touch(rig, req);
    ASSERT_TRUE(r.result.found);
    ASSERT_FALSE(std::isnan(r.advance_after_cross_m));
    // The command of the tick that saw the sample is no farther along than the one before it,
    // and nothing later is either.
    EXPECT_LE(r.advance_after_cross_m, 1e-9) << speed_m_s;
    // The force overshoot: the true force may reach a few noise sigmas past the threshold before
    // a sample reads above it, plus what the tip travels in one sample period and one tick at the
    // touch speed against the arm's compliance in series with the contact spring.
    const AnalyticCellOptions o;
    const Vec2 d = req.direction;
    const double c_m_per_n =
        d.dot(arm().compliance_xy(r.result.point.q_rad) * d) + 1.0 / o.contact_stiffness_n_per_m;
    const double travel_m = speed_m_s * (o.sample_period_s + 0.001);
    const double bound_n =
        rig.tracker.params().f_contact_min_n + 5.0 * o.noise_sigma_n + travel_m / c_m_per_n;
    std::printf("touch at %.0f mm/s: peak force %.2f N (bound %.2f N)\n", speed_m_s * 1e3,
                r.max_force_n, bound_n);
    EXPECT_LT(r.max_force_n, bound_n) << speed_m_s;
  }
}

TEST(Touch, AMissGoesBackToTheStartAndSaysSo) {
  Rig rig("square-60");
  TouchRequest req = at_left_wall();
  req.travel_max_m = 0.020;  // the wall is 28 mm of tip travel ahead
  const TouchRun r = run_touch(rig, req);
  ASSERT_TRUE(r.done);
  EXPECT_FALSE(r.result.found);
  EXPECT_NEAR(r.result.travel_m, 0.020, 1e-6);
  EXPECT_EQ(r.phase, Phase::kDone);
  EXPECT_EQ(r.fault, FaultCode::kNone);
  EXPECT_NEAR(r.tip_end_m.x, -0.060, 1e-4);
  EXPECT_NEAR(r.tip_end_m.y, 0.005, 1e-4);
  EXPECT_NEAR(r.tip_end_m.z, rig.tracker.params().tracing_height_m, 1e-4);
  EXPECT_TRUE(has(r, "touch missed: no contact within travel_max 20.0 mm")) << r.messages.back();
  EXPECT_EQ(r.max_force_n, 0.0);
}

TEST(Touch, AJamBacksOffAndFaults) {
  Rig rig("square-60");
  bool injected = false;
  // A force above f_jam once the probe is on the wall (a burr, a jammed tip).
  const TouchRun r = run_touch(rig, at_left_wall(), [&](const TrackerOutput& out) {
    if (!injected && rig.cell.in_contact() && out.phase == Phase::kTouch) {
      injected = true;
      rig.cell.add_spike({12.0, 0.0}, 0.05);
    }
  });
  ASSERT_TRUE(injected);
  EXPECT_FALSE(r.done);
  EXPECT_EQ(r.phase, Phase::kFault);
  EXPECT_EQ(r.fault, FaultCode::kJam);
  EXPECT_TRUE(has(r, "jam"));
  // Backed off along the force on the probe (-x), then risen to the safe height.
  EXPECT_LT(r.tip_end_m.x, r.tip_at_fault_m.x - rig.tracker.params().retreat_backoff_m + 1e-4);
  EXPECT_NEAR(r.tip_end_m.z, rig.tracker.params().safe_height_m, 1e-4);
  EXPECT_FALSE(rig.cell.in_contact());
  // Nothing lost: the fault resets and the next touch finds the wall.
  ASSERT_TRUE(rig.tracker.reset_fault());
  const TouchRun again = run_touch(rig, at_left_wall());
  EXPECT_TRUE(again.result.found);
}

TEST(Touch, AStaleSensorBacksOffAndFaults) {
  Rig rig("square-60");
  bool frozen = false;
  const TouchRun r = run_touch(rig, at_left_wall(), [&](const TrackerOutput& out) {
    if (!frozen && out.transition && out.event.code == TransitionCode::kTouchApproach) {
      frozen = true;
      rig.cell.freeze_sensor(true);
    }
  });
  ASSERT_TRUE(frozen);
  EXPECT_EQ(r.phase, Phase::kFault);
  EXPECT_EQ(r.fault, FaultCode::kSensorStale);
  EXPECT_LT(r.tip_end_m.x, r.tip_at_fault_m.x - rig.tracker.params().retreat_backoff_m + 1e-4);
  EXPECT_NEAR(r.tip_end_m.z, rig.tracker.params().safe_height_m, 1e-4);
  EXPECT_FALSE(rig.cell.collided());
}

TEST(Touch, TheNextTouchRisesAndKeepsTheBias) {
  Rig rig("square-60");
  const TouchRun first = run_touch(rig, at_left_wall());
  ASSERT_TRUE(first.result.found);
  // The bottom wall (y = -30 mm) from below, without measuring the bias again.
  TouchRequest req;
  req.start_m = {0.010, -0.060};
  req.direction = {0.0, 1.0};
  req.measure_bias = false;
  const TouchRun second = run_touch(rig, req);
  ASSERT_TRUE(second.result.found);
  EXPECT_TRUE(has(second, "kept from before"));
  EXPECT_FALSE(rig.cell.collided());  // it rose over the corner, did not sweep through the part
  EXPECT_LT(std::fabs(rig.cell.signed_distance_m(second.result.point.p_m)), 2e-5);
  EXPECT_NEAR(second.result.point.p_m.x, 0.010, 1e-4);
}

TEST(Touch, AnObliqueTouchOnTheDisc) {
  // disc-40 (radius 20 mm about the origin), touched off its centre line: the point is still on
  // the circle, with the normal of the circle there. The normal is the direction of the force
  // read at about 0.5 N: with the cell's 0.05 N noise averaged over 256 samples its 1 sigma is
  // 0.006 rad, so 0.02 rad is 3 sigma (the approach direction would be 0.52 rad off).
  TrackerParams params;
  params.force_read_samples = 256;
  Rig rig("disc-40", params);
  TouchRequest req;
  req.start_m = {-0.050, 0.010};
  req.direction = {1.0, 0.0};
  const TouchRun r = run_touch(rig, req);
  ASSERT_TRUE(r.result.found);
  const Vec2 p = r.result.point.p_m;
  EXPECT_LT(std::fabs(rig.cell.signed_distance_m(p)), 3e-5);
  const Vec2 n_true = inward_normal_of_nearest_edge(rig.cell, p);
  std::printf("disc: normal off the edge's by %.4f rad\n",
              std::acos(std::min(1.0, r.result.point.n_in.dot(n_true))));
  EXPECT_GT(r.result.point.n_in.dot(n_true), std::cos(0.02));
}

TEST(Touch, RefusesBadRequestsAndWhenBusy) {
  Rig rig("square-60");
  TouchRequest req = at_left_wall();
  req.direction = {2.0, 0.0};
  EXPECT_FALSE(rig.tracker.start_touch(req));
  EXPECT_NE(std::string(touch_request_issue(req)).find("direction"), std::string::npos);
  req = at_left_wall();
  req.travel_max_m = 0.0;
  EXPECT_FALSE(rig.tracker.start_touch(req));
  EXPECT_NE(std::string(touch_request_issue(req)).find("travel_max_m"), std::string::npos);
  req = at_left_wall();
  req.speed_m_s = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(rig.tracker.start_touch(req));
  EXPECT_EQ(touch_request_issue(at_left_wall()), nullptr);
  EXPECT_EQ(rig.tracker.phase(), Phase::kIdle);
  ASSERT_TRUE(rig.tracker.start(test_rig::from_left()));
  EXPECT_FALSE(rig.tracker.start_touch(at_left_wall()));
}

TEST(Touch, TouchesNeverAllocate) {
  Rig rig("square-60");
  const TouchRun first = run_touch(rig, at_left_wall());
  TouchRequest miss = at_left_wall();
  miss.start_m = {-0.060, 0.050};  // above the part's top wall: nothing ahead
  miss.measure_bias = false;
  const TouchRun second = run_touch(rig, miss);
  EXPECT_TRUE(first.result.found);
  EXPECT_TRUE(second.done);
  EXPECT_FALSE(second.result.found);
  EXPECT_EQ(first.allocations + second.allocations, 0);
}

TEST(Touch, EveryTouchSentenceFitsTheBuffer) {
  for (const TransitionCode code :
       {TransitionCode::kTouch, TransitionCode::kTouchApproach, TransitionCode::kTouchContact,
        TransitionCode::kTouchDone, TransitionCode::kTouchMissed, TransitionCode::kTouchBlocked}) {
    Transition t;
    t.code = code;
    for (double& v : t.value) v = -0.1234;
    char buf[192];
    const std::size_t len = word_transition(t, buf, sizeof buf);
    EXPECT_GT(len, 20u);
    EXPECT_LT(len, sizeof buf) << buf;
  }
}

}  // namespace
}  // namespace contourd::tracker
