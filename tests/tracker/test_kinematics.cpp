// Kinematics of the default arm (and of hand-made specs): FK, Jacobian, IK, limits, compliance.

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <new>
#include <random>
#include <stdexcept>
#include <string>

#include "contourd/tracker/kinematics.hpp"
#include "limit_malloc.hpp"

namespace contourd::tracker {
namespace {

constexpr double kPi = 3.14159265358979323846;

// Timings mean something only in optimised builds without sanitizers (Eigen at -O0 under ASan is
// some 500 times slower); elsewhere the timing tests just print.
#if defined(__OPTIMIZE__) && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
constexpr bool kTimingMeaningful = true;
#else
constexpr bool kTimingMeaningful = false;
#endif

JointVector joints(std::initializer_list<double> values) {
  JointVector q;
  for (double v : values) q[q.n++] = v;
  return q;
}

/// Independent analytic IK of the default arm's geometry (from the URDF's numbers) for a tip
/// on the base's x axis: the planar two-link solution, elbow up, probe vertical.
JointVector planar_solution(double r_from_base_m, double tip_z_m) {
  const double shoulder_z_m = 0.25, link_m = 0.30, wrist_m = 0.12;
  const double dx = r_from_base_m, dz = tip_z_m + wrist_m - shoulder_z_m;
  const double d = std::hypot(dx, dz);
  const double elbow = std::acos((d * d - 2 * link_m * link_m) / (2 * link_m * link_m));
  const double elevation = std::atan2(dz, dx) + std::acos(d / (2 * link_m));
  return joints({0.0, -elevation, elbow, elevation - elbow, 0.0});
}

void expect_near(const Vec3& a, const Vec3& b, double tol) {
  EXPECT_NEAR(a.x, b.x, tol);
  EXPECT_NEAR(a.y, b.y, tol);
  EXPECT_NEAR(a.z, b.z, tol);
}

class DefaultArm : public ::testing::Test {
 protected:
  Kinematics kin_{default_arm()};
};

TEST_F(DefaultArm, ForwardKinematicsOfKnownPoses) {
  // q = 0: both links horizontal along +x from the shoulder (0.25 m up), probe hanging 0.12 m.
  expect_near(kin_.tip_position(joints({0, 0, 0, 0, 0})), {-0.35 + 0.60, 0.0, 0.25 - 0.12}, 1e-12);
  expect_near(kin_.tool_axis(joints({0, 0, 0, 0, 0})), {0, 0, 1}, 1e-12);
  // Base yaw +90 degrees swings the arm to +y.
  expect_near(kin_.tip_position(joints({kPi / 2, 0, 0, 0, 0})), {-0.35, 0.60, 0.13}, 1e-12);
  // Shoulder -90 degrees: arm straight up, probe pointing along +x at the top.
  expect_near(kin_.tip_position(joints({0, -kPi / 2, 0, 0, 0})), {-0.35 + 0.12, 0.0, 0.85}, 1e-12);
  expect_near(kin_.tool_axis(joints({0, -kPi / 2, 0, 0, 0})), {-1, 0, 0}, 1e-12);
  // Wrist roll turns about the probe axis: the tip does not move.
  expect_near(kin_.tip_position(joints({0.3, -0.5, 1.5, -1.0, 1.2})),
              kin_.tip_position(joints({0.3, -0.5, 1.5, -1.0, -0.7})), 1e-12);
  // The analytic planar solution puts the tip at the table centre at 10 mm, probe vertical.
  const JointVector centre = planar_solution(0.35, 0.010);
  expect_near(kin_.tip_position(centre), {0.0, 0.0, 0.010}, 1e-12);
  expect_near(kin_.tool_axis(centre), {0, 0, 1}, 1e-12);
}

TEST_F(DefaultArm, HomeIsAboveTheTableCentreWithTheProbeVertical) {
  const JointVector home = kin_.spec().home_rad;
  ASSERT_EQ(home.n, 5U);
  EXPECT_TRUE(kin_.within_limits(home));
  expect_near(kin_.tip_position(home), {0.0, 0.0, 0.10}, 1e-5);
  expect_near(kin_.tool_axis(home), {0, 0, 1}, 1e-5);
}

TEST_F(DefaultArm, JacobianMatchesFiniteDifferencesAtRandomPoses) {
  std::mt19937 rng(20261213);
  const ArmSpec& spec = kin_.spec();
  for (int trial = 0; trial < 200; ++trial) {
    JointVector q;
    q.n = spec.joints.size();
    for (std::size_t i = 0; i < q.n; ++i) {
      std::uniform_real_distribution<double> u(spec.joints[i].lower_rad, spec.joints[i].upper_rad);
      q[i] = u(rng);
    }
    double jac[3][kMaxJoints];
    kin_.position_jacobian(q, jac);
    constexpr double kStep = 1e-6;
    for (std::size_t c = 0; c < q.n; ++c) {
      JointVector qp = q, qm = q;
      qp[c] += kStep;
      qm[c] -= kStep;
      const Vec3 d = (kin_.tip_position(qp) - kin_.tip_position(qm)) * (1.0 / (2 * kStep));
      EXPECT_NEAR(jac[0][c], d.x, 1e-8) << "trial " << trial << " joint " << c;
      EXPECT_NEAR(jac[1][c], d.y, 1e-8) << "trial " << trial << " joint " << c;
      EXPECT_NEAR(jac[2][c], d.z, 1e-8) << "trial " << trial << " joint " << c;
    }
    for (std::size_t c = q.n; c < kMaxJoints; ++c) EXPECT_EQ(jac[0][c], 0.0);
  }
}

TEST_F(DefaultArm, InverseReachesTheWholeSquareFromHomeWithTheProbeVertical) {
  const JointVector home = kin_.spec().home_rad;
  int solved = 0;
  for (double z : {0.005, 0.010, 0.030}) {
    for (int ix = -6; ix <= 6; ++ix) {
      for (int iy = -6; iy <= 6; ++iy) {
        const Vec3 target{0.025 * ix, 0.025 * iy, z};
        JointVector q;
        ASSERT_TRUE(kin_.inverse(target, home, q)) << target.x << " " << target.y << " " << z;
        expect_near(kin_.tip_position(q), target, 1e-7);
        const Vec3 a = kin_.tool_axis(q);
        EXPECT_LT(std::hypot(a.x, a.y), 1e-6);
        EXPECT_GT(a.z, 0.0);
        EXPECT_TRUE(kin_.within_limits(q));
        EXPECT_NEAR(q[4], home[4], 1e-12) << "wrist roll must keep the seed's value";
        ++solved;
      }
    }
  }
  EXPECT_EQ(solved, 3 * 13 * 13);
}

TEST_F(DefaultArm, WorkspaceKeepsMarginFromLimitsAndFromAStraightElbow) {
  const ArmSpec& spec = kin_.spec();
  const JointVector home = spec.home_rad;
  double min_margin_rad = 1e9, min_elbow_rad = 1e9;
  for (double z : {0.005, 0.030}) {
    for (double x : {-0.15, 0.0, 0.15}) {
      for (double y : {-0.15, 0.0, 0.15}) {
        JointVector q;
        ASSERT_TRUE(kin_.inverse({x, y, z}, home, q));
        for (std::size_t i = 0; i < 4; ++i) {
          min_margin_rad = std::fmin(min_margin_rad, q[i] - spec.joints[i].lower_rad);
          min_margin_rad = std::fmin(min_margin_rad, spec.joints[i].upper_rad - q[i]);
        }
        min_elbow_rad = std::fmin(min_elbow_rad, q[2]);
      }
    }
  }
  EXPECT_GT(min_margin_rad, 0.3);
  EXPECT_GT(min_elbow_rad, 0.8);  // bent by at least 45 degrees: far from the straight singularity
}

TEST_F(DefaultArm, InverseFollowsAPathSeededFromThePreviousSolutionQuickly) {
  // Like the 1 kHz loop: a circle of radius 0.12 m sampled every 0.25 mm.
  JointVector q = kin_.spec().home_rad;
  JointVector next;
  ASSERT_TRUE(kin_.inverse({0.12, 0.0, 0.010}, q, next));
  q = next;
  const int steps = kTimingMeaningful ? 3000 : 300;
  const auto start = std::chrono::steady_clock::now();
  for (int k = 1; k <= steps; ++k) {
    const double a = 2 * kPi * k / steps;
    const Vec3 target{0.12 * std::cos(a), 0.12 * std::sin(a), 0.010};
    ASSERT_TRUE(kin_.inverse(target, q, next)) << "step " << k;
    q = next;
  }
  const double us_per_call =
      std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - start).count() /
      steps;
  std::printf("IK seeded from the previous set-point: %.2f us per call\n", us_per_call);
  if (kTimingMeaningful) {
    EXPECT_LT(us_per_call, 20.0);  // about 1.5 us measured; loose for load
  }
  expect_near(kin_.tip_position(q), {0.12, 0.0, 0.010}, 1e-7);
}

TEST_F(DefaultArm, RealTimeCallsDoNotAllocate) {
  const JointVector home = kin_.spec().home_rad;
  JointVector q;
  double jac[3][kMaxJoints];
  double sink = 0.0;
  test::allocations::reset();
  test::allocations::arm();
  for (int k = 0; k < 100; ++k) {
    const Vec3 target{0.001 * k, -0.001 * k, 0.010};
    sink += kin_.inverse(target, home, q) ? 1.0 : 0.0;
    sink += kin_.tip_position(q).x + kin_.tool_axis(q).z;
    kin_.position_jacobian(q, jac);
    sink += jac[0][0] + kin_.compliance_xy(q).xx + (kin_.within_limits(q) ? 1.0 : 0.0);
  }
  test::allocations::disarm();
  EXPECT_EQ(test::allocations::counted(), 0);
  EXPECT_GT(sink, 100.0);
  // The counter itself works.
  test::allocations::arm();
  double* volatile probe = new double(1.0);  // volatile: the pair may not be elided
  test::allocations::disarm();
  delete probe;
  EXPECT_EQ(test::allocations::counted(), 1);
}

TEST_F(DefaultArm, InverseFromHomeToAFarCornerIsFast) {
  const JointVector home = kin_.spec().home_rad;
  JointVector q;
  const int calls = kTimingMeaningful ? 2000 : 20;
  const auto start = std::chrono::steady_clock::now();
  int ok = 0;
  for (int k = 0; k < calls; ++k) ok += kin_.inverse({0.15, 0.15, 0.005}, home, q) ? 1 : 0;
  const double us_per_call =
      std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - start).count() /
      calls;
  std::printf("IK from home to the far corner: %.2f us per call\n", us_per_call);
  EXPECT_EQ(ok, calls);
  if (kTimingMeaningful) {
    EXPECT_LT(us_per_call, 50.0);  // about 3.5 us measured; loose for load
  }
}

