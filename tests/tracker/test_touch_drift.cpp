// Loaded readings of a touch (TouchRequest::read_forces_n) and the force drift: the bias
// re-measured after a touch's back-off (rebias_s) and at the lift-off that ends a trace, against
// a sensor whose bias the analytic cell drifts.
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
using test_rig::arm;
using test_rig::Rig;

struct TouchRun {
  bool done = false;
  TouchResult result;
  Phase phase = Phase::kIdle;
  FaultCode fault = FaultCode::kNone;
  std::string last_message;
  long allocations = 0;
  Vec2 bias_at_rebias_n;       ///< the cell's true bias at the rebias window's mean time
  std::vector<double> t_s;     ///< cell time of every tick
  std::vector<Vec3> tip_true;  ///< true tip then
};

/// The cell's true tip on the tick of cell time `t_s`.
Vec3 true_tip_at(const TouchRun& r, double t_s) {
  std::size_t k = 0;
  while (k + 1 < r.t_s.size() && r.t_s[k] + 1e-9 < t_s) ++k;
  return r.tip_true[k];
}

/// Runs one touch in lock-step at 1 kHz; `bias_at(t)` is the cell's bias at cell time t.
template <typename BiasAt>
TouchRun run_touch(Rig& rig, const TouchRequest& req, BiasAt&& bias_at) {
  TouchRun r;
  EXPECT_TRUE(rig.tracker.start_touch(req));
  TrackerOutput out;
  while (rig.cell.time_s() < 120.0) {
    rig.cell.set_bias(bias_at(rig.cell.time_s()));
    r.allocations += test_rig::counted_step(rig, out);
    if (out.transition) r.last_message = word_transition(out.event);
    if (out.touch_done) {
      r.done = true;
      r.result = out.touch;
    }
    r.t_s.push_back(rig.cell.time_s());
    r.tip_true.push_back(rig.cell.tip_m());
    rig.cell.step(0.001, out.q_cmd_rad, out.command_valid);
    if (out.phase == Phase::kDone || out.phase == Phase::kFault) break;
  }
  r.phase = out.phase;
  r.fault = out.fault;
  return r;
}

TouchRequest loaded_at_left_wall() {
  TouchRequest r;
  r.start_m = {-0.060, 0.005};  // square-60's left wall (x = -30 mm) 30 mm ahead
  r.direction = {1.0, 0.0};
  r.travel_max_m = 0.040;
  r.read_forces_n = {1.0, 3.0, 5.0, 8.0};
  r.read_force_count = 4;
  return r;
}

