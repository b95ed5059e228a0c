// Path replay on the ODE cell in lock-step: a part traced continuously, then replayed in free
// space along the stored path at a clearance, on the nominal and the typical cell. The replay
// must take at most half the tracing time (first to last point) and stay below its force limit
// (the path keeps a clearance, so the force it meets is the compliant arm swinging into the part).
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <string>

#include "contourd/sim/trace_run.hpp"
#include "contourd/tracker/params.hpp"
#include "contourd/tracker/replay.hpp"
#include "contourd/tracker/tracker.hpp"
#include "replay_dynamics.hpp"
#include "sim_fixture.hpp"

namespace contourd::sim {
namespace {

using namespace contourd::sim::testing;

struct ReplayCase {
  std::string part;
  std::string cell;  ///< "nominal" or a file in sim/cells
  std::uint64_t seed;
  tracker::ShaperKind shaper = tracker::ShaperKind::kNone;
};

std::string case_name(const ::testing::TestParamInfo<ReplayCase>& info) {
  std::string n = info.param.part + "_" + info.param.cell + "_" + std::to_string(info.param.seed);
  if (info.param.shaper == tracker::ShaperKind::kZv) n += "_zv";
  if (info.param.shaper == tracker::ShaperKind::kZvd) n += "_zvd";
  for (char& c : n)
    if (c == '-' || c == '.') c = '_';
  return n;
}

struct Replayed {
  double trace_s = 0.0;   ///< tracing time of the trace, first to last point
  double replay_s = 0.0;  ///< the replay phase, rise to the end of the follow
  double follow_s = 0.0;  ///< the follow alone
  double f_max_n = 0.0;   ///< largest |F| (bias-corrected) during the replay phase
  double plan_s = 0.0;
  double off_path_m = 0.0;  ///< largest distance of the true tip from the planned path (follow)
  double lag_m = 0.0;       ///< largest distance from where the plan was 0-5 ms before (follow)
  double ring_m = 0.0;      ///< largest xy swing about the end point in the 0.2 s after the end
  /// Least gap between the true tip and the part's side (tip radius off) while below the part's
  /// top before the follow: the descent beside the first sample and the blend onto it.
  double descent_gap_m = 1e9;
  bool completed = false;
  tracker::FaultCode fault = tracker::FaultCode::kNone;
};

/// Traces the case's part continuously, then replays it in path mode; `feed_forward` as
/// ShapingOptions::deflection_feed_forward.
Replayed trace_and_replay(const ReplayCase& rc, bool feed_forward) {
  SimOptions o;
  o.part = sample_part(rc.part);
  o.seed = rc.seed;
  const std::string cells = CONTOURD_CELLS_DIR;
  o.cell = load_cell(rc.cell == "nominal" ? rc.cell : cells + "/" + rc.cell + ".json",
                     o.arm.joints.size());
  auto sim = make_sim_backend(o);
  EXPECT_TRUE(activate_devices(*sim));
  const tracker::Kinematics kin(o.arm);
  tracker::TrackerParams p;
  p.mode = tracker::Mode::kContinuous;
  tracker::Tracker tr(kin, p);
  tracker::TraceRequest req;
  const Vec2 c = centroid(o.part.outline_m);
  req.start_m = {-0.110, c.y};
  Replayed r;
  EXPECT_TRUE(tr.start(req));
  double tracing_s = 0.0;
  const TraceRun trace =
      run_lockstep(*sim, tr, 240.0, 0.001, [&](const tracker::TrackerOutput& out, double) {
        tracing_s = std::max(tracing_s, out.tracing_time_s);
      });
  EXPECT_TRUE(trace.closed);
  if (!trace.closed) return r;
  r.trace_s = tracing_s;

  tracker::ReplayOptions ro =
      tracker::replay_options_for(p, o.arm.tip_radius_m, tracker::ReplayMode::kPath);
  ro.shaping.kind = rc.shaper;
  ro.shaping.deflection_feed_forward = feed_forward;
  const tracker::ReplayPlan plan = tracker::plan_replay(trace.points, kin, ro, 0.001);
  r.plan_s = plan.duration_s;
  EXPECT_TRUE(tr.start_replay(&plan));
  double t_first = -1.0, t_last = -1.0, t_follow0 = -1.0;
  const TickHook hook = [&](const tracker::TrackerOutput& out, double t_s) {
    if (t_last > 0.0 && out.phase != tracker::Phase::kReplay && t_s < t_last + 0.2) {
      const Vec2 tip = sim->true_tip_position_m().xy();
      r.ring_m = std::max(r.ring_m, (tip - plan.p_tip_m.back()).norm());
    }
    if (out.phase != tracker::Phase::kReplay) return;
    if (t_first < 0.0) t_first = t_s;
    t_last = t_s;
    if (t_follow0 < 0.0 && out.replay_progress > 0.0) t_follow0 = t_s;
    if (!(out.replay_progress > 0.0))
      r.descent_gap_m = std::min(
          r.descent_gap_m, side_gap_m(o.part, sim->true_tip_position_m(), o.arm.tip_radius_m));
    r.f_max_n = std::max(r.f_max_n, out.f_corrected_n.norm());
    r.completed = out.replay_progress >= 0.999;
    if (!(out.replay_progress > 0.0) || out.replay_progress >= 1.0) return;
    // Across the path, not along it: the nearest planned sample within 50 ms of the one sent.
    const auto n = plan.p_tip_m.size();
    const auto k = static_cast<std::size_t>(out.replay_progress * static_cast<double>(n - 1));
    const Vec2 tip = sim->true_tip_position_m().xy();
    double d = 1e9;
    for (std::size_t i = k > 50 ? k - 50 : 0; i < std::min(n, k + 50); ++i)
      d = std::min(d, (tip - plan.p_tip_m[i]).norm());
    r.off_path_m = std::max(r.off_path_m, d);
    double lag = 1e9;
    for (std::size_t i = k > 5 ? k - 5 : 0; i <= k; ++i)
      lag = std::min(lag, (tip - plan.p_tip_m[i]).norm());
    r.lag_m = std::max(r.lag_m, lag);
  };
  const TraceRun replay = run_lockstep(*sim, tr, 120.0, 0.001, hook);
  r.fault = replay.fault;
  r.replay_s = t_last - t_first + 0.001;
  r.follow_s = t_last - t_follow0 + 0.001;
  std::printf(
      "%-10s %-8s seed %llu shaper %d ff %d: trace %.2f s, replay %.2f s (follow %.2f, plan %.2f), "
      "replay/trace %.3f, max|F| %.2f N, off path %.3f mm, lag %.3f mm, ring %.3f mm, descent "
      "gap %.3f mm, %s\n",
      rc.part.c_str(), rc.cell.c_str(), static_cast<unsigned long long>(rc.seed),
      static_cast<int>(rc.shaper), feed_forward ? 1 : 0, r.trace_s, r.replay_s, r.follow_s,
      r.plan_s, r.replay_s / r.trace_s, r.f_max_n, r.off_path_m * 1e3, r.lag_m * 1e3,
      r.ring_m * 1e3, r.descent_gap_m * 1e3, tracker::to_string(replay.fault));
  return r;
}

class SimPathReplay : public ::testing::TestWithParam<ReplayCase> {};

TEST_P(SimPathReplay, IsFastWithinItsForceLimitAndNearerItsPathThanTheClearance) {
  const Replayed r = trace_and_replay(GetParam(), true);
  ASSERT_GT(r.trace_s, 0.0);
  EXPECT_EQ(r.fault, tracker::FaultCode::kNone);
  EXPECT_TRUE(r.completed);
  // The target: half the tracing time, the replay's own stages included (rise, transit with the
  // bias taken during it, descent: 0.7 s of the 2.4-2.9 s here). A single 0.5 m/s^2 tip limit,
  // as the joints mode's, gives 0.86-0.94.
  EXPECT_LE(r.replay_s, 0.5 * r.trace_s);
  EXPECT_LT(r.f_max_n, tracker::ReplayOptions{}.f_abort_n);
  // The path keeps the clearance from the outline; a tip that swings off it by less never
  // touches (the typical cell's own geometry errors included).
  EXPECT_LT(r.off_path_m, tracker::ReplayOptions{}.clearance_m);
  // The descent beside the first sample runs at the free-space limits: its ringing stays clear
  // of the part (0.19 mm or more on the sample parts and cells).
  EXPECT_GT(r.descent_gap_m, 0.1e-3);
}

INSTANTIATE_TEST_SUITE_P(Parts, SimPathReplay,
                         ::testing::Values(ReplayCase{"square-60", "nominal", 3},
                                           ReplayCase{"l-bracket", "nominal", 5},
                                           ReplayCase{"square-60", "typical", 7},
                                           ReplayCase{"l-bracket", "typical", 11},
                                           ReplayCase{"l-bracket", "typical", 17}),
                         case_name);

// The shaper on the time law: still within the force limit and the time bound (its own length,
// 0.08-0.16 s, more), but it does not keep the tip nearer its path here (measured: ZVD
// 0.46-0.77 mm off, ZV 0.10-0.55 mm, against 0.11-0.52 mm unshaped). A shaped time law lags the
// planned one by a weighted mean over the shaper's duration, so it reaches a corner's curvature
// faster than the plan slowed for it.
class SimPathReplayShaped : public ::testing::TestWithParam<ReplayCase> {};

TEST_P(SimPathReplayShaped, CompletesWithinItsForceLimit) {
  const Replayed r = trace_and_replay(GetParam(), true);
  ASSERT_GT(r.trace_s, 0.0);
  EXPECT_EQ(r.fault, tracker::FaultCode::kNone);
  EXPECT_TRUE(r.completed);
  EXPECT_LE(r.replay_s, 0.52 * r.trace_s);
  EXPECT_LT(r.f_max_n, tracker::ReplayOptions{}.f_abort_n);
  EXPECT_GT(r.descent_gap_m, 0.1e-3);
}

INSTANTIATE_TEST_SUITE_P(
    Parts, SimPathReplayShaped,
    ::testing::Values(ReplayCase{"square-60", "nominal", 13, tracker::ShaperKind::kZv},
                      ReplayCase{"l-bracket", "nominal", 5, tracker::ShaperKind::kZvd},
                      ReplayCase{"square-60", "typical", 7, tracker::ShaperKind::kZvd}),
    case_name);

// The feed-forward of the springs' bend keeps the links on the path: without it the tip swings
// farther off at the same speed (measured 0.26-0.59 mm without, 0.12-0.41 mm with).
TEST(SimPathReplayFeedForward, KeepsTheTipNearerThePathThanWithout) {
  for (const ReplayCase& rc :
       {ReplayCase{"square-60", "nominal", 3}, ReplayCase{"l-bracket", "typical", 11}}) {
    const Replayed with = trace_and_replay(rc, true);
    const Replayed without = trace_and_replay(rc, false);
    EXPECT_TRUE(with.completed && without.completed);
    EXPECT_LT(with.off_path_m, 0.8 * without.off_path_m) << rc.part << " " << rc.cell;
  }
}

// A tap test on the simulated cell: a small step of one motor, held, and the link's ringing
// against it timed by its zero crossings. The planner's modes come from the arm model's
// inertia M(q) and the joint springs (replay_dynamics.cpp); the cell's ringing from ODE's bodies
// and joint stops. The lowest three modes are the arm's in-plane ones; each tap must ring at
// one of them within 10 % (measured: 3.5 % below for the yaw and shoulder taps, which the model
// lacks the probe tip's mass for, 9.5 % for the elbow's, which rings in two modes at once; a
// ZVD shaper tolerates some 20 %).
TEST(SimLinkModes, ATapRingsAtAModeOfTheArmModel) {
  SimOptions o = quiet_options();
  auto sim = make_sim_backend(o);
  activate(*sim);
  const tracker::Kinematics kin(o.arm);
  const tracker::JointVector q0 = ik(kin, {0.0, 0.0, 0.06}, o.arm.home_rad);
  hold(*sim, q0, 1.0);
  const std::vector<tracker::replay_detail::LinkMode> modes =
      tracker::replay_detail::link_modes(o.arm, q0);
  ASSERT_GE(modes.size(), 3u);
  for (const std::size_t joint : {std::size_t{0}, std::size_t{1}, std::size_t{2}}) {
    tracker::JointVector q = q0;
    q[joint] += 0.002;
    std::vector<double> bend;
    const auto cmd = command(q);
    for (int i = 0; i < 400; ++i) {
      (void)sim->arm().write(cmd);
      sim->advance(0.001);
      bend.push_back(sim->link_angles_rad()[joint] - sim->motor_angles_rad()[joint]);
    }
    // From 40 ms on (the motor has arrived), crossings of the mean of the last 200 ms.
    double mean = 0.0;
    for (std::size_t i = 200; i < bend.size(); ++i) mean += bend[i] / 200.0;
    std::vector<double> crossings;
    for (std::size_t i = 41; i < bend.size(); ++i)
      if ((bend[i - 1] - mean) * (bend[i] - mean) < 0.0) {
        const double f = (bend[i - 1] - mean) / (bend[i - 1] - bend[i]);
        crossings.push_back((static_cast<double>(i - 1) + f) * 1e-3);
      }
    ASSERT_GE(crossings.size(), 5u) << "joint " << joint << " does not ring";
    const double half_period_s =
        (crossings[4] - crossings[0]) / 4.0;  // four half periods, the largest swings
    const double f_hz = 0.5 / half_period_s;
    double nearest = modes[0].frequency_hz;
    for (std::size_t m = 0; m < 3; ++m)
      if (std::fabs(modes[m].frequency_hz - f_hz) < std::fabs(nearest - f_hz))
        nearest = modes[m].frequency_hz;
    std::printf("tap on joint %zu: rings at %.2f Hz; the model's modes %.2f, %.2f, %.2f Hz\n",
                joint, f_hz, modes[0].frequency_hz, modes[1].frequency_hz, modes[2].frequency_hz);
    EXPECT_NEAR(f_hz, nearest, 0.10 * nearest) << "joint " << joint;
  }
}

}  // namespace
}  // namespace contourd::sim
