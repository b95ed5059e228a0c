// Contact replay on a moved part, on the ODE cell in lock-step: the part is traced at one pose,
// moved by a known displacement, and the trace's points, carried by that displacement, are
// replayed in contact. The displacement comes from the simulator's truth (the locate procedure
// finds it on the cell; here it is only the input), and the replay's points are scored against
// the moved part's true outline, which the replay never sees.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "contourd/fit/outline.hpp"
#include "contourd/sim/trace_run.hpp"
#include "contourd/tracker/params.hpp"
#include "contourd/tracker/replay.hpp"
#include "contourd/tracker/tracker.hpp"
#include "sim_fixture.hpp"

namespace contourd::sim {
namespace {

using namespace contourd::sim::testing;

/// A contact replay held to the trace's own force band, as the daemon plans one.
tracker::ReplayOptions contact_options(const tracker::TrackerParams& p,
                                       const tracker::ArmSpec& arm) {
  return tracker::replay_options_for(p, arm.tip_radius_m, tracker::ReplayMode::kContact);
}
using tracker::ContourPoint;

struct MoveCase {
  std::string part;
  double dx_m, dy_m, dtheta_rad;
  /// The replay's pose off the truth as a located pose is: this far (m) across the part's
  /// centroid and this much (rad) turned about it; 0: the exact pose.
  double pose_error_m = 0.0, pose_error_rad = 0.0;
};

std::string case_name(const ::testing::TestParamInfo<MoveCase>& info) {
  std::string n = info.param.part;
  for (char& c : n)
    if (c == '-') c = '_';
  if (info.param.pose_error_m != 0.0 || info.param.pose_error_rad != 0.0) n += "_located";
  return n;
}

/// `pose` turned by `error_rad` about `about_m` (a point of the moved part) and shifted by
/// `error_m` diagonally: what a location off the truth by that much gives.
fit::Pose2 perturbed(fit::Pose2 pose, Vec2 about_m, double error_m, double error_rad) {
  const Vec2 t{pose.x_m, pose.y_m};
  const Vec2 t2 = about_m + (t - about_m).rotated(error_rad);
  const double d_m = error_m / std::sqrt(2.0);
  pose.theta_rad += error_rad;
  pose.x_m = t2.x + d_m;
  pose.y_m = t2.y - d_m;
  return pose;
}

/// The rigid pose carrying outline `a` onto `b` (same vertices, moved), from two vertices.
fit::Pose2 pose_between(const std::vector<Vec2>& a, const std::vector<Vec2>& b) {
  const Vec2 ea = a[1] - a[0], eb = b[1] - b[0];
  fit::Pose2 pose;
  pose.theta_rad = std::atan2(ea.cross(eb), ea.dot(eb));
  const Vec2 t = b[0] - a[0].rotated(pose.theta_rad);
  pose.x_m = t.x;
  pose.y_m = t.y;
  return pose;
}

std::vector<ContourPoint> moved(const std::vector<ContourPoint>& pts, const fit::Pose2& pose) {
  std::vector<ContourPoint> out = pts;
  for (ContourPoint& p : out) {
    p.p_m = pose.apply(p.p_m);
    p.p_raw_m = pose.apply(p.p_raw_m);
    p.n_in = pose.rotate(p.n_in);
    p.f_table_n = pose.rotate(p.f_table_n);
  }
  return out;
}

constexpr double kPoseErrorRad = 0.1 * 3.14159265358979 / 180.0;

class SimContactReplay : public ::testing::TestWithParam<MoveCase> {};

TEST_P(SimContactReplay, OnTheMovedPartIsTwiceAsFastAsTheTraceInTheBandAndOnTheOutline) {
  const MoveCase& mc = GetParam();
  SimOptions o;
  o.part = sample_part(mc.part);
  o.seed = 7;
  auto sim = make_sim_backend(o);
  activate(*sim);
  const tracker::Kinematics kin(o.arm);
  tracker::TrackerParams p;
  p.mode = tracker::Mode::kContinuous;
  tracker::Tracker tr(kin, p);
  tracker::TraceRequest req;
  const Vec2 c = centroid(o.part.outline_m);
  req.start_m = {-0.110, c.y};
  ASSERT_TRUE(tr.start(req));
  const TraceRun trace = run_lockstep(*sim, tr, 240.0);
  ASSERT_TRUE(trace.closed);
  ASSERT_EQ(trace.fault, tracker::FaultCode::kNone);

  const std::vector<Vec2> before = sim->true_part().outline_m;
  sim->move_part_about_origin(mc.dx_m, mc.dy_m, mc.dtheta_rad);
  sim->advance(0.001);
  const Part truth = sim->true_part();
  const fit::Pose2 pose = perturbed(pose_between(before, truth.outline_m),
                                    centroid(truth.outline_m), mc.pose_error_m, mc.pose_error_rad);

  const tracker::ReplayOptions ro = contact_options(p, o.arm);
  const tracker::ReplayPlan plan = tracker::plan_replay(moved(trace.points, pose), kin, ro, 0.001);
  ASSERT_TRUE(tr.start_replay(&plan));
  const double lo_n = ro.contact.process_force_n - ro.contact.band_half_width_n;
  const double hi_n = ro.contact.process_force_n + ro.contact.band_half_width_n;
  int follow_ticks = 0, in_band = 0;
  double f_max_n = 0.0;
  const TickHook hook = [&](const tracker::TrackerOutput& out, double) {
    if (out.phase != tracker::Phase::kReplay || !(out.replay_progress > 0.0) ||
        out.replay_progress >= 1.0)
      return;
    const double f = out.f_corrected_n.norm();
    ++follow_ticks;
    if (f >= lo_n && f <= hi_n) ++in_band;
    f_max_n = std::max(f_max_n, f);
  };
  const TraceRun replay = run_lockstep(*sim, tr, 120.0, 0.001, hook);

  std::vector<Vec2> pts;
  for (const auto& pt : replay.points) pts.push_back(pt.p_m);
  const ContourScore sc = score_contour(truth, pts);
  const double share = follow_ticks > 0 ? double(in_band) / follow_ticks : 0.0;
  std::printf(
      "%-10s moved (%+.0f, %+.0f) mm %+.0f deg: trace %.2f s, contact replay %.2f s (%.2f), plan "
      "%.2f s, points %zu, rms %.3f mm, max %.3f mm, cov %.1f%%, in band %.1f%% of %d ticks, "
      "max|F| %.2f N, end %s\n",
      mc.part.c_str(), mc.dx_m * 1e3, mc.dy_m * 1e3, mc.dtheta_rad * 180 / 3.14159265358979,
      trace.sim_time_s, replay.sim_time_s, replay.sim_time_s / trace.sim_time_s, plan.duration_s,
      pts.size(), sc.rms_m * 1e3, sc.max_m * 1e3, sc.coverage * 100, share * 100, follow_ticks,
      f_max_n, tracker::to_string(replay.phase));
  for (const auto& m : replay.messages) std::printf("    %s\n", m.c_str());

  EXPECT_EQ(replay.fault, tracker::FaultCode::kNone);
  EXPECT_EQ(replay.phase, tracker::Phase::kDone);
  EXPECT_TRUE(replay.closed);
  EXPECT_LE(replay.sim_time_s, 0.5 * trace.sim_time_s);
  EXPECT_LE(sc.rms_m, 0.15e-3);
  EXPECT_GT(sc.coverage, 0.9);
  EXPECT_GT(share, 0.95);
}

// An added bump (flash) on the replayed part: a raised cosine 0.5 mm high over 6 mm of the
// l-bracket's long bottom edge, 50 mm along it, on the part moved after the reference trace. The
// recording must read it at its height (the compare's feature is that reading) and stay on the
// outline elsewhere, the stretches after the corners included.
TEST(SimContactReplayBump, ReadsAnAddedBumpAtItsHeightAndStaysOnTheOutline) {
  constexpr double kCentre_m = 0.050, kLength_m = 0.006, kHeight_m = 0.0005;
  SimOptions o;
  o.part = sample_part("l-bracket");
  o.seed = 7;
  auto sim = make_sim_backend(o);
  activate(*sim);
  const tracker::Kinematics kin(o.arm);
  tracker::TrackerParams p;
  p.mode = tracker::Mode::kContinuous;
  tracker::Tracker tr(kin, p);
  tracker::TraceRequest req;
  req.start_m = {-0.110, centroid(o.part.outline_m).y};
  ASSERT_TRUE(tr.start(req));
  const TraceRun trace = run_lockstep(*sim, tr, 240.0);
  ASSERT_TRUE(trace.closed);

  // The bumped copy at the same pose, then turned about its origin and shifted.
  const Part& ref = o.part;
  std::vector<Vec2> local = ref.local_outline_m;
  const Vec2 a = local[0], b = local[1];
  const Vec2 u = (b - a).normalized();
  const Vec2 out{u.y, -u.x};  // counter-clockwise outline: outward is the edge turned clockwise
  std::vector<Vec2> bumped{a};
  constexpr int kSamples = 24;
  for (int k = 0; k <= kSamples; ++k) {
    const double w = static_cast<double>(k) / kSamples;
    const double h = kHeight_m * (1.0 - std::cos(2.0 * 3.14159265358979 * w)) / 2.0;
    bumped.push_back(a + u * (kCentre_m - kLength_m / 2 + kLength_m * w) + out * h);
  }
  bumped.insert(bumped.end(), local.begin() + 1, local.end());
  sim->place_part(
      make_part("l-bracket-flash", bumped, ref.height_m, ref.pose_xy_m, ref.pose_theta_rad));
  sim->advance(0.001);
  const double dx_m = 0.014, dy_m = -0.009, dth_rad = 8.0 * 3.14159265358979 / 180.0;
  sim->move_part_about_origin(dx_m, dy_m, dth_rad);
  sim->advance(0.001);
  fit::Pose2 pose;
  pose.theta_rad = dth_rad;
  const Vec2 t = ref.pose_xy_m - ref.pose_xy_m.rotated(dth_rad) + Vec2{dx_m, dy_m};
  pose.x_m = t.x;
  pose.y_m = t.y;
  const Part truth = sim->true_part();
  std::vector<Vec2> plain;  // the moved outline without the bump
  for (const Vec2& v : ref.outline_m) plain.push_back(pose.apply(v));

  const tracker::ReplayOptions ro = contact_options(p, o.arm);
  const tracker::ReplayPlan plan = tracker::plan_replay(moved(trace.points, pose), kin, ro, 0.001);
  ASSERT_TRUE(tr.start_replay(&plan));
  const TraceRun replay = run_lockstep(*sim, tr, 120.0);
  ASSERT_EQ(replay.fault, tracker::FaultCode::kNone);
  ASSERT_TRUE(replay.closed);

  // The bump as read: the largest standing out of the plain outline near its peak.
  const Vec2 peak_m =
      pose.apply(ref.pose_xy_m + (a + u * kCentre_m + out * kHeight_m).rotated(ref.pose_theta_rad));
  std::vector<Vec2> pts;
  double read_m = 0.0, off_bump_max_m = 0.0;
  for (const auto& pt : replay.points) {
    pts.push_back(pt.p_m);
    const double d = signed_distance(plain, pt.p_m);
    if ((pt.p_m - peak_m).norm() < kLength_m) {
      read_m = std::max(read_m, d);
    } else {
      off_bump_max_m =
          std::max(off_bump_max_m, std::fabs(signed_distance(truth.outline_m, pt.p_m)));
    }
  }
  const ContourScore sc = score_contour(truth, pts);
  std::printf(
      "l-bracket with a %.2f mm bump, moved (%+.0f, %+.0f) mm %+.0f deg: contact replay %.2f s "
      "(trace %.2f s), points %zu, rms %.3f mm, max off the bump %.3f mm, bump read %.3f mm\n",
      kHeight_m * 1e3, dx_m * 1e3, dy_m * 1e3, dth_rad * 180 / 3.14159265358979, replay.sim_time_s,
      trace.sim_time_s, pts.size(), sc.rms_m * 1e3, off_bump_max_m * 1e3, read_m * 1e3);
  EXPECT_LE(replay.sim_time_s, 0.5 * trace.sim_time_s);
  EXPECT_LE(sc.rms_m, 0.15e-3);
  EXPECT_NEAR(read_m, kHeight_m, 0.1e-3);
  // Away from the bump the recording errs most after corners, where the walk speeds up (0.23 to
  // 0.37 mm on the bench's sample parts); a bump recorded in the wrong place goes beyond this.
  EXPECT_LE(off_bump_max_m, 0.4e-3);
}

// The contour a searching trace (the daemon's default: no start point) records of square-60 with
// the sensor noise of these seeds starts with a misread normal (the first contact's force while
// it settled, 10 degrees off the edge's) and closes 3 mm before that point. Replayed where it
// was traced, the path once had a knot there (a corner arc about where the closing points'
// tangents met, beyond the first point), in which the planned normal turned a full circle; the
// force loop's set-point, a millimetre into the part along it, swung out and the contact was lost
// for good at the end of the replay (LOST_CONTACT after 0 bisections). Seeds 14 and 33 of the
// first 40 did that on every start time tried.
class SimContactReplaySearched : public ::testing::TestWithParam<std::uint64_t> {};

TEST_P(SimContactReplaySearched, InPlaceKeepsContactToTheEndAndCloses) {
  SimOptions o;
  o.part = sample_part("square-60");
  o.seed = GetParam();
  auto sim = make_sim_backend(o);
  activate(*sim);
  const tracker::Kinematics kin(o.arm);
  tracker::TrackerParams p;
  p.mode = tracker::Mode::kContinuous;
  tracker::Tracker tr(kin, p);
  tracker::TraceRequest req;
  req.search = true;
  ASSERT_TRUE(tr.start(req));
  const TraceRun trace = run_lockstep(*sim, tr, 240.0);
  ASSERT_TRUE(trace.closed);

  const tracker::ReplayOptions ro = contact_options(p, o.arm);
  const tracker::ReplayPlan plan = tracker::plan_replay(trace.points, kin, ro, 0.001);
  ASSERT_TRUE(tr.start_replay(&plan));
  double f_min_n = 1e9;
  const TickHook hook = [&](const tracker::TrackerOutput& out, double) {
    // Following, past the load at the start, up to the end of the path.
    if (out.phase == tracker::Phase::kReplay && out.replay_progress > 0.02 &&
        out.replay_progress < 1.0)
      f_min_n = std::min(f_min_n, out.f_corrected_n.norm());
  };
  const TraceRun replay = run_lockstep(*sim, tr, 60.0, 0.001, hook);
  std::printf("square-60 searched, seed %llu: replay %.2f s (trace %.2f s), |F| >= %.2f N\n",
              static_cast<unsigned long long>(GetParam()), replay.sim_time_s, trace.sim_time_s,
              f_min_n);
  for (const auto& m : replay.messages) std::printf("    %s\n", m.c_str());
  EXPECT_EQ(replay.fault, tracker::FaultCode::kNone);
  EXPECT_EQ(replay.phase, tracker::Phase::kDone);
  EXPECT_TRUE(replay.closed);
  EXPECT_GT(f_min_n, p.f_contact_min_n);
}

INSTANTIATE_TEST_SUITE_P(MisreadFirstNormal, SimContactReplaySearched,
                         ::testing::Values(std::uint64_t{14}, std::uint64_t{33}));

INSTANTIATE_TEST_SUITE_P(
    SampleParts, SimContactReplay,
    ::testing::Values(MoveCase{"square-60", 0.012, -0.008, 0.14},
                      MoveCase{"disc-40", -0.020, 0.015, -0.30},
                      MoveCase{"l-bracket", 0.006, 0.010, 0.26},
                      MoveCase{"square-60", 0.012, -0.008, 0.14, 1e-4, kPoseErrorRad},
                      MoveCase{"disc-40", -0.020, 0.015, -0.30, 1e-4, -kPoseErrorRad},
                      MoveCase{"l-bracket", 0.006, 0.010, 0.26, 1e-4, kPoseErrorRad}),
    case_name);

}  // namespace
}  // namespace contourd::sim