TEST(TouchLoaded, ReadsEachLevelAtOneContactPoint) {
  AnalyticCellOptions o;
  o.seed = 11;
  TrackerParams p;
  // A longer average per reading (0.5 s at 500 Hz): the force noise through C (0.32 mm/N along
  // the load here) is what a compliance fit sees.
  p.force_read_samples = 256;
  Rig rig("square-60", p, o);
  const TouchRun r = run_touch(rig, loaded_at_left_wall(), [&](double) { return o.bias_n; });
  ASSERT_TRUE(r.done) << r.last_message;
  EXPECT_EQ(r.phase, Phase::kDone);
  ASSERT_TRUE(r.result.found);
  ASSERT_EQ(r.result.reading_count, 4u);
  EXPECT_FALSE(r.result.rebiased);
  EXPECT_EQ(r.allocations, 0);
  const double levels[] = {1.0, 3.0, 5.0, 8.0};
  const TouchReading& r0 = r.result.readings[0];
  // What the noise allows: 3 sigma of the difference of two readings' C F along the load (the
  // mean of force_read_samples samples of the cell's noise), and 1 um for the rest.
  const Mat2 c0 = arm().compliance_xy(r0.point.q_rad);
  const double noise_m =
      3.0 * std::sqrt(2.0) * c0.xx * o.noise_sigma_n / std::sqrt(p.force_read_samples) + 1e-6;
  std::printf("noise bound %.2f um\n", noise_m * 1e6);
  for (std::size_t i = 0; i < 4; ++i) {
    const TouchReading& ri = r.result.readings[i];
    const Vec2 f = ri.point.f_table_n;
    EXPECT_NEAR(f.norm(), levels[i], 0.05 * levels[i]) << i;
    EXPECT_GT(f.x, 0.99 * f.norm()) << i;  // into the wall
    // The compensated point less the contact spring's give (the tip presses into the wall by
    // F/k, a term of the cell the model does not carry): the same point at every level.
    const Vec2 give_i = ri.point.n_in * (f.norm() / o.contact_stiffness_n_per_m);
    const Vec2 give_0 = r0.point.n_in * (r0.point.f_table_n.norm() / o.contact_stiffness_n_per_m);
    const Vec2 d = (ri.point.p_m - give_i) - (r0.point.p_m - give_0);
    std::printf("level %.0f N: |F| %.3f N, point (%.4f, %.4f) mm, vs first %.2f um, FK x %.4f mm\n",
                levels[i], f.norm(), ri.point.p_m.x * 1e3, ri.point.p_m.y * 1e3, d.norm() * 1e6,
                ri.tip_m.x * 1e3);
    EXPECT_LT(d.norm(), noise_m) << i;
    // The FK tip moves by C(q) dF (the arm deflecting) plus the give: what a compliance fit uses.
    const Vec2 c_f = arm().compliance_xy(ri.point.q_rad) * f -
                     arm().compliance_xy(r0.point.q_rad) * r0.point.f_table_n;
    const Vec2 moved = ri.tip_m.xy() - r0.tip_m.xy();
    EXPECT_LT((moved - c_f - (give_i - give_0)).norm(), noise_m) << i;
    if (i > 0) {
      EXPECT_GT(moved.x, 0.5 * c_f.x) << i;  // it did move, toward the wall
    }
    // The compensated point is the wall (x = -30 mm) to within the give at 8 N.
    EXPECT_NEAR(ri.point.p_m.x, -0.030, 5e-5) << i;
  }
  // Loaded along the line of the force only: the true tip did not roll along the wall (y) from
  // one reading to the next (the touch began at cell time 0: the readings' t_s are cell time).
  for (std::size_t i = 1; i < 4; ++i) {
    const double along_wall_m =
        true_tip_at(r, r.result.readings[i].point.t_s).y - true_tip_at(r, r0.point.t_s).y;
    EXPECT_LT(std::fabs(along_wall_m), 3e-6) << i;
  }
  EXPECT_FALSE(rig.cell.in_contact());  // backed off
}

TEST(TouchLoaded, RefusesBadLevelsWithAReason) {
  TouchRequest req = loaded_at_left_wall();
  req.read_force_count = kMaxReadForces + 1;
  ASSERT_NE(touch_request_issue(req), nullptr);
  EXPECT_NE(std::string(touch_request_issue(req)).find("read_force_count"), std::string::npos);
  req = loaded_at_left_wall();
  req.read_forces_n[2] = -1.0;
  ASSERT_NE(touch_request_issue(req), nullptr);
  EXPECT_NE(std::string(touch_request_issue(req)).find("read_forces_n"), std::string::npos);
  req = loaded_at_left_wall();
  req.rebias_s = std::nan("");
  ASSERT_NE(touch_request_issue(req), nullptr);
  EXPECT_NE(std::string(touch_request_issue(req)).find("rebias_s"), std::string::npos);
  Rig rig("square-60");
  EXPECT_FALSE(rig.tracker.start_touch(req));
}

TEST(TouchRebias, ReportsTheDriftedBiasAfterTheBackOff) {
  AnalyticCellOptions o;
  o.seed = 5;
  Rig rig("square-60", {}, o);
  // 0.03 N/s along x, -0.02 N/s along y: far above a real sensor's, plain to see over a touch,
  // and not so fast that it reads as a contact along the line.
  const Vec2 b0 = o.bias_n, rate{0.03, -0.02};
  const auto bias_at = [&](double t_s) { return b0 + rate * t_s; };
  TouchRequest req = loaded_at_left_wall();
  req.read_force_count = 0;
  req.rebias_s = 0.2;
  const TouchRun r = run_touch(rig, req, bias_at);
  ASSERT_TRUE(r.done) << r.last_message;
  ASSERT_TRUE(r.result.rebiased);
  EXPECT_EQ(r.allocations, 0);
  // The cell's time and the tracker's are the same clock here.
  const Vec2 truth = bias_at(r.result.bias_t_s);
  std::printf("rebias at t %.3f s: (%.4f, %.4f) N, truth (%.4f, %.4f) N\n", r.result.bias_t_s,
              r.result.bias_n.x, r.result.bias_n.y, truth.x, truth.y);
  // 100 samples of 0.05 N noise: the mean within 0.005 N (1 sigma) per axis.
  EXPECT_LT((r.result.bias_n - truth).norm(), 0.02);
  EXPECT_GT((r.result.bias_n - b0).norm(), 0.15);  // it did drift, and the report says so
  EXPECT_FALSE(rig.cell.in_contact());
  // A rebias after a miss too (the probe back at the start, free).
  Rig miss("square-60", {}, o);
  TouchRequest far = req;
  far.start_m = {-0.120, 0.005};
  far.travel_max_m = 0.020;
  const TouchRun m = run_touch(miss, far, bias_at);
  ASSERT_TRUE(m.done) << m.last_message;
  EXPECT_FALSE(m.result.found);
  EXPECT_TRUE(m.result.rebiased);
  EXPECT_LT((m.result.bias_n - bias_at(m.result.bias_t_s)).norm(), 0.02);
}

