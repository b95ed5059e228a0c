// plan_replay(): path geometry, time-law limits, closure, scaling and input checks.

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "contourd/tracker/replay.hpp"

namespace contourd::tracker {
namespace {

using ::testing::HasSubstr;

constexpr double kPi = 3.14159265358979323846;
constexpr double kPeriod_s = 0.001;

ContourPoint point(std::uint32_t seq, Vec2 p, Vec2 n_in) {
  ContourPoint c;
  c.seq = seq;
  c.t_s = 0.01 * seq;
  c.p_m = p;
  c.p_raw_m = p;
  c.n_in = n_in.normalized();
  return c;
}

/// A disc's outline traced counter-clockwise from `start_rad`; n_in points to the centre.
std::vector<ContourPoint> circle(Vec2 centre, double radius_m, int count, double start_rad = 0.0) {
  std::vector<ContourPoint> pts;
  for (int i = 0; i < count; ++i) {
    const double a = start_rad + 2 * kPi * i / count;
    const Vec2 u{std::cos(a), std::sin(a)};
    pts.push_back(point(static_cast<std::uint32_t>(100 + i), centre + u * radius_m, -u));
  }
  return pts;
}

/// A square's outline every 1 mm, with the tip rolling round each corner (normals turning
/// through 90 degrees at the corner point), as a tracer records it.
std::vector<ContourPoint> square(double half_m) {
  std::vector<ContourPoint> pts;
  const Vec2 corners[4] = {
      {-half_m, -half_m}, {half_m, -half_m}, {half_m, half_m}, {-half_m, half_m}};
  const Vec2 normals[4] = {{0, 1}, {-1, 0}, {0, -1}, {1, 0}};  // into the part, edge by edge
  std::uint32_t seq = 0;
  for (int e = 0; e < 4; ++e) {
    const Vec2 a = corners[e], b = corners[(e + 1) % 4];
    const int steps = static_cast<int>(std::lround((b - a).norm() / 0.001));
    for (int k = 0; k < steps; ++k)
      pts.push_back(point(seq++, a + (b - a) * (double(k) / steps), normals[e]));
    for (int k = 1; k < 9; ++k) {  // roll round corner b from this edge's normal to the next
      const double t = k / 9.0;
      const Vec2 n = (normals[e] * (1 - t) + normals[(e + 1) % 4] * t).normalized();
      pts.push_back(point(seq++, b, n));
    }
  }
  return pts;
}

double min_distance(Vec2 p, const std::vector<ContourPoint>& pts) {
  double best = 1e9;
  for (const auto& c : pts) best = std::min(best, (p - c.p_m).norm());
  return best;
}

/// Path-mode options whose joints are the links' (no deflection feed-forward).
ReplayOptions geometry_options() {
  ReplayOptions o;
  o.shaping.deflection_feed_forward = false;
  return o;
}

class Replay : public ::testing::Test {
 protected:
  Kinematics arm_{default_arm()};

