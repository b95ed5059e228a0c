// The friction estimator on a known chord: points along a straight edge whose forces lean off
// the edge's normal by atan(mu) toward the sliding direction.
#include <gtest/gtest.h>

#include <cmath>

#include "friction_estimator.hpp"
#include "geometry.hpp"

namespace contourd::tracker::detail {
namespace {

/// Walks cw along the edge y = 0 with the part below (inward normal -y), one point every 0.5 mm,
/// the force tilted by atan(mu) toward +x (the sliding direction).
void walk_straight_edge(FrictionEstimator& est, const TrackerParams& p, double mu, int points) {
  const Vec2 n{0.0, -1.0};
  const Vec2 u = n.rotated(std::atan(mu));
  for (int i = 0; i < points; ++i) est.add(Vec2{0.0005 * i, 0.0}, u, p);
}

TEST(FrictionEstimator, ConvergesToTheTiltOfTheForceOffTheChordNormal) {
  TrackerParams p;
  FrictionEstimator est;
  walk_straight_edge(est, p, 0.25, 200);
  EXPECT_NEAR(est.mu(), 0.25, 1e-6);
  // Removing that tilt gives back the edge's normal.
  const Vec2 n = inward_normal(Vec2{0.0, -1.0}.rotated(std::atan(0.25)), est.mu(), p);
  EXPECT_NEAR(n.x, 0.0, 1e-6);
  EXPECT_NEAR(n.y, -1.0, 1e-6);
}

TEST(FrictionEstimator, NeedsAChordOfTheWindowLengthBeforeItEstimates) {
  TrackerParams p;
  FrictionEstimator est;
  // 8 points 0.5 mm apart span 3.5 mm, less than the 4 mm window.
  walk_straight_edge(est, p, 0.25, 8);
  EXPECT_EQ(est.mu(), 0.0);
  est.add(Vec2{0.0040, 0.0}, Vec2{0.0, -1.0}.rotated(std::atan(0.25)), p);
  EXPECT_GT(est.mu(), 0.0);
  EXPECT_NEAR(est.mu(), p.friction_filter * 0.25, 1e-9);  // one filtered step
}

TEST(FrictionEstimator, DoesNotEstimateAcrossACorner) {
  TrackerParams p;
  FrictionEstimator est;
  const Vec2 u = Vec2{0.0, -1.0}.rotated(std::atan(0.25));
  // Along +x, then turning down along -y: every window spans the corner.
  for (int i = 0; i < 5; ++i) est.add(Vec2{0.0005 * i, 0.0}, u, p);
  for (int i = 1; i < 5; ++i) est.add(Vec2{0.002, -0.0005 * i}, u, p);
  EXPECT_EQ(est.mu(), 0.0);
}

TEST(FrictionEstimator, StaysAtZeroWithTheEstimateSwitchedOff) {
  TrackerParams p;
  p.estimate_friction = false;
  FrictionEstimator est;
  walk_straight_edge(est, p, 0.25, 100);
  EXPECT_EQ(est.mu(), 0.0);
}

TEST(FrictionEstimator, IsClampedToTheLargestFrictionAllowed) {
  TrackerParams p;
  p.friction_mu_max = 0.3;
  FrictionEstimator est;
  walk_straight_edge(est, p, 0.6, 200);
  EXPECT_NEAR(est.mu(), 0.3, 1e-12);
}

}  // namespace
}  // namespace contourd::tracker::detail
