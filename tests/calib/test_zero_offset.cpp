// Joint zero offsets in the kinematics: the model's joint angle is the encoder reading plus the
// offset; everything public takes and returns encoder angles.

#include <gtest/gtest.h>

#include <cmath>

#include "contourd/tracker/kinematics.hpp"

namespace contourd::tracker {
namespace {

JointVector plus(JointVector q, const ArmSpec& a) {
  for (std::size_t j = 0; j < q.n; ++j) q[j] += a.joints[j].zero_offset_rad;
  return q;
}

class ZeroOffset : public ::testing::Test {
 protected:
  ZeroOffset() {
    offset = default_arm();
    const double z[] = {2e-3, -1.5e-3, 3e-3, -2.5e-3, 1e-3};
    for (std::size_t j = 0; j < offset.joints.size(); ++j) offset.joints[j].zero_offset_rad = z[j];
  }
  const ArmSpec nominal = default_arm();
  ArmSpec offset;
  JointVector q = default_arm().home_rad;
};

TEST_F(ZeroOffset, ForwardKinematicsJacobianAndComplianceTurnByTheOffset) {
  const Kinematics kn(nominal), ko(offset);
  q[4] = 0.3;
  const JointVector q_link = plus(q, offset);
  const Vec3 a = ko.tip_position(q), b = kn.tip_position(q_link);
  EXPECT_NEAR(a.x, b.x, 1e-15);
  EXPECT_NEAR(a.y, b.y, 1e-15);
  EXPECT_NEAR(a.z, b.z, 1e-15);
  EXPECT_GT((a - kn.tip_position(q)).norm(), 1e-4);  // the offsets do move the tip
  double ja[3][kMaxJoints], jb[3][kMaxJoints];
  ko.position_jacobian(q, ja);
  kn.position_jacobian(q_link, jb);
  for (int r = 0; r < 3; ++r) {
    for (std::size_t c = 0; c < kMaxJoints; ++c) EXPECT_NEAR(ja[r][c], jb[r][c], 1e-15);
  }
  EXPECT_NEAR(ko.compliance_xy(q).xx, kn.compliance_xy(q_link).xx, 1e-18);
  EXPECT_NEAR(ko.tool_axis(q).x, kn.tool_axis(q_link).x, 1e-15);
}

TEST_F(ZeroOffset, InverseReturnsEncoderAngles) {
  const Kinematics ko(offset), kn(nominal);
  const Vec3 target{0.05, -0.08, 0.012};
  JointVector qo, qn;
  ASSERT_TRUE(ko.inverse(target, q, qo));
  ASSERT_TRUE(kn.inverse(target, q, qn));
  EXPECT_NEAR((ko.tip_position(qo) - target).norm(), 0.0, 1e-7);
  // The encoders read the link angles less the offsets (the roll is free and keeps the seed).
  for (std::size_t j = 0; j + 1 < qo.n; ++j) {
    EXPECT_NEAR(qo[j], qn[j] - offset.joints[j].zero_offset_rad, 1e-6) << j;
  }
}

TEST_F(ZeroOffset, LimitsAreOnEncoderAngles) {
  ArmSpec a = offset;
  a.joints[0].zero_offset_rad = 0.5;
  const Kinematics k(a);
  JointVector at = q;
  at[0] = a.joints[0].upper_rad;
  EXPECT_TRUE(k.within_limits(at));
  at[0] = a.joints[0].upper_rad + 1e-6;
  EXPECT_FALSE(k.within_limits(at));
}

}  // namespace
}  // namespace contourd::tracker
