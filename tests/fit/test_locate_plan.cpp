#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <random>
#include <stdexcept>
#include <vector>

#include "contourd/fit/locate_plan.hpp"
#include "fit_sim.hpp"

namespace contourd::fit {
namespace {

using testing::deg;
using testing::rad;
using V = LocateResult::Verdict;

struct Figures {
  double worst_xy_m = 0.0, worst_theta_rad = 0.0;
  double worst_normalised = 0.0;  // largest error over the reported sigma, any component
  int most_touches = 0, located = 0, runs = 0;
};

// Truth within +-30 mm and +-20 degrees of the reference; the expected pose (`near`) off the
// truth by up to 5 mm and 5 degrees, as a rough placement given with --near would be.
Figures locate_many(const Outline& ref, int runs, unsigned seed0, double noise_m,
                    bool theta_determined = true) {
  Figures fig;
  std::mt19937 rng(seed0);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int k = 0; k < runs; ++k) {
    const Pose2 truth{0.030 * u(rng), 0.030 * u(rng), rad(20.0) * u(rng)};
    LocateOptions o;
    o.near = {truth.x_m + 0.005 * u(rng), truth.y_m + 0.005 * u(rng),
              truth.theta_rad + rad(5.0) * u(rng)};
    o.near_sigma_xy_m = 0.005;
    o.near_sigma_theta_rad = rad(5.0);
    const auto run = testing::run_locate(ref, truth, o, noise_m, seed0 + 1000u * k);
    ++fig.runs;
    EXPECT_FALSE(run.started_inside) << "run " << k;
    EXPECT_EQ(run.result.verdict, V::kLocated) << "run " << k;
    if (run.result.verdict != V::kLocated) continue;
    ++fig.located;
    const Pose2& p = run.result.fit.pose;
    double exy;
    if (theta_determined) {
      exy = std::hypot(p.x_m - truth.x_m, p.y_m - truth.y_m);
      fig.worst_theta_rad =
          std::max(fig.worst_theta_rad, std::abs(wrap_angle_rad(p.theta_rad - truth.theta_rad)));
    } else {
      exy = (p.apply(ref.centroid_m()) - truth.apply(ref.centroid_m())).norm();
    }
    fig.worst_xy_m = std::max(fig.worst_xy_m, exy);
    if (theta_determined) {
      const FitResult& r = run.result.fit;
      fig.worst_normalised =
          std::max({fig.worst_normalised, std::abs(p.x_m - truth.x_m) / r.sigma_x_m,
                    std::abs(p.y_m - truth.y_m) / r.sigma_y_m,
                    std::abs(wrap_angle_rad(p.theta_rad - truth.theta_rad)) / r.sigma_theta_rad});
    }
    fig.most_touches = std::max(fig.most_touches, run.touches);
  }
  return fig;
}

void report(const char* what, const Figures& f) {
  std::printf(
      "[figures] %s: %d/%d located, worst error %.4f mm %.4f deg (%.1f sigma), at most %d "
      "touches\n",
      what, f.located, f.runs, f.worst_xy_m * 1e3, deg(f.worst_theta_rad), f.worst_normalised,
      f.most_touches);
}

TEST(LocatePlanner, LocatesARectangleWithinTheTargetInAtMostEightTouches) {
  const Figures f =
      locate_many(Outline(testing::rectangle(0.060, 0.040, {0.005, 0.0})), 40, 11, 10e-6);
  report("rectangle 60x40", f);
  EXPECT_EQ(f.located, f.runs);
  EXPECT_LT(f.worst_xy_m, 5e-5);
  EXPECT_LT(f.worst_theta_rad, rad(0.05));
  EXPECT_LE(f.most_touches, 8);
}

TEST(LocatePlanner, LocatesAnLBracketWithinTheTarget) {
  const Figures f = locate_many(Outline(testing::l_bracket()), 40, 21, 10e-6);
  report("L bracket", f);
  EXPECT_EQ(f.located, f.runs);
  EXPECT_LT(f.worst_xy_m, 5e-5);
  EXPECT_LT(f.worst_theta_rad, rad(0.05));
  EXPECT_LE(f.most_touches, 8);
}

TEST(LocatePlanner, LocatesAnAsymmetricShapeWithinTheTarget) {
  const Figures f = locate_many(Outline(testing::asymmetric()), 40, 31, 10e-6);
  report("asymmetric pentagon", f);
  EXPECT_EQ(f.located, f.runs);
  EXPECT_LT(f.worst_xy_m, 5e-5);
  EXPECT_LT(f.worst_theta_rad, rad(0.05));
  EXPECT_LE(f.most_touches, 8);
}

// With the touch scatter as large as the prior sigma the reported sigma is what the errors
// show: the stop at sigma <= 0.03 mm / 0.03 deg then leaves errors up to about twice that.
TEST(LocatePlanner, TheReportedSigmaHoldsWhenTheScatterIsThePrior) {
  const Figures f = locate_many(Outline(testing::asymmetric()), 60, 51, 20e-6);
  report("asymmetric pentagon, 20 um scatter", f);
  EXPECT_EQ(f.located, f.runs);
  EXPECT_LT(f.worst_normalised, 3.5);
  EXPECT_LT(f.worst_xy_m, 1e-4);
  EXPECT_LT(f.worst_theta_rad, rad(0.1));
}

// With only the default rough placement (identity, 30 mm / 20 degrees) a touch may miss a part
// moved by up to 30 mm and 20 degrees; then the verdict says so (the daemon traces instead). What
// is located is right.
TEST(LocatePlanner, AFarMovedPartIsLocatedRightOrMissedNeverWrong) {
  const Outline ref(testing::rectangle(0.060, 0.040, {0.005, 0.0}));
  std::mt19937 rng(61);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  int located = 0, missed = 0, most = 0;
  double worst_m = 0.0, worst_rad = 0.0;
  for (int k = 0; k < 30; ++k) {
    const Pose2 truth{0.030 * u(rng), 0.030 * u(rng), rad(20.0) * u(rng)};
    const auto run = testing::run_locate(ref, truth, LocateOptions{}, 10e-6, 61u + k);
    EXPECT_FALSE(run.started_inside) << "run " << k;
    if (run.result.verdict == V::kMissed) {
      ++missed;
      continue;
    }
    ASSERT_EQ(run.result.verdict, V::kLocated) << "run " << k;
    ++located;
    // The rectangle's half turn is an equal answer; the nearest to identity is taken.
    Pose2 p = run.result.fit.pose;
    if (std::abs(wrap_angle_rad(p.theta_rad - truth.theta_rad)) > rad(90.0)) {
      ASSERT_FALSE(run.result.alternatives.empty());
      p = run.result.alternatives.front();
    }
    worst_m = std::max(worst_m, std::hypot(p.x_m - truth.x_m, p.y_m - truth.y_m));
    worst_rad = std::max(worst_rad, std::abs(wrap_angle_rad(p.theta_rad - truth.theta_rad)));
    most = std::max(most, run.touches);
  }
  std::printf(
      "[figures] near = identity, truth within 30 mm / 20 deg: %d located (worst %.4f mm "
      "%.4f deg, at most %d touches), %d missed\n",
      located, worst_m * 1e3, deg(worst_rad), most, missed);
  EXPECT_LT(worst_m, 5e-5);
  EXPECT_LT(worst_rad, rad(0.05));
  EXPECT_LE(most, 8);
  EXPECT_GT(located, 0);
}

TEST(LocatePlanner, LocatesADiscWithItsRotationUndetermined) {
  const Outline ref(testing::disc(0.020, 180, {0.004, -0.003}));
  const Figures f = locate_many(ref, 20, 41, 15e-6, false);
  report("disc 40 mm", f);
  EXPECT_EQ(f.located, f.runs);
  EXPECT_LT(f.worst_xy_m, 5e-5);
  EXPECT_LE(f.most_touches, 8);
  LocateOptions o;
  const auto run = testing::run_locate(ref, Pose2{0.003, -0.002, rad(40.0)}, o, 15e-6, 7);
  ASSERT_EQ(run.result.verdict, V::kLocated);
  EXPECT_FALSE(run.result.fit.determined[2]);
  EXPECT_TRUE(run.result.fit.determined[0] && run.result.fit.determined[1]);
  EXPECT_EQ(run.result.fit.pose.theta_rad, o.near.theta_rad);
  EXPECT_TRUE(run.result.alternatives.empty());
}

TEST(LocatePlanner, ASquareTakesTheNearestOfItsQuarterTurnsAndListsTheOthers) {
  const Outline ref(testing::rectangle(0.050, 0.050, {0.010, 0.0}));
  // Turned by 62 degrees: the quarter turn nearest the expected pose (0) is -28 degrees.
  const Pose2 truth{0.006, -0.004, rad(62.0)};
  LocateOptions o;
  o.near_sigma_xy_m = 0.010;
  const auto run = testing::run_locate(ref, truth, o, 10e-6, 3);
  ASSERT_EQ(run.result.verdict, V::kLocated);
  const Pose2& p = run.result.fit.pose;
  EXPECT_NEAR(deg(p.theta_rad), 62.0 - 90.0, 0.05);
  ASSERT_EQ(run.result.alternatives.size(), 3u);
  std::vector<double> alt;
  for (const Pose2& a : run.result.alternatives) alt.push_back(deg(a.theta_rad));
  EXPECT_NEAR(alt[0], 62.0, 0.05);  // the next nearest to 0
  // Each alternative carries the reference onto the same placed square.
  const Outline placed = ref.transformed(truth);
  for (const Pose2& a : run.result.alternatives) {
    for (const Vec2 q : ref.points())
      EXPECT_LT(std::abs(placed.closest(a.apply(q)).distance_m), 1e-4);
  }
}

TEST(LocatePlanner, RefusesADifferentPartAndNamesTheWorstTouch) {
  const Outline ref(testing::rectangle(0.060, 0.040));
  const Outline other(testing::rectangle(0.060, 0.045));
  testing::TouchSim sim{other.transformed(Pose2{0.004, 0.003, rad(5.0)}), 0.002, 10e-6,
                        std::mt19937(2)};
  LocateOptions o;
  o.near_sigma_xy_m = 0.010;
  LocatePlanner planner(ref, o);
  int n = 0;
  while (auto t = planner.next()) {
    Vec2 c;
    const bool found = sim.touch(*t, &c);
    planner.add(found, c);
    ASSERT_LE(++n, 8);
  }
  const LocateResult& r = planner.result();
  ASSERT_EQ(r.verdict, V::kNotThisPart);
  ASSERT_LT(r.worst_touch, r.fit.residuals_m.size());
  EXPECT_GT(std::abs(r.fit.residuals_m[r.worst_touch]), o.residual_max_m);
  for (const double res : r.fit.residuals_m) {
    EXPECT_LE(std::abs(res), std::abs(r.fit.residuals_m[r.worst_touch]));
  }
  std::printf(
      "[figures] 60x45 against 60x40: refused after %d touches, rms %.3f mm, worst touch %zu "
      "%.3f mm\n",
      n, r.fit.rms_m * 1e3, r.worst_touch + 1, r.fit.residuals_m[r.worst_touch] * 1e3);
}

TEST(LocatePlanner, StopsEarlyOnceTheSigmaIsReached) {
  const Outline ref(testing::rectangle(0.060, 0.040));
  const Pose2 truth{0.010, -0.008, rad(7.0)};
  LocateOptions tight;
  tight.near = {0.012, -0.006, rad(5.0)};
  tight.near_sigma_xy_m = 0.005;
  tight.min_gain = 0.0;  // only the sigma bound or the limit stop it
  // Tighter than the default, so the bound and not the two redundant touches stops it.
  tight.sigma_xy_max_m = 1.5e-5;
  tight.sigma_theta_max_rad = rad(0.015);
  LocateOptions loose = tight;
  loose.sigma_xy_max_m = 1e-4;
  loose.sigma_theta_max_rad = rad(0.1);
  const auto a = testing::run_locate(ref, truth, tight, 10e-6, 4);
  const auto b = testing::run_locate(ref, truth, loose, 10e-6, 4);
  ASSERT_EQ(a.result.verdict, V::kLocated);
  ASSERT_EQ(b.result.verdict, V::kLocated);
  EXPECT_LT(b.touches, a.touches);
  EXPECT_LE(b.result.fit.sigma_x_m, loose.sigma_xy_max_m);
  EXPECT_LE(b.result.fit.sigma_y_m, loose.sigma_xy_max_m);
  EXPECT_LE(b.result.fit.sigma_theta_rad, loose.sigma_theta_max_rad);
  std::printf(
      "[figures] sigma bound 0.1 mm/0.1 deg: %d touches; 0.015 mm/0.015 deg: %d touches "
      "(sigma %.4f mm %.4f deg)\n",
      b.touches, a.touches, std::max(a.result.fit.sigma_x_m, a.result.fit.sigma_y_m) * 1e3,
      deg(a.result.fit.sigma_theta_rad));
}

TEST(LocatePlanner, APartThatIsNotThereIsAMiss) {
  const Outline ref(testing::rectangle(0.060, 0.040));
  LocateOptions o;
  o.near_sigma_xy_m = 0.005;
  const auto run = testing::run_locate(ref, Pose2{0.200, 0.0, 0.0}, o, 10e-6, 1);
  EXPECT_EQ(run.result.verdict, V::kMissed);
  EXPECT_EQ(run.touches, 1);
}

TEST(LocatePlanner, FirstTouchesStartOutsideAndPointIntoThePart) {
  const Outline ref(testing::l_bracket());
  LocateOptions o;
  LocatePlanner planner(ref, o);
  const auto t = planner.next();
  ASSERT_TRUE(t.has_value());
  EXPECT_FALSE(ref.contains(t->start_m));
  EXPECT_NEAR(t->direction.norm(), 1.0, 1e-12);
  EXPECT_NEAR((t->expected_m - ref.at(t->s_m)).norm(), 0.0, 1e-12);
  EXPECT_GT(t->travel_max_m, (t->start_m - t->expected_m).norm());
  // Asking again without a result is the same touch.
  EXPECT_EQ(planner.next()->s_m, t->s_m);
}

TEST(LocatePlanner, BadOptionsAreRefusedByName) {
  const Outline ref(testing::rectangle(0.060, 0.040));
  LocateOptions o;
  o.touches_max = 2;
  EXPECT_THROW(LocatePlanner(ref, o), std::invalid_argument);
  o = {};
  o.sigma_xy_max_m = -1.0;
  try {
    LocatePlanner p(ref, o);
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("sigma_xy_max_m"), std::string::npos);
  }
}

}  // namespace
}  // namespace contourd::fit

