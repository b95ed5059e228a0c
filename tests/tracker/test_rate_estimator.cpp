// The rate estimator on known ramps: the least-squares slopes of |F| and of the normal's angle.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "rate_estimator.hpp"

namespace contourd::tracker::detail {
namespace {

Vec2 unit(double angle_rad) { return Vec2{std::cos(angle_rad), std::sin(angle_rad)}; }

TEST(RateEstimator, GivesTheSlopesOfALinearForceRampAndAConstantTurn) {
  RateEstimator r;
  for (int i = 0; i < 20; ++i) {
    const double t_s = 0.002 * i;
    r.add(t_s, 2.0 + 3.0 * t_s, unit(0.3 + 0.5 * t_s));
  }
  EXPECT_NEAR(r.force_rate_n_s(), 3.0, 1e-9);
  EXPECT_NEAR(r.turn_rate_rad_s(), 0.5, 1e-6);
}

TEST(RateEstimator, GivesNothingBeforeFourSamples) {
  RateEstimator r;
  for (int i = 0; i < 3; ++i) r.add(0.002 * i, 1.0 + 10.0 * i, unit(0.1 * i));
  EXPECT_EQ(r.force_rate_n_s(), 0.0);
  EXPECT_EQ(r.turn_rate_rad_s(), 0.0);
  r.add(0.006, 31.0, unit(0.3));
  EXPECT_NEAR(r.force_rate_n_s(), 5000.0, 1e-6);
  EXPECT_NEAR(r.turn_rate_rad_s(), 50.0, 1e-6);
}

TEST(RateEstimator, UnwrapsTheNormalsAngleAcrossPi) {
  RateEstimator r;
  // Turning clockwise through the -x axis (angle pi to -pi) at 2 rad/s.
  for (int i = 0; i < 16; ++i) {
    const double t_s = 0.002 * i;
    r.add(t_s, 3.0, unit(std::numbers::pi - 0.01 + 2.0 * t_s));
  }
  EXPECT_NEAR(r.turn_rate_rad_s(), 2.0, 1e-6);
  EXPECT_NEAR(r.force_rate_n_s(), 0.0, 1e-9);
}

TEST(RateEstimator, ForgetsEverythingOnReset) {
  RateEstimator r;
  for (int i = 0; i < 8; ++i) r.add(0.002 * i, 1.0 + i, unit(0.0));
  EXPECT_GT(r.force_rate_n_s(), 0.0);
  r.reset();
  EXPECT_EQ(r.force_rate_n_s(), 0.0);
  for (int i = 0; i < 3; ++i) r.add(1.0 + 0.002 * i, 1.0, unit(0.0));
  EXPECT_EQ(r.force_rate_n_s(), 0.0);  // fewer than four samples since the reset
}

}  // namespace
}  // namespace contourd::tracker::detail