TEST_F(DefaultArm, InverseRejectsUnreachableTargets) {
  const JointVector home = kin_.spec().home_rad;
  JointVector q;
  EXPECT_FALSE(kin_.inverse({1.0, 0.0, 0.010}, home, q));  // 1.35 m from the base
  EXPECT_FALSE(kin_.inverse({0.0, 1.0, 0.010}, home, q));
  EXPECT_FALSE(kin_.inverse({0.30, 0.0, 0.010}, home, q));  // needs a straight elbow and more
  EXPECT_FALSE(kin_.inverse({0.0, 0.0, -0.5}, home, q));    // below the table, out of reach
  EXPECT_FALSE(kin_.inverse({NAN, 0.0, 0.010}, home, q));
  JointVector short_seed = joints({0.0, -0.8});
  EXPECT_FALSE(kin_.inverse({0.0, 0.0, 0.010}, short_seed, q));
}

TEST_F(DefaultArm, InverseRejectsTargetsThatNeedAJointOutsideItsLimits) {
  // 0.35 m from the base at 1.5 rad of yaw: within reach of the links, but yaw is limited to 1.3.
  const Vec3 target{-0.35 + 0.35 * std::cos(1.5), 0.35 * std::sin(1.5), 0.010};
  JointVector q;
  EXPECT_FALSE(kin_.inverse(target, kin_.spec().home_rad, q));
  // The same distance at 1.2 rad is fine.
  const Vec3 inside{-0.35 + 0.35 * std::cos(1.2), 0.35 * std::sin(1.2), 0.010};
  EXPECT_TRUE(kin_.inverse(inside, kin_.spec().home_rad, q));
}

