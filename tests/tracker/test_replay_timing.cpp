// The path replay's time law and input shaper on known inputs (tracker/src internals).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "replay_dynamics.hpp"
#include "replay_path.hpp"

namespace contourd::tracker::replay_detail {
namespace {

constexpr double kPi = 3.14159265358979323846;

/// The residual vibration of a mode's step response after a shaped step, by simulating the
/// mode x'' + 2 z w x' + w^2 (x - u) = 0 with u the shaped unit step: the amplitude of
/// the ringing about 1 in the period after the shaper's last impulse, relative to the unshaped
/// step's over the same period. residual_vibration() compares with the unshaped response where
/// it starts, so this is it times exp(zeta w t_last).
double simulated_ringing(const Shaper& s, const LinkMode& mode) {
  const double w = 2 * kPi * mode.frequency_hz, z = mode.damping_ratio;
  const double t_ref = s.duration_s();
  const auto run = [&](const Shaper& sh) {
    double x = 0, v = 0, peak = 0;
    const double dt = 1e-5, t_end = t_ref + 2.0 / mode.frequency_hz;
    for (double t = 0; t < t_end; t += dt) {
      double u = 0;
      for (std::size_t i = 0; i < sh.count; ++i) u += t >= sh.t_s[i] ? sh.amplitude[i] : 0.0;
      const double a = -2 * z * w * v - w * w * (x - u);
      v += a * dt;
      x += v * dt;
      // The first period after the last impulse, scaled back by its decay since then.
      const double since = t - t_ref;
      if (since >= 0 && since < 1.0 / mode.frequency_hz)
        peak = std::max(peak, std::fabs(x - 1) * std::exp(z * w * since));
    }
    return peak;
  };
  return run(s) / run(Shaper{});
}

TEST(ReplayShaper, ZvAndZvdCancelTheModeTheyAreTunedTo) {
  const LinkMode mode{12.0, 0.08};
  for (const ShaperKind kind : {ShaperKind::kZv, ShaperKind::kZvd}) {
    const Shaper s = make_shaper(kind, mode);
    double sum = 0;
    for (std::size_t i = 0; i < s.count; ++i) sum += s.amplitude[i];
    EXPECT_NEAR(sum, 1.0, 1e-12);
    EXPECT_LT(residual_vibration(s, mode), 1e-9);
    // An independent check: a simulated oscillator barely rings after the shaped step.
    EXPECT_LT(simulated_ringing(s, mode), 0.01);
  }
  // Unshaped, the formula says 1: the reference.
  EXPECT_NEAR(residual_vibration(Shaper{}, mode), 1.0, 1e-12);
  // ZV lasts half a damped period, ZVD a whole one.
  const double td = 1.0 / (mode.frequency_hz * std::sqrt(1 - 0.08 * 0.08));
  EXPECT_NEAR(make_shaper(ShaperKind::kZv, mode).duration_s(), td / 2, 1e-12);
  EXPECT_NEAR(make_shaper(ShaperKind::kZvd, mode).duration_s(), td, 1e-12);
}

TEST(ReplayShaper, ZvdToleratesAModeTwentyPercentOffWhereZvDoesNot) {
  const LinkMode tuned{12.0, 0.08}, off{12.0 * 1.2, 0.08};
  const double zv = residual_vibration(make_shaper(ShaperKind::kZv, tuned), off);
  const double zvd = residual_vibration(make_shaper(ShaperKind::kZvd, tuned), off);
  EXPECT_GT(zv, 0.2);    // ZV: about 30 % of the ringing is left
  EXPECT_LT(zvd, 0.12);  // ZVD: under 12 %
  const Shaper s = make_shaper(ShaperKind::kZvd, tuned);
  const double decay = std::exp(off.damping_ratio * 2 * kPi * off.frequency_hz * s.duration_s());
  EXPECT_NEAR(simulated_ringing(s, off), zvd * decay, 0.01);
}

TEST(ReplayShaper, CascadeCancelsBothModes) {
  const LinkMode a{10.0, 0.1}, b{24.0, 0.09};
  const Shaper s = convolve(make_shaper(ShaperKind::kZvd, a), make_shaper(ShaperKind::kZvd, b));
  EXPECT_EQ(s.count, 9u);
  EXPECT_LT(residual_vibration(s, a), 1e-9);
  EXPECT_LT(residual_vibration(s, b), 1e-9);
  EXPECT_TRUE(std::is_sorted(s.t_s.begin(), s.t_s.begin() + 9));
}

TEST(ReplayLinkModes, ASingleJointIsItsSpringOnItsInertia) {
  ArmSpec arm;
  JointSpec j;
  j.axis = {0, 0, 1};
  j.stiffness_nm_per_rad = 400.0;
  j.damping_nms_per_rad = 0.4;
  j.child_mass_kg = 2.0;
  j.child_com_m = {0.1, 0, 0};
  j.child_inertia_kgm2 = {0.001, 0.001, 0.002};
  j.lower_rad = -1;
  j.upper_rad = 1;
  arm.joints = {j};
  JointVector q;
  q.n = 1;
  q[0] = 0.3;
  const double inertia = 2.0 * 0.01 + 0.002;  // m r^2 + I_zz
  const std::vector<double> m = mass_matrix(arm, q);
  ASSERT_EQ(m.size(), 1u);
  EXPECT_NEAR(m[0], inertia, 1e-12);
  const std::vector<LinkMode> modes = link_modes(arm, q);
  ASSERT_EQ(modes.size(), 1u);
  const double w = std::sqrt(400.0 / inertia);
  EXPECT_NEAR(modes[0].frequency_hz, w / (2 * kPi), 1e-9);
  EXPECT_NEAR(modes[0].damping_ratio, 0.4 / (2 * inertia * w), 1e-9);
  JointVector qdd = q;
  qdd[0] = 5.0;
  EXPECT_NEAR(elastic_deflection(arm, q, qdd)[0], inertia * 5.0 / 400.0, 1e-12);
}

/// Node times of speeds v over nodes ds apart (constant acceleration between nodes).
double duration(const std::vector<double>& v, double ds) {
  double t = 0;
  for (std::size_t i = 0; i + 1 < v.size(); ++i) t += 2 * ds / (v[i] + v[i + 1]);
  return t;
}

TEST(ReplayTimeLaw, AStraightIsTheTrapezoidOfTheTightestLimit) {
  // 200 mm straight (no curvature), one joint with q' = 2 rad/m, q'' = 0: the tip's 3 m/s^2 and
  // the joint's 4 rad/s^2 (2 m/s^2 at the tip) and 1 rad/s (0.5 m/s) against 0.25 m/s.
  const double ds = 0.25e-3;
  const std::size_t m = 800;
  JointVector d1, d2;
  d1.n = d2.n = 1;
  d1[0] = 2.0;
  d2[0] = 0.0;
  const std::vector<JointVector> dq(m, d1), d2q(m, d2);
  PathLimits lim;
  lim.v_max_m_s = 0.25;
  lim.a_tangential_m_s2 = 3.0;
  lim.a_normal_m_s2 = 1.0;
  lim.joint_accel_rad_s2 = 4.0;
  lim.joint_speed_rad_s = {1.0};
  const std::vector<double> v = plan_path_speeds(std::vector<double>(m, 0.0), ds, dq, d2q, lim);
  ASSERT_EQ(v.size(), m + 1);
  const double a = 2.0, vmax = 0.25, length = 0.2;
  const double optimal_s = length / vmax + vmax / a;  // trapezoid
  // Limits: speed, and v^2 rising by at most 2 a ds per node.
  for (std::size_t i = 0; i < m; ++i) {
    EXPECT_LE(v[i], vmax + 1e-12);
    EXPECT_LE(std::fabs(v[i + 1] * v[i + 1] - v[i] * v[i]), 2 * a * ds * (1 + 1e-9));
  }
  // Time-optimal: the trapezoid's time, up to the node discretisation. The law is exact between
  // nodes; only the switch from speeding up to the cruise falls on a node instead of between
  // two, which costs under one node's time at cruise (ds / v = 1 ms); a tenth of it is allowed
  // (measured: 2 us). Any slower law (a lower limit anywhere) misses it by more.
  EXPECT_NEAR(duration(v, ds), optimal_s, 0.1 * ds / vmax);
  EXPECT_GE(duration(v, ds), optimal_s - 1e-9);
}

TEST(ReplayTimeLaw, ACircleRunsAtTheCentripetalOrTheJointLimit) {
  // A 20 mm radius circle: v = sqrt(0.9 a_n R) (the 10 % reserve) unless a joint's q'' v^2
  // term caps it first (sqrt(0.9 alpha / q'')).
  const double r = 0.02, ds = 0.25e-3;
  const auto m = static_cast<std::size_t>(2 * kPi * r / ds);
  JointVector d1, d2;
  d1.n = d2.n = 1;
  d1[0] = 0.0;
  d2[0] = 10.0;
  const std::vector<JointVector> dq(m, d1), d2q(m, d2);
  PathLimits lim;
  lim.v_max_m_s = 0.25;
  lim.a_tangential_m_s2 = 3.0;
  lim.a_normal_m_s2 = 1.0;
  lim.joint_accel_rad_s2 = 100.0;  // not binding: sqrt(90 / 10) = 3 m/s
  lim.joint_speed_rad_s = {10.0};
  std::vector<double> v = plan_path_speeds(std::vector<double>(m, 1.0 / r), ds, dq, d2q, lim);
  const double v_curve = std::sqrt(0.9 * 1.0 * r);
  EXPECT_NEAR(v[m / 2], v_curve, 1e-9);
  for (double x : v) EXPECT_LE(x * x / r, 0.9 * 1.0 + 1e-9);
  lim.joint_accel_rad_s2 = 0.1;  // sqrt(0.09 / 10) = 0.095 m/s < 0.134
  v = plan_path_speeds(std::vector<double>(m, 1.0 / r), ds, dq, d2q, lim);
  EXPECT_NEAR(v[m / 2], std::sqrt(0.9 * 0.1 / 10.0), 1e-9);
  for (double x : v) EXPECT_LE(10.0 * x * x, 0.1 + 1e-9);
}

}  // namespace
}  // namespace contourd::tracker::replay_detail