namespace contourd::fit {

TEST(LocatePlanner, ASquareTakesTheQuarterTurnNearestTheExpectedPose) {
  // A traced square: its corners cut a little (skipped points), unequally, so its quarter-turn
  // symmetry is only approximate; the answer must still be the turn nearest `near`.
  std::vector<Vec2> pts;
  const double h = 0.030;
  const double cut[4] = {0.0008, 0.0012, 0.0005, 0.0015};
  const Vec2 corners[4] = {{-h, -h}, {h, -h}, {h, h}, {-h, h}};
  for (int i = 0; i < 4; ++i) {
    const Vec2 a = corners[i], b = corners[(i + 1) % 4];
    const Vec2 d = (b - a).normalized();
    pts.push_back(a + d * cut[i]);
    pts.push_back(b - d * cut[(i + 1) % 4]);
  }
  const Outline ref(pts);
  int wrong = 0;
  for (int k = 0; k < 12; ++k) {
    const double th = rad(-20.0 + 40.0 * k / 11.0);
    const Pose2 truth{0.004 * (k % 3) - 0.004, 0.003 * (k % 4) - 0.004, th};
    const auto run = testing::run_locate(ref, truth, LocateOptions{}, 10e-6, 300u + k);
    if (run.result.verdict != V::kLocated) continue;
    const double e = std::abs(wrap_angle_rad(run.result.fit.pose.theta_rad - th));
    if (e > rad(1.0)) ++wrong;
    EXPECT_LT(e, rad(0.1)) << "run " << k << ": " << deg(run.result.fit.pose.theta_rad)
                           << " deg for " << deg(th);
    EXPECT_EQ(run.result.alternatives.size(), 3U) << "run " << k;
  }
  EXPECT_EQ(wrong, 0);
}

TEST(LocatePlanner, ATracedDiscOf96FacetsWithNoiseLeavesItsRotationUndetermined) {
  std::mt19937 rng(3);
  std::normal_distribution<double> noise(0.0, 20e-6);
  std::vector<Vec2> pts;
  // The 96-gon's facets, sampled every 0.5 mm as a trace records them.
  const auto poly = testing::disc(0.040, 96, {0.010, -0.005});
  for (std::size_t i = 0; i < poly.size(); ++i) {
    const Vec2 a = poly[i], b = poly[(i + 1) % poly.size()];
    const int m = static_cast<int>((b - a).norm() / 5e-4);
    for (int j = 0; j < m; ++j) {
      const Vec2 p = a + (b - a) * (static_cast<double>(j) / m);
      pts.push_back(p + (p - Vec2{0.010, -0.005}).normalized() * noise(rng));
    }
  }
  const auto det = outline_determined(Outline(pts));
  EXPECT_TRUE(det[0] && det[1]);
  EXPECT_FALSE(det[2]);
}

// The sample square moved by +30, -20 mm and +20 degrees with only the default placement
// (identity, 30 mm / 20 degrees): once three touches fit the pose, the further touches start
// where the fit says, not as far out as the rough placement would have them (150-200 mm, out of
// the arm's reach), and every start and line lies on the reachable table.
TEST(LocatePlanner, AfterThreeTouchesTheStartsFollowTheFitAndStayWithinReach) {
  const Outline ref(testing::rectangle(0.060, 0.060));
  const Pose2 truth{0.030, -0.020, rad(20.0)};
  const auto on_table = [](Vec2 p) { return std::abs(p.x) <= 0.200 && std::abs(p.y) <= 0.200; };
  const LocateOptions o;
  double farthest_m = 0.0;
  for (unsigned seed = 1; seed <= 10; ++seed) {
    testing::TouchSim sim{ref.transformed(truth), o.tip_radius_m, 10e-6, std::mt19937(seed)};
    LocatePlanner planner(ref, o);
    planner.set_reachable(on_table);
    int touches = 0;
    while (auto t = planner.next()) {
      ASSERT_LE(++touches, o.touches_max);
      EXPECT_TRUE(on_table(t->start_m)) << "seed " << seed << " touch " << touches;
      EXPECT_TRUE(on_table(t->start_m + t->direction * t->travel_max_m))
          << "seed " << seed << " touch " << touches;
      EXPECT_FALSE(sim.truth.contains(t->start_m)) << "seed " << seed << " touch " << touches;
      const int contacts = static_cast<int>(planner.contacts().size());
      Vec2 c;
      const bool found = sim.touch(*t, &c);
      if (contacts >= 3) {
        // The fit through the touches so far, at the expected contact: its sigma in position
        // (a turn about the table origin moves a point by theta times its distance), plus the
        // floor the planner keeps under a fit not yet confirmed by a redundant touch (2 mm and
        // 1 degree about the centroid).
        const FitResult& f = planner.result().fit;
        const double sigma_m = std::hypot(f.sigma_x_m, f.sigma_y_m) +
                               f.sigma_theta_rad * t->expected_m.norm() + 0.002 + rad(1.0) * 0.045;
        const double from_m = (t->start_m - t->expected_m).norm();
        farthest_m = std::max(farthest_m, from_m);
        EXPECT_LE(from_m, o.standoff_m + o.tip_radius_m + 4.0 * sigma_m)
            << "seed " << seed << " touch " << touches;
        ASSERT_TRUE(found) << "seed " << seed << " touch " << touches;
        EXPECT_LE((c - t->expected_m).norm(), o.tip_radius_m + 4.0 * sigma_m)
            << "seed " << seed << " touch " << touches;
      }
      planner.add(found, c);
    }
    const LocateResult& r = planner.result();
    ASSERT_EQ(r.verdict, V::kLocated) << "seed " << seed;
    EXPECT_EQ(r.unreachable, 0) << "seed " << seed;
    // The square's quarter turns fit alike: compare modulo 90 degrees about its centre.
    const Pose2 p = r.fit.pose;
    const double dth = wrap_angle_rad(p.theta_rad - truth.theta_rad);
    const double quarter = rad(90.0) * std::round(dth / rad(90.0));
    EXPECT_LT(std::abs(dth - quarter), rad(0.1)) << "seed " << seed;
    EXPECT_LT((p.apply({0.0, 0.0}) - truth.apply({0.0, 0.0})).norm(), 1e-4) << "seed " << seed;
  }
  std::printf(
      "[figures] square +30, -20 mm, +20 deg: touches after the fit start at most %.1f mm "
      "from the expected contact\n",
      farthest_m * 1e3);
}

// Where the arm cannot reach (here beyond x = 60 mm, across the moved square's right-hand
// edges), a touch whose start, line or way there would go is replaced by another; none is
// planned there, and the part is still located from the edges within reach.
TEST(LocatePlanner, ATouchOutOfReachIsReplacedNeverPlanned) {
  const Outline ref(testing::rectangle(0.060, 0.060));
  const Pose2 truth{0.030, -0.020, rad(20.0)};
  const auto reachable = [](Vec2 p) {
    return p.x <= 0.060 && std::abs(p.x) <= 0.200 && std::abs(p.y) <= 0.200;
  };
  const LocateOptions o;
  int replaced = 0;
  for (unsigned seed = 1; seed <= 5; ++seed) {
    testing::TouchSim sim{ref.transformed(truth), o.tip_radius_m, 10e-6, std::mt19937(seed)};
    LocatePlanner planner(ref, o);
    planner.set_reachable(reachable);
    Vec2 at{-0.100, 0.0};  // where the tip stands before the first touch
    planner.set_position(at);
    int touches = 0;
    while (auto t = planner.next()) {
      ASSERT_LE(++touches, o.touches_max);
      for (int i = 0; i <= 50; ++i) {
        const double u = i / 50.0;
        EXPECT_TRUE(reachable(at + (t->start_m - at) * u)) << "seed " << seed << " way " << touches;
        EXPECT_TRUE(reachable(t->start_m + t->direction * (t->travel_max_m * u)))
            << "seed " << seed << " line " << touches;
      }
      Vec2 c;
      const bool found = sim.touch(*t, &c);
      planner.add(found, c);
      at = t->start_m;
      planner.set_position(at);
    }
    const LocateResult& r = planner.result();
    replaced += r.unreachable;
    ASSERT_EQ(r.verdict, V::kLocated) << "seed " << seed;
    const double dth = wrap_angle_rad(r.fit.pose.theta_rad - truth.theta_rad);
    EXPECT_LT(std::abs(dth - rad(90.0) * std::round(dth / rad(90.0))), rad(0.1));
  }
  EXPECT_GT(replaced, 0);  // the test asks for touches out of reach, else it proves nothing
}

}  // namespace contourd::fit