TEST_F(DefaultArm, WithinLimitsChecksEveryJointAndTheCount) {
  JointVector q = kin_.spec().home_rad;
  EXPECT_TRUE(kin_.within_limits(q));
  q[2] = kin_.spec().joints[2].lower_rad - 1e-9;
  EXPECT_FALSE(kin_.within_limits(q));
  q = kin_.spec().home_rad;
  q[0] = kin_.spec().joints[0].upper_rad + 1e-9;
  EXPECT_FALSE(kin_.within_limits(q));
  q = kin_.spec().home_rad;
  q[3] = NAN;
  EXPECT_FALSE(kin_.within_limits(q));
  q = kin_.spec().home_rad;
  q.n = 4;
  EXPECT_FALSE(kin_.within_limits(q));
}

TEST_F(DefaultArm, ComplianceAtTheCentreIsRadiallySofterAndInTheDesignedRanges) {
  JointVector q;
  ASSERT_TRUE(kin_.inverse({0.0, 0.0, 0.010}, kin_.spec().home_rad, q));
  const Mat2 c = kin_.compliance_xy(q);
  std::printf("compliance at the centre: xx %.4f  yy %.4f  xy %.5f mm/N\n", c.xx * 1e3, c.yy * 1e3,
              c.xy * 1e3);
  EXPECT_GE(c.xx, 0.25e-3);  // radial (the base stands on the -x side)
  EXPECT_LE(c.xx, 0.35e-3);
  EXPECT_GE(c.yy, 0.10e-3);  // tangential
  EXPECT_LE(c.yy, 0.15e-3);
  EXPECT_GT(c.xx, c.yy);
  EXPECT_LT(std::fabs(c.xy), 1e-9);
  EXPECT_EQ(c.xy, c.yx);
}

