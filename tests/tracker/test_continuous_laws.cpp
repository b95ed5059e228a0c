// The continuous trace's force loop and speed law on their own.
#include <gtest/gtest.h>

#include "continuous_trace.hpp"

namespace contourd::tracker::detail {
namespace {

TEST(ForcePi, PushesTowardThePartWhileTheForceIsBelowTheTouchForceAndIntegrates) {
  TrackerParams p;
  ForcePi pi;
  const double v1 = pi.update(1.0, 1.0, false, 0.001, p);
  EXPECT_NEAR(v1, p.force_gain_m_per_s_n * 1.0 + p.force_integral_gain_m_per_s2_n * 0.001, 1e-15);
  const double v2 = pi.update(1.0, 1.0, false, 0.001, p);
  EXPECT_GT(v2, v1);
  EXPECT_NEAR(pi.integral_n_s, 0.002, 1e-15);
  EXPECT_EQ(ForcePi{}.update(0.0, 0.0, false, 0.001, p), 0.0);
}

TEST(ForcePi, StopsIntegratingWhileSaturatedTowardTheError) {
  TrackerParams p;
  ForcePi pi;
  // 100 N of error saturates the normal speed at once.
  for (int i = 0; i < 100; ++i) {
    EXPECT_DOUBLE_EQ(pi.update(100.0, 100.0, false, 0.001, p), p.normal_speed_max_m_s);
  }
  EXPECT_EQ(pi.integral_n_s, 0.0);
}

TEST(ForcePi, AWallAheadCapsTheSpeedAtThePredictedError) {
  TrackerParams p;
  ForcePi pi;
  const double v = pi.update(-0.5, -2.0, true, 0.001, p);
  EXPECT_DOUBLE_EQ(v, p.force_gain_m_per_s_n * -2.0);
}

TEST(SpeedScale, IsFullAtTheTouchForceAndLowestAtTheBandEdge) {
  TrackerParams p;
  EXPECT_DOUBLE_EQ(speed_scale(0.0, 0.0, p), 1.0);
  EXPECT_DOUBLE_EQ(speed_scale(p.f_touch_n - p.band_min_n(), 0.0, p), p.min_speed_scale);
  EXPECT_DOUBLE_EQ(speed_scale(p.f_touch_n - p.f_band_max_n, 0.0, p), p.min_speed_scale);
  const double half = 0.5 * (p.f_band_max_n - p.f_touch_n);
  EXPECT_DOUBLE_EQ(speed_scale(-half, 0.0, p), 0.75);
}

TEST(SpeedScale, SlowsSoTheNormalTurnsAtTheCornerRate) {
  TrackerParams p;
  EXPECT_DOUBLE_EQ(speed_scale(0.0, p.corner_turn_rate_rad_s, p), 1.0);
  EXPECT_DOUBLE_EQ(speed_scale(0.0, 4.0 * p.corner_turn_rate_rad_s, p), 0.25);
  EXPECT_DOUBLE_EQ(speed_scale(0.0, 1000.0 * p.corner_turn_rate_rad_s, p), p.min_speed_scale);
}

}  // namespace
}  // namespace contourd::tracker::detail
