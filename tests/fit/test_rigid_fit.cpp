#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "contourd/fit/rigid_fit.hpp"
#include "fit_sim.hpp"

namespace contourd::fit {
namespace {

using testing::deg;
using testing::rad;

// Contacts at given reference arc lengths on the outline placed at `truth`, with noise along
// the normal.
std::vector<Vec2> contacts_at(const Outline& ref, const Pose2& truth, const std::vector<double>& s,
                              double noise_m, std::mt19937& rng) {
  std::normal_distribution<double> n(0.0, noise_m);
  std::vector<Vec2> c;
  for (const double si : s) {
    const Vec2 p = truth.apply(ref.at(si));
    c.push_back(p + truth.rotate(ref.normal_out_at(si)) * (noise_m > 0 ? n(rng) : 0.0));
  }
  return c;
}

std::vector<double> spread(const Outline& ref, int n, double offset = 0.3) {
  std::vector<double> s;
  for (int i = 0; i < n; ++i) s.push_back(ref.perimeter_m() * (i + offset) / n);
  return s;
}

TEST(RigidFit, RecoversAPoseExactlyFromNoiselessTouches) {
  const Outline ref(testing::rectangle(0.060, 0.040, {0.010, -0.005}));
  const Pose2 truth{0.012, -0.021, rad(14.0)};
  std::mt19937 rng(3);
  const auto c = contacts_at(ref, truth, spread(ref, 7), 0.0, rng);
  const FitResult f = fit_rigid(ref, c, Pose2{0.0, 0.0, rad(5.0)});
  EXPECT_TRUE(f.converged);
  EXPECT_NEAR(f.pose.x_m, truth.x_m, 1e-9);
  EXPECT_NEAR(f.pose.y_m, truth.y_m, 1e-9);
  EXPECT_NEAR(f.pose.theta_rad, truth.theta_rad, 1e-9);
  EXPECT_LT(f.rms_m, 1e-9);
  EXPECT_TRUE(f.determined[0] && f.determined[1] && f.determined[2]);
  // No scatter: the prior sigma is what the covariance uses.
  EXPECT_DOUBLE_EQ(f.sigma_used_m, FitOptions{}.measurement_sigma_m);
}

TEST(RigidFit, SigmaMatchesTheScatterOverManySeeds) {
  const Outline ref(testing::asymmetric());
  const Pose2 truth{-0.008, 0.017, rad(-11.0)};
  const double noise_m = 15e-6;
  FitOptions o;
  o.measurement_sigma_m = noise_m;
  const auto s = spread(ref, 8);
  const int runs = 400;
  double sum2[3] = {}, sig[3] = {};
  for (int k = 0; k < runs; ++k) {
    std::mt19937 rng(100 + k);
    const auto c = contacts_at(ref, truth, s, noise_m, rng);
    const FitResult f = fit_rigid(ref, c, Pose2{}, o);
    ASSERT_TRUE(f.converged);
    const double e[3] = {f.pose.x_m - truth.x_m, f.pose.y_m - truth.y_m,
                         wrap_angle_rad(f.pose.theta_rad - truth.theta_rad)};
    const double si[3] = {f.sigma_x_m, f.sigma_y_m, f.sigma_theta_rad};
    for (int i = 0; i < 3; ++i) {
      sum2[i] += e[i] * e[i];
      sig[i] += si[i] / runs;
    }
  }
  for (int i = 0; i < 3; ++i) {
    const double scatter = std::sqrt(sum2[i] / runs);
    // The reported sigma is max(prior, a-posteriori) so it can only err high, by a little.
    EXPECT_GT(sig[i] / scatter, 0.9) << "component " << i;
    EXPECT_LT(sig[i] / scatter, 1.35) << "component " << i;
  }
}

TEST(RigidFit, ADiscLeavesItsRotationUndeterminedAndIsLocatedAnyway) {
  const Outline ref(testing::disc(0.020, 180, {0.005, 0.010}));
  const auto det = outline_determined(ref);
  EXPECT_TRUE(det[0]);
  EXPECT_TRUE(det[1]);
  EXPECT_FALSE(det[2]);
  const Pose2 truth{0.021, -0.013, rad(33.0)};
  std::mt19937 rng(5);
  const auto c = contacts_at(ref, truth, spread(ref, 6), 10e-6, rng);
  const FitResult f = fit_rigid(ref, c, Pose2{});
  EXPECT_FALSE(f.determined[2]);
  EXPECT_EQ(f.pose.theta_rad, 0.0);
  EXPECT_EQ(f.sigma_theta_rad, 0.0);
  // The centre is what is determined: the truth moves it by R(33 deg) c + t.
  const Vec2 centre_true = truth.apply(ref.centroid_m());
  const Vec2 centre_fit = f.pose.apply(ref.centroid_m());
  EXPECT_LT((centre_true - centre_fit).norm(), 5e-5);
  EXPECT_GT(f.sigma_x_m, 0.0);
  EXPECT_LT(f.sigma_x_m, 3e-5);
}

TEST(RigidFit, OutlinesWithCornersDetermineTheirRotation) {
  for (const auto& pts : {testing::rectangle(0.060, 0.040), testing::l_bracket(),
                          testing::disc(0.020, 6), testing::asymmetric()}) {
    const auto det = outline_determined(Outline(pts));
    EXPECT_TRUE(det[0] && det[1] && det[2]) << pts.size() << " points";
  }
}

TEST(RigidFit, TooFewTouchesLeaveTheSigmaInfinite) {
  const Outline ref(testing::rectangle(0.060, 0.040));
  std::mt19937 rng(1);
  const auto c = contacts_at(ref, Pose2{}, {0.01, 0.02}, 0.0, rng);
  const FitResult f = fit_rigid(ref, c, Pose2{});
  EXPECT_FALSE(f.converged);
  EXPECT_TRUE(std::isinf(f.sigma_x_m) || std::isinf(f.sigma_y_m) || std::isinf(f.sigma_theta_rad));
}

TEST(RigidFit, HuberWeightsKeepOneBadTouchFromDraggingThePose) {
  const Outline ref(testing::rectangle(0.060, 0.040));
  const Pose2 truth{0.004, 0.002, rad(3.0)};
  std::mt19937 rng(9);
  auto c = contacts_at(ref, truth, spread(ref, 10), 10e-6, rng);
  c[4] = c[4] + truth.rotate(ref.normal_out_at(spread(ref, 10)[4])) * 0.001;  // 1 mm chip
  const FitResult plain = fit_rigid(ref, c, Pose2{});
  FitOptions o;
  o.huber_m = 5e-5;
  const FitResult robust = fit_rigid(ref, c, Pose2{}, o);
  EXPECT_EQ(plain.worst, 4u);
  EXPECT_EQ(robust.worst, 4u);
  const auto err = [&](const FitResult& f) {
    return std::hypot(f.pose.x_m - truth.x_m, f.pose.y_m - truth.y_m);
  };
  EXPECT_LT(err(robust), 0.5 * err(plain));
  EXPECT_LT(err(robust), 4e-5);
}

}  // namespace
}  // namespace contourd::fit