TEST_F(DefaultArm, ComplianceIsJKinvJtPlusProbeComplianceAtRandomPoses) {
  std::mt19937 rng(7);
  const ArmSpec& spec = kin_.spec();
  for (int trial = 0; trial < 50; ++trial) {
    JointVector q;
    q.n = spec.joints.size();
    for (std::size_t i = 0; i < q.n; ++i) {
      std::uniform_real_distribution<double> u(spec.joints[i].lower_rad, spec.joints[i].upper_rad);
      q[i] = u(rng);
    }
    // Deflection under a unit force by finite joint deflections tau = J^T f, dq = tau / k.
    for (Vec2 f : {Vec2{1, 0}, Vec2{0, 1}, Vec2{0.6, -0.8}}) {
      double jac[3][kMaxJoints];
      kin_.position_jacobian(q, jac);
      constexpr double kScale = 1e-6;  // small force scale so the deflection stays linear
      JointVector qd = q;
      for (std::size_t i = 0; i < q.n; ++i) {
        qd[i] += kScale * (jac[0][i] * f.x + jac[1][i] * f.y) / spec.joints[i].stiffness_nm_per_rad;
      }
      const Vec3 d = (kin_.tip_position(qd) - kin_.tip_position(q)) * (1.0 / kScale);
      const Vec2 expected = kin_.compliance_xy(q) * f;
      EXPECT_NEAR(expected.x, d.x + f.x / spec.probe_stiffness_n_per_m, 1e-9);
      EXPECT_NEAR(expected.y, d.y + f.y / spec.probe_stiffness_n_per_m, 1e-9);
    }
  }
}

TEST_F(DefaultArm, AThreeNewtonContactShrinksAnOutlineByMoreThanHalfAMillimetreOnAverage) {
  // Mean over directions of n^T C n is trace(C)/2; averaged over the working square.
  double sum_m = 0.0;
  int count = 0;
  JointVector q;
  for (int ix = -3; ix <= 3; ++ix) {
    for (int iy = -3; iy <= 3; ++iy) {
      ASSERT_TRUE(kin_.inverse({0.05 * ix, 0.05 * iy, 0.010}, kin_.spec().home_rad, q));
      const Mat2 c = kin_.compliance_xy(q);
      sum_m += 3.0 * (c.xx + c.yy) / 2.0;
      ++count;
    }
  }
  EXPECT_GE(sum_m / count, 0.6e-3);
}

/// The default arm with a dead band in every joint (whole widths 0.05-0.1 degree; numbers of
/// no cell).
ArmSpec worn_arm() {
  ArmSpec a = default_arm();
  const double band_deg[] = {0.06, 0.1, 0.08, 0.05, 0.06, 0.06, 0.06, 0.06};
  for (std::size_t i = 0; i < a.joints.size(); ++i)
    a.joints[i].dead_band_rad = band_deg[i] * kPi / 180.0;
  return a;
}

