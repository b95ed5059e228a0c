// Parameter validation: one test per rule, each checking the parameter named and the fix given.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <stdexcept>

#include "contourd/tracker/params.hpp"
#include "contourd/tracker/tracker.hpp"

namespace contourd::tracker {
namespace {

using ::testing::HasSubstr;

const Kinematics& arm() {
  static const Kinematics k(default_arm());
  return k;
}

/// The issue for `parameter`, or fails.
ParamIssue issue_for(const std::vector<ParamIssue>& issues, const std::string& parameter) {
  for (const auto& i : issues) {
    if (i.parameter == parameter) return i;
  }
  ADD_FAILURE() << "no issue for " << parameter << " among " << issues.size() << " issues";
  return {};
}

bool has_issue(const std::vector<ParamIssue>& issues, const std::string& parameter) {
  for (const auto& i : issues) {
    if (i.parameter == parameter) return true;
  }
  return false;
}

TEST(TrackerParams, DefaultsAreValidForTheDefaultArm) {
  const auto issues = validate(TrackerParams{}, arm());
  for (const auto& i : issues) ADD_FAILURE() << i.parameter << ": " << i.message;
  EXPECT_TRUE(issues.empty());
}

TEST(TrackerParams, DefaultBandLowerEdgeIsTheMidpointOfTouchAndContactForces) {
  TrackerParams p;
  p.f_touch_n = 3.0;
  p.f_contact_min_n = 0.5;
  EXPECT_DOUBLE_EQ(p.band_min_n(), 1.75);  // eq. 2
  p.f_band_min_n = 2.0;
  EXPECT_DOUBLE_EQ(p.band_min_n(), 2.0);
}

TEST(TrackerParams, RejectsABandNarrowerThanTheForceOfTheSmallestMove) {
  TrackerParams p;
  p.dx_min_m = 0.001;  // K * 1 mm is several newtons for the default arm
  const auto issues = validate(p, arm());
  const ParamIssue i = issue_for(issues, "f_band_max_n");
  EXPECT_THAT(i.message, HasSubstr("widen the band (f_band_max_n - f_band_min_n = 2.75 N)"));
  EXPECT_THAT(i.message, HasSubstr("or reduce dx_min_m (K*dx_min = "));
  // The figure in the message is K * dx_min with the K the library derives.
  const double k = effective_stiffness_n_per_m(p, arm());
  char expect[64];
  std::snprintf(expect, sizeof expect, "K*dx_min = %.3g N", k * p.dx_min_m);
  EXPECT_THAT(i.message, HasSubstr(expect));
  // Reducing dx_min or widening the band fixes it.
  p.dx_min_m = 0.00002;
  EXPECT_FALSE(has_issue(validate(p, arm()), "f_band_max_n"));
}

TEST(TrackerParams, RejectsABandUpperEdgeAtOrAboveTheJamForce) {
  TrackerParams p;
  p.f_band_max_n = p.f_jam_n;
  const ParamIssue i = issue_for(validate(p, arm()), "f_band_max_n");
  EXPECT_THAT(i.message, HasSubstr("must be below f_jam_n"));
  EXPECT_THAT(i.message, HasSubstr("lower f_band_max_n or raise f_jam_n"));
}

TEST(TrackerParams, RejectsABandLowerEdgeAtOrBelowTheContactThreshold) {
  TrackerParams p;
  p.f_band_min_n = p.f_contact_min_n;
  const ParamIssue i = issue_for(validate(p, arm()), "f_band_min_n");
  EXPECT_THAT(i.message, HasSubstr("must be above f_contact_min_n"));
}

TEST(TrackerParams, RejectsATouchForceOutsideTheBand) {
  TrackerParams p;
  p.f_touch_n = 5.0;  // above f_band_max 4.5
  EXPECT_THAT(issue_for(validate(p, arm()), "f_touch_n").message,
              HasSubstr("must lie inside the band"));
  p.f_touch_n = 1.0;
  p.f_band_min_n = 1.5;
  EXPECT_TRUE(has_issue(validate(p, arm()), "f_touch_n"));
}

TEST(TrackerParams, RejectsAStopCircleSmallerThanTheStep) {
  TrackerParams p;
  p.step_m = 0.004;
  p.stop_radius_m = 0.003;
  EXPECT_THAT(issue_for(validate(p, arm()), "stop_radius_m").message,
              HasSubstr("raise stop_radius_m or reduce step_m"));
}

TEST(TrackerParams, RejectsAnArmingDistanceNotBeyondTheStopRadius) {
  TrackerParams p;
  p.stop_arm_distance_m = p.stop_radius_m;
  EXPECT_THAT(issue_for(validate(p, arm()), "stop_arm_distance_m").message,
              HasSubstr("raise stop_arm_distance_m"));
}

TEST(TrackerParams, RejectsNonFiniteAndNonPositiveValuesNamingEach) {
  TrackerParams p;
  p.step_m = std::numeric_limits<double>::quiet_NaN();
  p.approach_speed_m_s = -0.01;
  p.f_jam_n = 0.0;
  p.sensor_stale_s = std::numeric_limits<double>::infinity();
  const auto issues = validate(p, arm());
  EXPECT_THAT(issue_for(issues, "step_m").message, HasSubstr("not a finite number"));
  EXPECT_THAT(issue_for(issues, "approach_speed_m_s").message, HasSubstr("must be positive"));
  EXPECT_THAT(issue_for(issues, "f_jam_n").message, HasSubstr("must be positive"));
  EXPECT_THAT(issue_for(issues, "sensor_stale_s").message, HasSubstr("not a finite number"));
}

TEST(TrackerParams, RejectsTooFewBiasSamples) {
  TrackerParams p;
  p.bias_samples = 9;
  EXPECT_THAT(issue_for(validate(p, arm()), "bias_samples").message, HasSubstr("use at least 10"));
  p.bias_samples = 10;
  EXPECT_FALSE(has_issue(validate(p, arm()), "bias_samples"));
}

TEST(TrackerParams, RejectsASafeHeightNotAboveTheTracingHeight) {
  TrackerParams p;
  p.safe_height_m = p.tracing_height_m;
  EXPECT_THAT(issue_for(validate(p, arm()), "safe_height_m").message,
              HasSubstr("raise safe_height_m"));
}

TEST(TrackerParams, RejectsASensorRangeThatAJamWouldExceed) {
  TrackerParams p;
  p.f_sensor_range_n = p.f_jam_n;
  EXPECT_TRUE(has_issue(validate(p, arm()), "f_sensor_range_n"));
}

TEST(TrackerParams, NoiseCheckRejectsAContactThresholdWithinKSigma) {
  TrackerParams p;
  p.f_contact_min_n = 0.5;
  p.noise_k_sigma = 5.0;
  EXPECT_TRUE(validate_noise(p, 0.05).empty());  // 5 sigma = 0.25 N
  const auto issues = validate_noise(p, 0.12);   // 5 sigma = 0.6 N
  ASSERT_EQ(issues.size(), 1u);
  EXPECT_EQ(issues[0].parameter, "f_contact_min_n");
  EXPECT_THAT(issues[0].message, HasSubstr("raise f_contact_min_n above 0.6 N"));
  EXPECT_FALSE(validate_noise(p, std::numeric_limits<double>::quiet_NaN()).empty());
}

TEST(TrackerParams, EffectiveStiffnessIsTheStiffestDirectionOverTheWorkArea) {
  TrackerParams p;
  const double k = effective_stiffness_n_per_m(p, arm());
  // At the table centre the stiffest direction is 1 / (smallest eigenvalue of C).
  JointVector q;
  ASSERT_TRUE(arm().inverse(Vec3{0.0, 0.0, p.tracing_height_m}, arm().spec().home_rad, q));
  const Mat2 c = arm().compliance_xy(q);
  const double b = 0.5 * (c.xy + c.yx);
  const double lmin = 0.5 * (c.xx + c.yy) - std::hypot(0.5 * (c.xx - c.yy), b);
  EXPECT_GE(k, 1.0 / lmin * 0.999);
  EXPECT_LE(k, arm().spec().probe_stiffness_n_per_m);  // the probe is in series
  p.contact_stiffness_n_per_m = 1234.0;
  EXPECT_DOUBLE_EQ(effective_stiffness_n_per_m(p, arm()), 1234.0);
}

TEST(TrackerParams, ValidateOrThrowListsEveryIssueAndTheTrackerRefusesThem) {
  TrackerParams p;
  p.bias_samples = 3;
  p.f_band_max_n = 20.0;
  try {
    validate_or_throw(p, arm());
    FAIL() << "no exception";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("bias_samples"));
    EXPECT_THAT(e.what(), HasSubstr("f_band_max_n"));
  }
  EXPECT_THROW(Tracker(arm(), p), std::invalid_argument);
  Tracker ok(arm(), TrackerParams{});
  EXPECT_THROW(ok.set_params(p), std::invalid_argument);
}

}  // namespace
}  // namespace contourd::tracker