TEST(TraceDrift, TheLiftOffBiasReportsTheDriftOverTheTrace) {
  AnalyticCellOptions o;
  o.seed = 3;
  Rig rig("square-60", {}, o);
  // N/s. The bias follows the drift while the probe approaches (bias_track_tau_s), so the bias
  // in use from contact on is close to the truth then, and the lift-off reports the drift from
  // it: about 6 s of it here.
  const Vec2 b0 = o.bias_n, rate{0.015, 0.012};
  ASSERT_TRUE(rig.tracker.start(test_rig::from_left()));
  TrackerOutput last;
  Vec2 bias_in_trace_n;
  double t_first_trace_s = -1.0;
  const double t_start_cell_s = rig.cell.time_s();
  const auto truth = [&](double t_tracker_s) { return b0 + rate * (t_start_cell_s + t_tracker_s); };
  const test::RunStats st =
      test::run_closed_loop(rig.tracker, rig.cell, 600.0, [&](const TrackerOutput& out) {
        rig.cell.set_bias(b0 + rate * rig.cell.time_s());
        if (out.phase == Phase::kTrace) {
          bias_in_trace_n = out.bias_n;
          if (t_first_trace_s < 0.0) t_first_trace_s = rig.cell.time_s() - t_start_cell_s;
        }
        last = out;
      });
  ASSERT_EQ(st.phase, Phase::kDone) << (st.messages.empty() ? "" : st.messages.back());
  ASSERT_TRUE(st.closed);
  ASSERT_TRUE(last.liftoff_bias_measured);
  const double span_s = last.liftoff_bias_t_s - last.bias_t_s;
  EXPECT_GT(last.bias_t_s, 0.0);
  EXPECT_GT(span_s, st.points.back().t_s - st.points.front().t_s);  // it spans the points
  // The bias in use was the truth when the approach ended, within the tracking's lag (rate x
  // tau, 0.01 N) and a 0.05 N sensor's noise through the filter.
  EXPECT_LT((bias_in_trace_n - truth(t_first_trace_s)).norm(), 0.03);
  const Vec2 expected = truth(last.liftoff_bias_t_s) - bias_in_trace_n;
  std::printf("trace %.1f s: drift (%.4f, %.4f) N over %.2f s, expected (%.4f, %.4f) N\n",
              st.t_end_s, last.liftoff_drift_n.x, last.liftoff_drift_n.y, span_s, expected.x,
              expected.y);
  // Each end a 0.2 s mean of 0.05 N noise (about 0.005 N per axis).
  EXPECT_LT((last.liftoff_drift_n - expected).norm(), 0.025);
  EXPECT_GT(expected.norm(), 0.1);  // the drift is well above what the test resolves
  // The fresh bias it reports is the one at the tracing height then: the truth at that time.
  EXPECT_LT((last.liftoff_bias_n - truth(last.liftoff_bias_t_s)).norm(), 0.025);
}

TEST(TraceDrift, NoDriftReadsNone) {
  Rig rig("square-60");
  ASSERT_TRUE(rig.tracker.start(test_rig::from_left()));
  TrackerOutput last;
  const test::RunStats st = test::run_closed_loop(rig.tracker, rig.cell, 600.0,
                                                  [&](const TrackerOutput& out) { last = out; });
  ASSERT_EQ(st.phase, Phase::kDone);
  ASSERT_TRUE(last.liftoff_bias_measured);
  EXPECT_LT(last.liftoff_drift_n.norm(), 0.025);
}

}  // namespace
}  // namespace contourd::tracker