TEST(DeadBand, TheCompensatedPointWithTheBandIsWhereTheLoadedLinksPutTheTip) {
  // The truth by another road: each loaded link turned by its whole half band towards its load
  // torque (the force well above the side's smoothing), the walked chain's tip, plus the
  // springs' C(q) F; against it FK + deflection_xy with the band, and the same without it.
  const Kinematics worn(worn_arm());
  const Kinematics tight(default_arm());
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> pos(-0.12, 0.12), angle(-kPi, kPi);
  double worst_with_m = 0.0, least_without_m = 1.0;
  for (int trial = 0; trial < 40; ++trial) {
    JointVector q;
    ASSERT_TRUE(worn.inverse({pos(rng), pos(rng), 0.010}, worn.spec().home_rad, q));
    double jac[3][kMaxJoints];
    worn.position_jacobian(q, jac);
    // A force that loads every joint with a lever well past the side's smoothing (a joint
    // nearly square to it sits inside the smoothing: the next test's case).
    Vec2 f_probe_n;
    for (bool clear = false; !clear;) {
      const double a = angle(rng);
      f_probe_n = Vec2{std::cos(a), std::sin(a)} * 4.0;
      clear = true;
      for (std::size_t i = 0; i < q.n; ++i) {
        const Vec2 lever{jac[0][i], jac[1][i]};
        if (lever.norm() > 1e-3 && std::fabs(lever.dot(f_probe_n)) < 1.5 * lever.norm())
          clear = false;
      }
    }
    JointVector q_link = q;
    Vec2 band_m;  // J b: what the band moves the tip by, to first order
    for (std::size_t i = 0; i < q.n; ++i) {
      const Vec2 lever{jac[0][i], jac[1][i]};
      const double torque_nm = lever.dot(f_probe_n);
      const double half_rad = 0.5 * worn.spec().joints[i].dead_band_rad;
      q_link[i] += torque_nm > 0.0 ? half_rad : -half_rad;
      band_m += lever * (torque_nm > 0.0 ? half_rad : -half_rad);
    }
    const Vec2 truth_m = worn.tip_position(q_link).xy() + worn.compliance_xy(q) * f_probe_n;
    const Vec2 with_m = worn.tip_position(q).xy() + worn.deflection_xy(q, f_probe_n);
    const Vec2 without_m = tight.tip_position(q).xy() + tight.deflection_xy(q, f_probe_n);
    worst_with_m = std::max(worst_with_m, (with_m - truth_m).norm());
    least_without_m = std::min(least_without_m, (without_m - truth_m).norm());
    // Without the band the point is off by J b (up to the chain's curvature over the band).
    EXPECT_NEAR((truth_m - without_m).x, band_m.x, 3e-6) << trial;
    EXPECT_NEAR((truth_m - without_m).y, band_m.y, 3e-6) << trial;
  }
  std::printf("dead band: worst error with it %.4f mm, least without %.4f mm\n", worst_with_m * 1e3,
              least_without_m * 1e3);
  // The smoothing of a lightly loaded joint's side and the chain's curvature: micrometres.
  EXPECT_LT(worst_with_m, 1.5e-6);
  EXPECT_GT(least_without_m, 0.1e-3);
}

TEST(DeadBand, ASmallLoadMovesTheTipLittleAndNoBandChangesNothing) {
  const Kinematics worn(worn_arm());
  const Kinematics tight(default_arm());
  JointVector q;
  ASSERT_TRUE(worn.inverse({0.05, -0.03, 0.010}, worn.spec().home_rad, q));
  // No jump through zero load: a hundredth of the smoothing force leaves the tip on the band's
  // centre to within a few percent of the band's lever.
  const Vec2 tiny = worn.dead_band_xy(q, Vec2{0.6, 0.8} * 5e-4);
  const Vec2 full = worn.dead_band_xy(q, Vec2{0.6, 0.8} * 5.0);
  EXPECT_GT(full.norm(), 0.1e-3);
  EXPECT_LT(tiny.norm(), 0.03 * full.norm());
  EXPECT_EQ(worn.dead_band_xy(q, Vec2{}).norm(), 0.0);
  // Opposite loads, opposite sides.
  const Vec2 back = worn.dead_band_xy(q, Vec2{0.6, 0.8} * -5.0);
  EXPECT_NEAR(back.x, -full.x, 1e-12);
  EXPECT_NEAR(back.y, -full.y, 1e-12);
  // An arm without bands: the deflection is C(q) F, bit for bit.
  for (Vec2 f : {Vec2{3, 0}, Vec2{-1, 2}, Vec2{0.02, -0.01}}) {
    const Vec2 d = tight.deflection_xy(q, f), c = tight.compliance_xy(q) * f;
    EXPECT_EQ(d.x, c.x);
    EXPECT_EQ(d.y, c.y);
    EXPECT_EQ(tight.dead_band_xy(q, f).norm(), 0.0);
  }
}

