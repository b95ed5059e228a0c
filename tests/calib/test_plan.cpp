// The calibration's touch plan on a plate like the shipped one (discs and a bar) with the
// default arm: every planned touch starts outside its solid at the standoff, runs in along the
// normal, is reachable, the touches of a solid are made together, and a low move between two of
// them keeps clear of every solid (checked here by sampling, not by the planner's own test).
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <stdexcept>
#include <vector>

#include "contourd/calib/plan.hpp"
#include "contourd/tracker/kinematics.hpp"

namespace {

using contourd::calib::clear_between;
using contourd::calib::plan_touches;
using contourd::calib::PlanOptions;
using contourd::calib::TouchPlan;
using contourd::calib::Vec2;
namespace tracker = contourd::tracker;

std::vector<Vec2> disc(Vec2 c, double r_m, int n = 256) {
  std::vector<Vec2> out;
  for (int i = 0; i < n; ++i) {
    const double th = 2.0 * std::numbers::pi * i / n;
    out.push_back(c + Vec2{std::cos(th), std::sin(th)} * r_m);
  }
  return out;
}

std::vector<Vec2> box(Vec2 c, double w_m, double h_m) {
  return {c + Vec2{-w_m / 2, -h_m / 2}, c + Vec2{w_m / 2, -h_m / 2}, c + Vec2{w_m / 2, h_m / 2},
          c + Vec2{-w_m / 2, h_m / 2}};
}

std::vector<std::vector<Vec2>> plate() {
  return {disc({0.095, 0.095}, 0.012), disc({-0.095, 0.095}, 0.012), disc({-0.095, -0.095}, 0.012),
          disc({0.095, -0.095}, 0.012), box({0.0, -0.125}, 0.120, 0.012)};
}

double segment_distance(Vec2 p, Vec2 a, Vec2 b) {
  const Vec2 d = b - a;
  const double t = std::clamp((p - a).dot(d) / d.dot(d), 0.0, 1.0);
  return (p - (a + d * t)).norm();
}

/// Distance of p from a polygon's boundary (unsigned), by its edges.
double boundary_distance(const std::vector<Vec2>& poly, Vec2 p) {
  double d = 1e9;
  for (std::size_t i = 0; i < poly.size(); ++i)
    d = std::min(d, segment_distance(p, poly[i], poly[(i + 1) % poly.size()]));
  return d;
}

bool inside_polygon(const std::vector<Vec2>& poly, Vec2 p) {
  bool in = false;
  for (std::size_t i = 0, j = poly.size() - 1; i < poly.size(); j = i++)
    if ((poly[i].y > p.y) != (poly[j].y > p.y) &&
        p.x < (poly[j].x - poly[i].x) * (p.y - poly[i].y) / (poly[j].y - poly[i].y) + poly[i].x)
      in = !in;
  return in;
}

class CalibPlan : public ::testing::Test {
 protected:
  tracker::Kinematics arm{tracker::default_arm()};
  std::vector<std::vector<Vec2>> solids = plate();
};

TEST_F(CalibPlan, EveryTouchStartsAtTheStandoffAndRunsInAlongTheNormal) {
  PlanOptions o;
  const TouchPlan plan = plan_touches(arm, solids, {0.0, 0.0}, o);
  const double r = arm.spec().tip_radius_m;
  ASSERT_EQ(plan.per_solid.size(), solids.size());
  std::size_t total = 0;
  for (std::size_t s = 0; s < 4; ++s) {
    EXPECT_GE(plan.per_solid[s], 6U) << "disc " << s;
    EXPECT_LE(plan.per_solid[s], o.directions_per_solid);
    total += plan.per_solid[s];
  }
  // The bar is touched along its long edges only: at most points_per_edge on each.
  EXPECT_GE(plan.per_solid[4], o.points_per_edge);
  EXPECT_LE(plan.per_solid[4], 2 * o.points_per_edge);
  total += plan.per_solid[4];
  EXPECT_EQ(plan.touches.size(), total);
  EXPECT_EQ(plan.touches.size() + plan.left_out.size(),
            4 * o.directions_per_solid + 2 * o.points_per_edge);

  for (const auto& t : plan.touches) {
    const auto& poly = solids[t.solid];
    EXPECT_NEAR(boundary_distance(poly, t.contact_m), 0.0, 1e-9);
    EXPECT_NEAR(t.normal.norm(), 1.0, 1e-9);
    EXPECT_NEAR(t.direction.dot(t.normal), -1.0, 1e-9);
    // Outward: a step along the normal leaves the solid, a step against it enters.
    EXPECT_FALSE(inside_polygon(poly, t.contact_m + t.normal * 1e-4));
    EXPECT_TRUE(inside_polygon(poly, t.contact_m - t.normal * 1e-4));
    // The tip surface starts the standoff away; the search reaches past the expected contact.
    EXPECT_NEAR(boundary_distance(poly, t.start_m), r + o.standoff_m, 1e-5);
    EXPECT_NEAR(t.travel_max_m, o.standoff_m + o.overtravel_m, 1e-12);
    EXPECT_LT(t.free_m, o.standoff_m);
    for (const auto& other : solids)
      EXPECT_GT(boundary_distance(other, t.start_m), r) << "start against a solid";
    // Reachable with the probe vertical at both ends of the line.
    tracker::JointVector q;
    EXPECT_TRUE(
        arm.inverse({t.start_m.x, t.start_m.y, o.tracing_height_m}, arm.spec().home_rad, q));
    const Vec2 at = t.contact_m + t.normal * r;
    EXPECT_TRUE(arm.inverse({at.x, at.y, o.tracing_height_m}, arm.spec().home_rad, q));
  }
  // Touches round a disc come from directions spread all round it.
  for (std::size_t s = 0; s < 4; ++s) {
    Vec2 sum;
    for (const auto& t : plan.touches)
      if (t.solid == s) sum += t.normal;
    EXPECT_LT(sum.norm(), static_cast<double>(plan.per_solid[s]) * 0.5) << "disc " << s;
  }
}

TEST_F(CalibPlan, SolidsAreTouchedOneAfterAnotherNearestFirstAndLowMovesKeepClear) {
  PlanOptions o;
  // Standing by the disc at (-95, -95) mm: it is touched first.
  const TouchPlan plan = plan_touches(arm, solids, {-0.070, -0.070}, o);
  ASSERT_FALSE(plan.touches.empty());
  EXPECT_EQ(plan.touches.front().solid, 2U);
  std::vector<bool> finished(solids.size(), false);
  std::size_t lows = 0;
  for (std::size_t i = 0; i < plan.touches.size(); ++i) {
    const auto& t = plan.touches[i];
    EXPECT_FALSE(finished[t.solid]) << "solid " << t.solid << " visited twice";
    if (i == 0 || plan.touches[i - 1].solid != t.solid) {
      if (i > 0) finished[plan.touches[i - 1].solid] = true;
      EXPECT_FALSE(t.low_from_previous) << "a low move between solids";
      continue;
    }
    if (!t.low_from_previous) continue;
    ++lows;
    const auto& prev = plan.touches[i - 1];
    const Vec2 a = prev.contact_m + prev.normal * (arm.spec().tip_radius_m + o.backoff_m);
    for (int k = 0; k <= 200; ++k) {
      const Vec2 p = a + (t.start_m - a) * (k / 200.0);
      for (const auto& poly : solids) {
        EXPECT_FALSE(inside_polygon(poly, p));
        EXPECT_GE(boundary_distance(poly, p), arm.spec().tip_radius_m + o.low_clearance_m - 1e-9);
      }
    }
  }
  // Round a disc of 8 directions the neighbours' chords keep clear: most moves stay low.
  EXPECT_GT(lows, plan.touches.size() / 2);
}

TEST_F(CalibPlan, ATouchTheArmCannotReachIsLeftOutAndSaidWhy) {
  solids.push_back(disc({0.0, 0.60}, 0.012));  // far beyond the arm
  const TouchPlan plan = plan_touches(arm, solids, {0.0, 0.0});
  ASSERT_EQ(plan.per_solid.size(), 6U);
  EXPECT_EQ(plan.per_solid[5], 0U);
  for (const auto& t : plan.touches) EXPECT_NE(t.solid, 5U);
  std::size_t about_it = 0;
  for (const auto& why : plan.left_out)
    if (why.find("solid 6") != std::string::npos && why.find("cannot reach") != std::string::npos)
      ++about_it;
  EXPECT_EQ(about_it, PlanOptions{}.directions_per_solid);
}

TEST_F(CalibPlan, FewerDirectionsGiveFewerTouches) {
  PlanOptions o;
  o.directions_per_solid = 4;
  o.points_per_edge = 2;
  const TouchPlan plan = plan_touches(arm, solids, {0.0, 0.0}, o);
  for (std::size_t s = 0; s < 4; ++s) EXPECT_LE(plan.per_solid[s], 4U);
  EXPECT_LE(plan.per_solid[4], 4U);
  EXPECT_GE(plan.touches.size(), 12U);
}

TEST_F(CalibPlan, BadInputIsRefusedNamingIt) {
  const auto message = [&](const std::vector<std::vector<Vec2>>& s, const PlanOptions& o) {
    try {
      (void)plan_touches(arm, s, {0.0, 0.0}, o);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  EXPECT_NE(message({}, {}).find("no solids"), std::string::npos);
  EXPECT_NE(message({{{0, 0}, {0.01, 0}}}, {}).find("solid 1 has 2 vertices"), std::string::npos);
  PlanOptions o;
  o.directions_per_solid = 0;
  EXPECT_NE(message(solids, o).find("directions_per_solid"), std::string::npos);
  o = {};
  o.standoff_m = -0.001;
  EXPECT_NE(message(solids, o).find("standoff_m must be positive"), std::string::npos);
  o = {};
  o.overtravel_m = std::nan("");
  EXPECT_NE(message(solids, o).find("overtravel_m"), std::string::npos);
}

TEST(CalibClearBetween, ASegmentThroughOrNearASolidIsNotClear) {
  const std::vector<std::vector<Vec2>> s = {box({0.0, 0.0}, 0.020, 0.020)};
  const double r = 0.002;
  // Straight through.
  EXPECT_FALSE(clear_between(s, {-0.030, 0.0}, {0.030, 0.0}, r, 0.002));
  // Passing 4.5 mm from the top face: clear for 2 mm + the tip, not for 3 mm + the tip.
  EXPECT_TRUE(clear_between(s, {-0.030, 0.0145}, {0.030, 0.0145}, r, 0.002));
  EXPECT_FALSE(clear_between(s, {-0.030, 0.0145}, {0.030, 0.0145}, r, 0.003));
  // Cutting the corner diagonally.
  EXPECT_FALSE(clear_between(s, {0.0, 0.015}, {0.015, 0.0}, r, 0.0));
  // An end inside.
  EXPECT_FALSE(clear_between(s, {0.0, 0.0}, {0.0, 0.0}, r, 0.0));
}

}  // namespace
