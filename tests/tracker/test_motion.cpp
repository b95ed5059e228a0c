// The motion executor on its own: the trapezoidal profile, a Cartesian move reaching its target
// on an arm that follows its set-point, the reads after a move, the guard, and the two failures.
#include <gtest/gtest.h>

#include <cmath>

#include "contourd/tracker/kinematics.hpp"
#include "motion.hpp"

namespace contourd::tracker::detail {
namespace {

constexpr double kTickS = 0.001;

TEST(MotionProfile, IsTriangularWhenThePathIsTooShortToReachTheSpeed) {
  Profile pr;
  pr.plan(0.001, 0.1, 0.5);  // reaching 0.1 m/s would take 20 mm
  EXPECT_LT(pr.v_peak_m_s, 0.1);
  EXPECT_NEAR(pr.t_total_s, 2.0 * pr.t_acc_s, 1e-12);
  EXPECT_NEAR(pr.s_m(pr.t_total_s), 0.001, 1e-15);
  EXPECT_NEAR(pr.s_m(pr.t_acc_s), 0.0005, 1e-12);  // half way at the peak
}

TEST(MotionProfile, IsTrapezoidalOnALongPathAndCoversItMonotonically) {
  Profile pr;
  pr.plan(0.1, 0.1, 0.5);
  EXPECT_DOUBLE_EQ(pr.v_peak_m_s, 0.1);
  EXPECT_NEAR(pr.t_total_s, 2.0 * 0.2 + (0.1 - 0.02) / 0.1, 1e-12);
  double s_prev = 0.0;
  for (double t = 0.0; t <= pr.t_total_s + 0.01; t += 0.001) {
    const double s = pr.s_m(t);
    EXPECT_GE(s, s_prev - 1e-15);
    EXPECT_LE(s - s_prev, 0.1 * 0.001 + 1e-12);  // never faster than v_peak
    s_prev = s;
  }
  EXPECT_DOUBLE_EQ(pr.s_m(pr.t_total_s + 1.0), 0.1);
  EXPECT_DOUBLE_EQ(pr.s_m(-1.0), 0.0);
}

class MotionExecutorTest : public ::testing::Test {
 protected:
  MotionExecutorTest() : arm_(default_arm()), motion_(arm_, params_) {
    sp_.q_rad = arm_.spec().home_rad;
    EXPECT_TRUE(set_cartesian(arm_, start_m_, sp_));
  }
  /// Runs ticks with the arm exactly at its set-point until the move is no longer running.
  MoveStatus run_following(double& t_s, int max_ticks, bool fresh = false, Vec2 f_n = {}) {
    MoveStatus st = MoveStatus::kRunning;
    std::uint64_t seq = 0;
    for (int i = 0; i < max_ticks && st == MoveStatus::kRunning; ++i) {
      t_s += kTickS;
      JointVector q = sp_.q_rad;
      if (fresh) ++seq;
      st = motion_.run(MotionInput{t_s, &q, fresh, f_n, seq}, sp_);
    }
    return st;
  }

  Kinematics arm_;
  TrackerParams params_;
  MotionExecutor motion_;
  SetPoint sp_;
  Vec3 start_m_{-0.05, 0.0, 0.03};
};

TEST_F(MotionExecutorTest, ACartesianMoveReachesItsTargetAfterTheProfileAndTheSettle) {
  const Vec3 to_m{-0.05, 0.02, 0.03};
  double t_s = 0.0;
  motion_.begin_cartesian(sp_, to_m, 0.1, 0.5, 0.05, 0, t_s);
  const double t_profile_s = motion_.move().profile.t_total_s;
  EXPECT_EQ(run_following(t_s, 5000), MoveStatus::kDone);
  EXPECT_NEAR((sp_.p_m - to_m).norm(), 0.0, 1e-12);
  EXPECT_NEAR((arm_.tip_position(sp_.q_rad) - to_m).norm(), 0.0, 1e-6);
  EXPECT_GE(t_s, t_profile_s + 0.05 - 1e-9);
  EXPECT_LT(t_s, t_profile_s + 0.05 + 0.01);
  EXPECT_EQ(motion_.failure(), MoveFailure::kNone);
}

TEST_F(MotionExecutorTest, AMoveWithReadsAveragesThatManyFreshSamples) {
  double t_s = 0.0;
  motion_.begin_cartesian(sp_, sp_.p_m, 0.1, 0.5, 0.0, 4, t_s);
  EXPECT_EQ(run_following(t_s, 100, true, Vec2{1.5, -2.0}), MoveStatus::kDone);
  EXPECT_EQ(motion_.move().reads, 4);
  EXPECT_NEAR(motion_.move().f_avg_n.x, 1.5, 1e-12);
  EXPECT_NEAR(motion_.move().f_avg_n.y, -2.0, 1e-12);
}

TEST_F(MotionExecutorTest, AGuardedMoveStopsWhereTheForceExceedsTheGuard) {
  double t_s = 0.0;
  motion_.begin_cartesian(sp_, Vec3{-0.05, 0.02, 0.03}, 0.1, 0.5, 0.0, 0, t_s, 2.0);
  EXPECT_EQ(run_following(t_s, 5000, true, Vec2{3.0, 0.0}), MoveStatus::kDone);
  EXPECT_TRUE(motion_.move().guarded);
  EXPECT_NEAR((sp_.p_m - start_m_).norm(), 0.0, 1e-12);  // stopped before the first step
}

TEST_F(MotionExecutorTest, AnArmThatDoesNotFollowTimesOutAfterTheDeadline) {
  double t_s = 0.0;
  const JointVector stuck = sp_.q_rad;
  motion_.begin_cartesian(sp_, Vec3{-0.05, 0.01, 0.03}, 0.1, 0.5, 0.0, 0, t_s);
  const double deadline_s = motion_.move().deadline_s;
  MoveStatus st = MoveStatus::kRunning;
  while (st == MoveStatus::kRunning && t_s < 10.0) {
    t_s += kTickS;
    st = motion_.run(MotionInput{t_s, &stuck, false, {}, 0}, sp_);
  }
  EXPECT_EQ(st, MoveStatus::kFailed);
  EXPECT_EQ(motion_.failure(), MoveFailure::kTimeout);
  EXPECT_GT(t_s, deadline_s);
  EXPECT_LT(t_s, deadline_s + 2 * kTickS);
}

TEST_F(MotionExecutorTest, AMoveOutOfReachFailsWithTheTargetItCouldNotReach) {
  double t_s = 0.0;
  motion_.begin_cartesian(sp_, Vec3{-5.0, 0.0, 0.03}, 0.1, 0.5, 0.0, 0, t_s);
  EXPECT_EQ(run_following(t_s, 100000), MoveStatus::kFailed);
  EXPECT_EQ(motion_.failure(), MoveFailure::kWorkspace);
  EXPECT_LT(motion_.failed_target_m().x, start_m_.x);
  EXPECT_GT(motion_.failed_target_m().x, -5.0);
}

TEST_F(MotionExecutorTest, AJointMoveEndsExactlyAtItsTargetJoints) {
  double t_s = 0.0;
  JointVector to = sp_.q_rad;
  to[0] += 0.1;
  motion_.begin_joint(sp_, to, 0.3, t_s);
  EXPECT_EQ(run_following(t_s, 1000), MoveStatus::kDone);
  for (std::size_t i = 0; i < to.n; ++i) EXPECT_NEAR(sp_.q_rad[i], to[i], 1e-12) << i;
  EXPECT_NEAR((sp_.p_m - arm_.tip_position(to)).norm(), 0.0, 1e-12);
}

}  // namespace
}  // namespace contourd::tracker::detail