TEST(DeadBand, IsRealTimeSafeAndRefusesANegativeOrNonFiniteBand) {
  const Kinematics worn(worn_arm());
  const JointVector home = worn.spec().home_rad;
  double sink = 0.0;
  test::allocations::reset();
  test::allocations::arm();
  for (int k = 0; k < 100; ++k) sink += worn.deflection_xy(home, Vec2{1.0, 0.01 * k}).x;
  test::allocations::disarm();
  EXPECT_EQ(test::allocations::counted(), 0);
  EXPECT_NE(sink, 0.0);
  for (double bad : {-1e-4, static_cast<double>(NAN), static_cast<double>(INFINITY)}) {
    ArmSpec a = default_arm();
    a.joints[2].dead_band_rad = bad;
    try {
      (void)Kinematics(a);
      ADD_FAILURE() << "accepted dead band " << bad;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("dead_band_rad"), std::string::npos) << e.what();
    }
  }
}

TEST(Kinematics, RejectsArmsWithoutJointsOrWithTooMany) {
  ArmSpec empty;
  EXPECT_THROW(Kinematics{empty}, std::invalid_argument);
  ArmSpec many;
  many.joints.resize(kMaxJoints + 1);
  for (auto& j : many.joints) {
    j.lower_rad = -1;
    j.upper_rad = 1;
  }
  EXPECT_THROW(Kinematics{many}, std::invalid_argument);
  ArmSpec zero_axis;
  zero_axis.joints.resize(1);
  zero_axis.joints[0].axis = {0, 0, 0};
  EXPECT_THROW(Kinematics{zero_axis}, std::invalid_argument);
}

TEST(Kinematics, HandlesAGeneralChainWithRotatedOriginsAndBaseYaw) {
  // A planar 3-link arm whose joints turn about rotated frames: the IK must still find the
  // probe-vertical solution, and FK must agree with the composition written out by hand.
  ArmSpec spec;
  spec.name = "yawed";
  spec.base_xyz_m = {0.1, -0.2, 0.05};
  spec.base_yaw_rad = kPi / 2;  // the arm reaches along +y of the table
  JointSpec j;
  j.lower_rad = -3;
  j.upper_rad = 3;
  j.name = "yaw";
  j.axis = {0, 0, 2};  // not unit: the constructor normalises
  spec.joints.push_back(j);
  j.name = "pitch1";
  j.origin_xyz_m = {0, 0, 0.3};
  j.origin_rpy_rad = {kPi / 2, 0, 0};  // joint frame turned so its z axis is the old -y
  j.axis = {0, 0, -1};                 // i.e. about +y of the parent
  spec.joints.push_back(j);
  j.name = "pitch2";
  j.origin_xyz_m = {0.25, 0, 0};
  j.origin_rpy_rad = {0, 0, 0};
  spec.joints.push_back(j);
  j.name = "pitch3";
  j.origin_xyz_m = {0.25, 0, 0};
  spec.joints.push_back(j);
  spec.tool_offset_m = {0.0, -0.1, 0.0};  // in the rotated frame: -y is the parent's -z
  spec.home_rad = joints({0, -0.5, 1.5, -1.0});
  const Kinematics kin(spec);
  // q = 0: base at (0.1,-0.2,0.05) facing +y; shoulder 0.3 up; links along +y; probe 0.1 down.
  expect_near(kin.tip_position(joints({0, 0, 0, 0})), {0.1, -0.2 + 0.5, 0.05 + 0.3 - 0.1}, 1e-12);
  expect_near(kin.tool_axis(joints({0, 0, 0, 0})), {0, 0, 1}, 1e-12);
  JointVector q;
  ASSERT_TRUE(kin.inverse({0.0, 0.1, 0.0}, spec.home_rad, q));
  expect_near(kin.tip_position(q), {0.0, 0.1, 0.0}, 1e-7);
  EXPECT_LT(std::hypot(kin.tool_axis(q).x, kin.tool_axis(q).y), 1e-6);
}

}  // namespace
}  // namespace contourd::tracker