  /// Every property a plan must have, for the given inputs. With the deflection feed-forward
  /// the joints are the motors', ahead of the links by the springs' bend; the geometry is
  /// checked on the links' joints, so these plans leave it off (FeedForward tests it).
  void check_plan(const ReplayPlan& plan, const std::vector<ContourPoint>& pts,
                  const ReplayOptions& o) {
    ASSERT_FALSE(o.mode == ReplayMode::kPath && o.shaping.deflection_feed_forward);
    ASSERT_GT(plan.q_rad.size(), 10U);
    ASSERT_EQ(plan.q_rad.size(), plan.p_tip_m.size());
    EXPECT_EQ(plan.period_s, kPeriod_s);
    EXPECT_EQ(plan.f_abort_n, o.f_abort_n);
    EXPECT_NEAR(plan.duration_s, kPeriod_s * double(plan.q_rad.size() - 1), 1e-9);
    // Closed: ends where it starts, at rest.
    EXPECT_LT((plan.p_tip_m.front() - plan.p_tip_m.back()).norm(), 1e-12);
    const double v_lim = o.speed_scale * o.max_speed_m_s;
    // Path mode: the whole tip acceleration within the tangential limit (which caps the
    // centripetal one too); joints mode: within max_accel_m_s2.
    const double a_lim =
        o.speed_scale * o.speed_scale *
        (o.mode == ReplayMode::kPath ? o.max_tangential_accel_m_s2 : o.max_accel_m_s2);
    const double d = o.tip_radius_m + o.normal_offset_m + o.clearance_m;
    double v_max = 0.0, a_max = 0.0, length_m = 0.0;
    for (std::size_t k = 0; k < plan.p_tip_m.size(); ++k) {
      const Vec2 p = plan.p_tip_m[k];
      // The joints put the tip there, at tracing height, probe vertical, inside the limits.
      const Vec3 fk = arm_.tip_position(plan.q_rad[k]);
      ASSERT_LT((fk.xy() - p).norm(), 1e-6) << "sample " << k;
      ASSERT_NEAR(fk.z, o.tracing_height_m, 1e-6);
      const Vec3 axis = arm_.tool_axis(plan.q_rad[k]);
      ASSERT_LT(std::hypot(axis.x, axis.y), 1e-6);
      ASSERT_TRUE(arm_.within_limits(plan.q_rad[k]));
      // Never nearer the part than the tip radius plus the offset (small smoothing allowance).
      ASSERT_GT(min_distance(p, pts), d - 0.1e-3) << "sample " << k;
      if (k + 1 < plan.p_tip_m.size()) {
        const double step = (plan.p_tip_m[k + 1] - p).norm();
        length_m += step;
        v_max = std::max(v_max, step / kPeriod_s);
        for (std::size_t j = 0; j < arm_.joint_count(); ++j) {
          EXPECT_LE(std::fabs(plan.q_rad[k + 1][j] - plan.q_rad[k][j]) / kPeriod_s,
                    arm_.spec().joints[j].velocity_limit_rad_s * 1.001);
        }
      }
      if (k > 0 && k + 1 < plan.p_tip_m.size()) {
        const Vec2 acc =
            (plan.p_tip_m[k + 1] - p * 2.0 + plan.p_tip_m[k - 1]) * (1.0 / (kPeriod_s * kPeriod_s));
        a_max = std::max(a_max, acc.norm());
      }
    }
    EXPECT_LE(v_max, v_lim * 1.01);
    EXPECT_LE(a_max, a_lim * 1.03);  // allowance for sampling the spline
    EXPECT_GT(v_max, 0.3 * v_lim);   // and it does move: not a degenerate crawl
    EXPECT_NEAR(length_m, plan.path_length_m, 0.01 * plan.path_length_m);
    // Every recorded point has the path passing at distance d from it.
    for (const auto& c : pts) {
      double best = 1e9;
      for (const Vec2& p : plan.p_tip_m) best = std::min(best, (p - c.p_m).norm());
      EXPECT_NEAR(best, d, 0.1e-3) << "point seq " << c.seq;
    }
    std::printf("plan: %zu samples, %.3f s, path %.1f mm, v_max %.3f m/s, a_max %.2f m/s^2\n",
                plan.q_rad.size(), plan.duration_s, plan.path_length_m * 1e3, v_max, a_max);
  }
};

// What a replay takes from the trace it replays, and what it leaves at the defaults.
TEST(ReplayOptionsFor, TakesTheTracesHeightJamForceAndForceBand) {
  TrackerParams t;
  t.tracing_height_m = 0.014;
  t.f_jam_n = 12.0;
  t.f_touch_n = 2.5;
  t.f_band_max_n = 4.0;
  t.f_contact_min_n = 0.6;
  t.step_m = 0.0015;
  const ReplayOptions o = replay_options_for(t, 0.003, ReplayMode::kContact);
  EXPECT_EQ(o.mode, ReplayMode::kContact);
  EXPECT_DOUBLE_EQ(o.tracing_height_m, 0.014);
  EXPECT_DOUBLE_EQ(o.tip_radius_m, 0.003);
  EXPECT_DOUBLE_EQ(o.f_abort_n, 12.0);
  EXPECT_DOUBLE_EQ(o.contact.process_force_n, 2.5);
  EXPECT_DOUBLE_EQ(o.contact.band_half_width_n, 1.5);
  EXPECT_DOUBLE_EQ(o.contact.f_contact_min_n, 0.6);
  EXPECT_DOUBLE_EQ(o.contact.point_spacing_m, 0.0015);
  const ReplayOptions defaults;
  EXPECT_DOUBLE_EQ(o.clearance_m, defaults.clearance_m);
  EXPECT_DOUBLE_EQ(o.free_accel_m_s2, defaults.free_accel_m_s2);
  EXPECT_EQ(replay_options_for(t, 0.003, ReplayMode::kPath).mode, ReplayMode::kPath);
}

TEST_F(Replay, ACirclePlanKeepsTheLimitsAndTheOffsetAndCloses) {
  const auto pts = circle({0.01, -0.02}, 0.030, 180);
  ReplayOptions o = geometry_options();
  const ReplayPlan plan = plan_replay(pts, arm_, o, kPeriod_s);
  check_plan(plan, pts, o);
  // Offset circle of radius 30 mm + tip radius + clearance, lightly smoothed.
  const double r_m = 0.030 + o.tip_radius_m + o.clearance_m;
  EXPECT_NEAR(plan.path_length_m, 2 * kPi * r_m, 0.002 * 2 * kPi * r_m);
}

TEST_F(Replay, ASquarePlanWithAToolOffsetKeepsTheLimitsAndTheOffsetAndCloses) {
  const auto pts = square(0.040);
  ReplayOptions o = geometry_options();
  o.normal_offset_m = 0.003;
  o.tracing_height_m = 0.015;
  o.max_speed_m_s = 0.15;
  const ReplayPlan plan = plan_replay(pts, arm_, o, kPeriod_s);
  check_plan(plan, pts, o);
}

TEST_F(Replay, ASmallCircleIsTracedNoFasterThanItsCurvatureAllows) {
  const auto pts = circle({0.0, 0.0}, 0.006, 60);
  ReplayOptions o = geometry_options();
  const ReplayPlan plan = plan_replay(pts, arm_, o, kPeriod_s);
  check_plan(plan, pts, o);
  const double radius_m = 0.006 + o.tip_radius_m + o.clearance_m;
  const double v_curve = std::sqrt(o.max_normal_accel_m_s2 * radius_m);  // 0.13 m/s < 0.25
  double v_max = 0.0;
  for (std::size_t k = 0; k + 1 < plan.p_tip_m.size(); ++k) {
    v_max = std::max(v_max, (plan.p_tip_m[k + 1] - plan.p_tip_m[k]).norm() / kPeriod_s);
  }
  EXPECT_LE(v_max, v_curve * 1.01);
  EXPECT_GT(v_max, 0.8 * v_curve);
}

TEST_F(Replay, NoisyRecordedPointsStillGiveASmoothPlan) {
  // 20 um position noise and 3 degrees of normal noise, as a real trace records them.
  std::mt19937 rng(42);
  std::normal_distribution<double> pos_m(0.0, 20e-6), angle_rad(0.0, 0.05);
  auto pts = circle({-0.02, 0.03}, 0.040, 250);
  for (auto& c : pts) {
    c.p_m += Vec2{pos_m(rng), pos_m(rng)};
    c.n_in = c.n_in.rotated(angle_rad(rng));
  }
  ReplayOptions o;
  const ReplayPlan plan = plan_replay(pts, arm_, o, kPeriod_s);
  double v_max = 0.0, a_max = 0.0;
  for (std::size_t k = 1; k + 1 < plan.p_tip_m.size(); ++k) {
    v_max = std::max(v_max, (plan.p_tip_m[k + 1] - plan.p_tip_m[k]).norm() / kPeriod_s);
    const Vec2 acc = (plan.p_tip_m[k + 1] - plan.p_tip_m[k] * 2.0 + plan.p_tip_m[k - 1]) *
                     (1.0 / (kPeriod_s * kPeriod_s));
    a_max = std::max(a_max, acc.norm());
    // The tip stays about a tip radius off the noisy points (0.1 mm of normal noise at 2 mm).
    ASSERT_GT(min_distance(plan.p_tip_m[k], pts), o.tip_radius_m - 0.25e-3);
  }
  std::printf("noisy circle: %.3f s, v_max %.3f m/s, a_max %.2f m/s^2\n", plan.duration_s, v_max,
              a_max);
  EXPECT_LE(v_max, o.max_speed_m_s * 1.01);
  EXPECT_LE(a_max, o.max_tangential_accel_m_s2 * 1.03);
  // The smoothing keeps the noise from forcing a crawl: most of the way at full speed.
  const double ideal_s = 2 * kPi * 0.042 / o.max_speed_m_s;
  EXPECT_LT(plan.duration_s, 2.0 * ideal_s);
}

TEST_F(Replay, ATraceThatClosesPastItsStartDoesNotDoubleBack) {
  // 180 points round the circle, then 4 more past the first one (2 degrees = 1 mm apart each).
  auto pts = circle({0.0, 0.0}, 0.030, 180);
  for (int i = 0; i < 4; ++i) {
    ContourPoint extra = pts[static_cast<std::size_t>(i + 1)];
    extra.seq = 1000 + static_cast<std::uint32_t>(i);
    pts.push_back(extra);
  }
  ReplayOptions o = geometry_options();
  const ReplayPlan plan = plan_replay(pts, arm_, o, kPeriod_s);
  check_plan(plan, pts, o);
  const double r_m = 0.030 + o.tip_radius_m + o.clearance_m;
  EXPECT_NEAR(plan.path_length_m, 2 * kPi * r_m, 0.002 * 2 * kPi * r_m);  // once round
}

TEST_F(Replay, DurationScalesInverselyWithTheSpeedScale) {
  const auto pts = square(0.030);
  ReplayOptions o = geometry_options();
  o.shaping.kind = ShaperKind::kNone;  // the shaper's own duration does not scale
  const double full_s = plan_replay(pts, arm_, o, kPeriod_s).duration_s;
  o.speed_scale = 0.5;
  const ReplayPlan half = plan_replay(pts, arm_, o, kPeriod_s);
  check_plan(half, pts, o);
  o.speed_scale = 0.25;
  const double quarter_s = plan_replay(pts, arm_, o, kPeriod_s).duration_s;
  EXPECT_NEAR(half.duration_s / full_s, 2.0, 0.02);
  EXPECT_NEAR(quarter_s / full_s, 4.0, 0.04);
  // The shaper (ZVD on the arm's two lowest link modes, 10 and 18 Hz at the default arm's
  // working pose) delays the end by about a period of each: between 0.1 and 0.2 s.
  o.speed_scale = 1.0;
  o.shaping.kind = ShaperKind::kZvd;
  const double shaped_s = plan_replay(pts, arm_, o, kPeriod_s).duration_s;
  EXPECT_GT(shaped_s - full_s, 0.1);
  EXPECT_LT(shaped_s - full_s, 0.2);
}

TEST_F(Replay, FeedForwardPutsTheMotorsAheadOnASpeedUpAndNotAtRest) {
  // The square's first side runs along +x from (-h, -h): the path starts by speeding up
  // along +x. The motors then lead the links' path along the travel by the springs' bend,
  // a / w^2 for a mode of w: between the default arm's lowest (about 10 Hz) and its highest
  // in-plane one (about 25 Hz); at rest at the start and the end, no lead at all.
  const auto pts = square(0.030);
  ReplayOptions o = geometry_options();
  const ReplayPlan links = plan_replay(pts, arm_, o, kPeriod_s);
  o.shaping.deflection_feed_forward = true;
  const ReplayPlan motors = plan_replay(pts, arm_, o, kPeriod_s);
  ASSERT_EQ(links.q_rad.size(), motors.q_rad.size());
  for (std::size_t j = 0; j < arm_.joint_count(); ++j) {
    EXPECT_EQ(links.q_rad.front()[j], motors.q_rad.front()[j]);
    EXPECT_EQ(links.q_rad.back()[j], motors.q_rad.back()[j]);
  }
  // 0.3 s in: past the shaper's ramp, speeding up at the tangential limit along the side.
  const std::size_t k = 60;
  const Vec2 a_tip = (links.p_tip_m[k + 1] - links.p_tip_m[k] * 2.0 + links.p_tip_m[k - 1]) *
                     (1.0 / (kPeriod_s * kPeriod_s));
  ASSERT_GT(a_tip.x, 0.5 * o.max_tangential_accel_m_s2);
  const Vec2 lead =
      arm_.tip_position(motors.q_rad[k]).xy() - arm_.tip_position(links.q_rad[k]).xy();
  const double w_low = 2 * kPi * 10.0, w_high = 2 * kPi * 25.0;
  EXPECT_GT(lead.x, a_tip.x / (w_high * w_high));
  EXPECT_LT(lead.x, a_tip.x / (w_low * w_low));
  EXPECT_LT(std::fabs(lead.y), 0.3 * lead.x);
}

TEST_F(Replay, StartsAtTheFirstPointsOffsetPosition) {
  const auto pts = circle({0.0, 0.05}, 0.025, 120, 1.0);
  ReplayOptions o;
  const ReplayPlan plan = plan_replay(pts, arm_, o, kPeriod_s);
  const Vec2 expected = pts[0].p_m - pts[0].n_in * (o.tip_radius_m + o.clearance_m);
  EXPECT_LT((plan.p_tip_m.front() - expected).norm(), 0.05e-3);
}

TEST_F(Replay, NamesTheSeqOfTheFirstUnreachablePoint) {
  // A circle that leaves the arm's reach around +x, traced from -x.
  const auto pts = circle({0.10, 0.0}, 0.20, 400, kPi);
  ReplayOptions o;
  // Independently: the first recorded point whose tip position IK cannot reach.
  std::uint32_t first_bad = 0;
  bool found = false;
  for (const auto& c : pts) {
    const Vec2 q = c.p_m - c.n_in * (o.tip_radius_m + o.clearance_m);
    JointVector out;
    if (!arm_.inverse({q.x, q.y, o.tracing_height_m}, arm_.spec().home_rad, out)) {
      first_bad = c.seq;
      found = true;
      break;
    }
  }
  ASSERT_TRUE(found);
  try {
    (void)plan_replay(pts, arm_, o, kPeriod_s);
    FAIL() << "expected std::invalid_argument";
  } catch (const std::invalid_argument& e) {
    const std::string msg = e.what();
    const auto at = msg.find("seq ");
    ASSERT_NE(at, std::string::npos) << msg;
    const long seq = std::strtol(msg.c_str() + at + 4, nullptr, 10);
    EXPECT_LE(std::labs(seq - static_cast<long>(first_bad)), 2) << msg;
  }
}

TEST_F(Replay, RejectsBadInputsWithClearMessages) {
  const auto pts = circle({0.0, 0.0}, 0.03, 90);
  const auto message = [&](const std::vector<ContourPoint>& p, ReplayOptions o,
                           double period_s = kPeriod_s) -> std::string {
    try {
      (void)plan_replay(p, arm_, o, period_s);
    } catch (const std::invalid_argument& e) {
      return e.what();
    }
    return "(no exception)";
  };
  ReplayOptions o;
  EXPECT_THAT(message({pts[0], pts[1]}, o), HasSubstr("at least 3"));
  for (double s : {0.0, -0.5, 1.5, double(NAN)}) {
    ReplayOptions bad = o;
    bad.speed_scale = s;
    EXPECT_THAT(message(pts, bad), HasSubstr("speed_scale")) << s;
  }
  ReplayOptions bad = o;
  bad.max_speed_m_s = 0.0;
  EXPECT_THAT(message(pts, bad), HasSubstr("max_speed_m_s"));
  bad = o;
  bad.max_accel_m_s2 = -1.0;
  EXPECT_THAT(message(pts, bad), HasSubstr("max_accel_m_s2"));
  bad = o;
  bad.max_accel_m_s2 = INFINITY;
  EXPECT_THAT(message(pts, bad), HasSubstr("max_accel_m_s2"));
  bad = o;
  bad.normal_offset_m = -0.001;
  EXPECT_THAT(message(pts, bad), HasSubstr("normal_offset_m"));
  bad = o;
  bad.clearance_m = -0.001;
  EXPECT_THAT(message(pts, bad), HasSubstr("clearance_m"));
  bad = o;
  bad.tip_radius_m = 0.0;
  EXPECT_THAT(message(pts, bad), HasSubstr("tip_radius_m"));
  bad = o;
  bad.tracing_height_m = NAN;
  EXPECT_THAT(message(pts, bad), HasSubstr("tracing_height_m"));
  EXPECT_THAT(message(pts, o, 0.0), HasSubstr("period_s"));
  auto no_normal = pts;
  no_normal[5].n_in = {0.0, 0.0};
  EXPECT_THAT(message(no_normal, o), HasSubstr("seq 105"));
  auto nan_point = pts;
  nan_point[7].p_m.x = NAN;
  EXPECT_THAT(message(nan_point, o), HasSubstr("seq 107"));
  const std::vector<ContourPoint> same(5, pts[0]);
  EXPECT_THAT(message(same, o), HasSubstr("3 distinct"));
}

// The tracker records no points while the probe rolls round a convex corner, nor while it is
// wedged in a concave one: the path must still keep the offset from the part there.
TEST_F(Replay, KeepsTheOffsetAtCornersWithoutRecordedPoints) {
  // An L-shaped outline (one concave corner at (0.02, 0.02)), CCW, traced with points every
  // 1 mm along the edges but none within 3 mm of any vertex.
  const Vec2 v[6] = {{-0.03, -0.03}, {0.03, -0.03}, {0.03, 0.02},
                     {0.02, 0.02},   {0.02, 0.03},  {-0.03, 0.03}};
  std::vector<ContourPoint> pts;
  std::uint32_t seq = 0;
  for (int e = 0; e < 6; ++e) {
    const Vec2 a = v[e], b = v[(e + 1) % 6];
    const Vec2 dir = (b - a).normalized();
    const Vec2 n_in = dir.perp_ccw();  // CCW outline: the inside is on the left
    const double len_m = (b - a).norm();
    for (double s_m = 0.003; s_m <= len_m - 0.003 + 1e-9; s_m += 0.001) {
      pts.push_back(point(seq++, a + dir * s_m, n_in));
    }
  }
  ReplayOptions o;
  const ReplayPlan plan = plan_replay(pts, arm_, o, kPeriod_s);
  const double d = o.tip_radius_m + o.normal_offset_m + o.clearance_m;
  double nearest_vertex_m = 1e9, nearest_point_m = 1e9;
  for (const Vec2& p : plan.p_tip_m) {
    for (const Vec2& c : v) nearest_vertex_m = std::min(nearest_vertex_m, (p - c).norm());
    nearest_point_m = std::min(nearest_point_m, min_distance(p, pts));
  }
  // Convex vertices: the chord between the sides' offset points would pass at d / sqrt(2).
  EXPECT_GT(nearest_vertex_m, d - 0.15e-3);
  // Concave corner: the two walls' offsets overlap; no node may sit inside either's disc.
  EXPECT_GT(nearest_point_m, d - 0.1e-3);
}

// --- speed planning (plan_speeds, force_limited_speed_m_s) ---

TEST(ReplaySpeeds, AStraightReachesTheLimitAndStartsAndEndsAtRest) {
  const double ds = 0.25e-3, v_lim = 0.2, a_lim = 0.8;
  const std::vector<double> kappa(4000, 0.0);  // 1 m of path
  const auto v = plan_speeds(kappa, ds, v_lim, a_lim);
  ASSERT_EQ(v.size(), kappa.size() + 1);
  EXPECT_EQ(v.front(), 0.0);
  EXPECT_EQ(v.back(), 0.0);
  EXPECT_NEAR(v[2000], v_lim, 1e-12);
  // From rest, v^2 = 2 a s: after 10 mm, sqrt(2 * 0.8 * 0.01) = 0.126 m/s.
  EXPECT_NEAR(v[40], std::sqrt(2 * a_lim * 0.010), 2e-3);
  EXPECT_NEAR(v[4000 - 40], std::sqrt(2 * a_lim * 0.010), 2e-3);
}

TEST(ReplaySpeeds, ATangentialLimitAboveTheCentripetalSpeedsUpStraightsNotCurves) {
  const double ds = 0.25e-3, v_lim = 0.2, a_n = 0.8, a_t = 1.2;
  // A straight from rest: v^2 = 2 a_t s (after 10 mm, 0.155 m/s instead of 0.126).
  const std::vector<double> straight(4000, 0.0);
  const auto v = plan_speeds(straight, ds, v_lim, a_n, nullptr, a_t);
  EXPECT_NEAR(v[40], std::sqrt(2 * a_t * 0.010), 2e-3);
  EXPECT_NEAR(v[4000 - 40], std::sqrt(2 * a_t * 0.010), 2e-3);
  // An arc keeps the centripetal cap; on it each step's tangential acceleration stays inside
  // the ellipse: a_t sqrt(1 - (v^2 kappa / a_n)^2).
  const double kappa = 40.0;
  const std::vector<double> arc(4000, kappa);
  const auto w = plan_speeds(arc, ds, v_lim, a_n, nullptr, a_t);
  EXPECT_NEAR(w[2000], std::sqrt(0.9 * a_n / kappa), 1e-9);
  for (std::size_t i = 1; i < w.size(); ++i) {
    const double v_hi = std::max(w[i], w[i - 1]);
    const double share = v_hi * v_hi * kappa / a_n;
    const double budget = a_t * std::sqrt(std::max(0.0, 1.0 - share * share));
    EXPECT_LE(std::fabs(w[i] * w[i] - w[i - 1] * w[i - 1]) / (2 * ds), budget * 1.0001) << i;
  }
  // Without the tangential limit (or at most the centripetal) nothing changes.
  EXPECT_EQ(plan_speeds(arc, ds, v_lim, a_n, nullptr, 0.0), plan_speeds(arc, ds, v_lim, a_n));
  EXPECT_EQ(plan_speeds(arc, ds, v_lim, a_n, nullptr, a_n), plan_speeds(arc, ds, v_lim, a_n));
}

TEST(ReplaySpeeds, ACurveIsCappedByTheCentripetalAndTheForceLimitedTerms) {
  const double ds = 0.25e-3, v_lim = 0.5, a_lim = 0.8;
  ContactOptions c;
  c.contact_stiffness_n_per_m = 20000.0;
  c.lag_s = 0.012;
  c.force_error_share = 0.5;
  c.band_half_width_n = 1.5;
  // kappa (v lag)^2 / 2 = share * half-width / k, solved for v by hand:
  const double kappa = 40.0;  // a 25 mm radius
  const double v_force = std::sqrt(2 * 0.75 / (20000.0 * kappa)) / 0.012;
  EXPECT_NEAR(force_limited_speed_m_s(kappa, c), v_force, 1e-12);
  EXPECT_TRUE(std::isinf(force_limited_speed_m_s(0.0, c)));
  const std::vector<double> arc(4000, kappa);
  const double v_centripetal = std::sqrt(0.9 * a_lim / kappa);
  const auto free_v = plan_speeds(arc, ds, v_lim, a_lim);
  EXPECT_NEAR(free_v[2000], v_centripetal, 1e-9);
  const auto contact_v = plan_speeds(arc, ds, v_lim, a_lim, &c);
  EXPECT_NEAR(contact_v[2000], std::min(v_centripetal, v_force), 1e-9);
  EXPECT_LT(v_force, v_centripetal);  // this case is force-limited
  // A tight turn in a straight: the speed falls to the turn's cap there and no faster than
  // a_lim allows before it (backward pass).
  std::vector<double> k(4000, 0.0);
  for (int i = 1990; i < 2010; ++i) k[i] = 1000.0;  // 1 mm radius
  const auto v = plan_speeds(k, ds, v_lim, a_lim, &c);
  EXPECT_LE(v[2000], std::sqrt(0.9 * a_lim / 1000.0) + 1e-12);
  for (std::size_t i = 1; i < v.size(); ++i) {
    EXPECT_LE(std::fabs(v[i] * v[i] - v[i - 1] * v[i - 1]), 2 * a_lim * ds * 1.0001) << i;
  }
}

// --- contact and joints plans ---

TEST_F(Replay, AContactPlanTouchesTheSurfaceWithNormalsIntoThePartAndStartsBesideIt) {
  const Vec2 centre{0.01, -0.02};
  const double r_m = 0.030;
  for (const bool ccw : {true, false}) {
    auto pts = circle(centre, r_m, 180);
    if (!ccw) std::reverse(pts.begin(), pts.end());
    ReplayOptions o;
    o.mode = ReplayMode::kContact;
    const ReplayPlan plan = plan_replay(pts, arm_, o, kPeriod_s);
    EXPECT_EQ(plan.mode, ReplayMode::kContact);
    EXPECT_EQ(plan.contact.direction, ccw ? Direction::kCcw : Direction::kCw);
    ASSERT_EQ(plan.n_in.size(), plan.p_tip_m.size());
    ASSERT_EQ(plan.v_m_s.size(), plan.p_tip_m.size());
    EXPECT_GT(plan.contact.contact_stiffness_n_per_m, 0.0);
    double v_max = 0.0;
    for (std::size_t k = 0; k < plan.p_tip_m.size(); ++k) {
      const Vec2 p = plan.p_tip_m[k];
      // No clearance in contact: the tip centre one tip radius outside the surface.
      ASSERT_NEAR((p - centre).norm(), r_m + o.tip_radius_m, 0.02e-3) << k;
      const Vec2 to_centre = (centre - p).normalized();
      ASSERT_GT(plan.n_in[k].dot(to_centre), 0.999) << k;
      v_max = std::max(v_max, plan.v_m_s[k]);
    }
    // Capped by the force-limited term of this curvature (below the contact speed limit).
    const double kappa = 1.0 / (r_m + o.tip_radius_m);
    EXPECT_LE(v_max, force_limited_speed_m_s(kappa, plan.contact) * 1.01);
    EXPECT_LE(v_max, o.contact.max_speed_m_s);
    // The descent: standoff outside the first sample, along its normal.
    EXPECT_NEAR((plan.descend_m - centre).norm(),
                r_m + o.tip_radius_m + o.contact.approach_standoff_m, 0.05e-3);
  }
}

TEST_F(Replay, AJointsPlanFollowsTheRecordedJointsFromFirstToLast) {
  auto pts = circle({0.0, 0.0}, 0.030, 120);
  JointVector q = arm_.spec().home_rad;
  for (auto& c : pts) {  // joints that put the tip at each recorded point
    ASSERT_TRUE(arm_.inverse({c.p_m.x, c.p_m.y, 0.010}, q, c.q_rad));
    q = c.q_rad;
  }
  ReplayOptions o;
  o.mode = ReplayMode::kJoints;
  const ReplayPlan plan = plan_replay(pts, arm_, o, kPeriod_s);
  EXPECT_EQ(plan.mode, ReplayMode::kJoints);
  for (std::size_t j = 0; j < arm_.joint_count(); ++j) {
    EXPECT_NEAR(plan.q_rad.front()[j], pts.front().q_rad[j], 1e-12);
    EXPECT_NEAR(plan.q_rad.back()[j], pts.back().q_rad[j], 1e-12);
  }
  for (std::size_t k = 0; k < plan.p_tip_m.size(); ++k) {
    ASSERT_LT(min_distance(plan.p_tip_m[k], pts), 1.0e-3) << k;  // between recorded points
  }
  EXPECT_NEAR(plan.path_length_m, 2 * kPi * 0.030 * (119.0 / 120.0), 0.5e-3);
}

/// Total turning of the planned inward normal over a contact plan, rad.
double normal_turning_rad(const ReplayPlan& plan) {
  double sum = 0.0;
  for (std::size_t k = 0; k + 1 < plan.n_in.size(); ++k)
    sum += std::fabs(
        std::atan2(plan.n_in[k].cross(plan.n_in[k + 1]), plan.n_in[k].dot(plan.n_in[k + 1])));
  return sum;
}

TEST_F(Replay, AContactPlanDoesNotLoopWhereAMisreadFirstNormalMeetsTheTracesEnd) {
  // A 60 mm square traced clockwise from the middle of its left edge, as a trace of the
  // simulated square-60 recorded it (seed 14): the first point, taken while the force settled,
  // has its normal 10 degrees off and the next one follows 3 mm later; the trace closes 3 mm
  // before the start. The closing pair's normals differ by more than a corner's threshold and
  // their offsets spread, though the edge is straight. A corner arc about where their tangent
  // lines meet (beyond the first point) made the path double back there: a knot in which the
  // normal turned a full circle and the force loop's set-point, pressed a millimetre into the
  // part along it, swung out of contact at the end of the replay.
  const double h = 0.030;
  std::vector<ContourPoint> pts;
  std::uint32_t seq = 0;
  // The first two points and the last as recorded (mm, the normal's angle from +x in rad).
  const auto recorded = [&](double x_mm, double y_mm, double n_rad) {
    pts.push_back(point(seq++, Vec2{x_mm, y_mm} * 1e-3, Vec2{1, 0}.rotated(n_rad)));
  };
  recorded(-30.077, -0.357, -0.181);
  recorded(-29.955, 2.596, 0.276);
  const Vec2 corners[4] = {{-h, h}, {h, h}, {h, -h}, {-h, -h}};
  const Vec2 normals[4] = {{1, 0}, {0, -1}, {-1, 0}, {0, 1}};  // into the part, edge by edge
  Vec2 from{-h, 3.6e-3};
  for (int e = 0; e < 4; ++e) {
    const Vec2 b = corners[e];
    const int steps = static_cast<int>(std::lround((b - from).norm() / 0.001));
    for (int k = 0; k < steps; ++k)
      pts.push_back(point(seq++, from + (b - from) * (double(k) / steps), normals[e]));
    for (int k = 1; k < 9; ++k) {
      const double t = k / 9.0;
      pts.push_back(point(seq++, b, (normals[e] * (1 - t) + normals[(e + 1) % 4] * t)));
    }
    from = b;
  }
  for (int k = 0; k < 26; ++k) pts.push_back(point(seq++, {-h, -h + 0.001 * k}, {1, 0}));
  recorded(-29.903, -3.350, -0.0056);
  ReplayOptions o;
  o.mode = ReplayMode::kContact;
  const ReplayPlan plan = plan_replay(pts, arm_, o, kPeriod_s);
  // Once round: the normal turns through one full circle (and the misread normals' wiggle, half
  // a radian), not two.
  const double turning_rad = normal_turning_rad(plan);
  EXPECT_GT(turning_rad, 2 * kPi - 0.01);
  EXPECT_LT(turning_rad, 2 * kPi + 1.0);
}

TEST_F(Replay, RefusesAContactForceBandBelowTheContactThreshold) {
  ReplayOptions o;
  o.mode = ReplayMode::kContact;
  o.contact.process_force_n = 1.5;
  o.contact.band_half_width_n = 1.2;
  try {
    (void)plan_replay(circle({0, 0}, 0.03, 90), arm_, o, kPeriod_s);
    FAIL() << "expected std::invalid_argument";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("lower edge"));
    EXPECT_THAT(e.what(), HasSubstr("raise the process force"));
  }
}

}  // namespace
}  // namespace contourd::tracker
