#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "contourd/arm_model/rigid_body.hpp"

namespace contourd::rigid_body {
namespace {

constexpr double kTol = 1e-12;
constexpr double kHalfPi = std::numbers::pi / 2.0;

TEST(RigidBody, RpyRotationRollsAboutXThenPitchesAboutYThenYawsAboutZ) {
  // A quarter yaw takes x to y; a quarter roll takes y to z.
  const Eigen::Vector3d x_yawed = rpy_rotation(0.0, 0.0, kHalfPi) * Eigen::Vector3d::UnitX();
  EXPECT_NEAR((x_yawed - Eigen::Vector3d::UnitY()).norm(), 0.0, kTol);
  const Eigen::Vector3d y_rolled = rpy_rotation(kHalfPi, 0.0, 0.0) * Eigen::Vector3d::UnitY();
  EXPECT_NEAR((y_rolled - Eigen::Vector3d::UnitZ()).norm(), 0.0, kTol);
  // Fixed axes: roll first, so y -> z (roll) -> z (yaw leaves z alone).
  const Eigen::Vector3d both = rpy_rotation(kHalfPi, 0.0, kHalfPi) * Eigen::Vector3d::UnitY();
  EXPECT_NEAR((both - Eigen::Vector3d::UnitZ()).norm(), 0.0, kTol);
}

TEST(RigidBody, RotationRpyInvertsRpyRotationAwayFromGimbalLock) {
  const tracker::Vec3 rpy{0.3, -0.7, 2.1};
  const tracker::Vec3 back = rotation_rpy(rpy_rotation(rpy));
  EXPECT_NEAR(back.x, rpy.x, kTol);
  EXPECT_NEAR(back.y, rpy.y, kTol);
  EXPECT_NEAR(back.z, rpy.z, kTol);
}

TEST(RigidBody, AxisRotationMatchesEigensAngleAxis) {
  const Eigen::Vector3d axis = Eigen::Vector3d(1.0, -2.0, 0.5).normalized();
  const Eigen::Matrix3d expected = Eigen::AngleAxisd(0.8, axis).toRotationMatrix();
  EXPECT_NEAR((axis_rotation(axis, 0.8) - expected).norm(), 0.0, kTol);
  EXPECT_EQ(axis_rotation(axis, 0.0), Eigen::Matrix3d::Identity());
}

TEST(RigidBody, BaseFrameThenJointOriginThenJointMotionComposeIntoTheLinkFrame) {
  tracker::ArmSpec arm;
  arm.base_xyz_m = {1.0, 0.0, 0.0};
  arm.base_yaw_rad = kHalfPi;
  tracker::JointSpec joint;
  joint.origin_xyz_m = {0.0, 0.0, 0.5};
  joint.origin_rpy_rad = {0.0, 0.0, 0.0};
  const Frame link =
      base_frame(arm) * joint_origin(joint) * joint_motion(Eigen::Vector3d::UnitZ(), kHalfPi);
  // The link origin is the joint origin in the table frame; its x axis is yawed twice (-x).
  EXPECT_NEAR((link.translation() - Eigen::Vector3d(1.0, 0.0, 0.5)).norm(), 0.0, kTol);
  EXPECT_NEAR((link.linear() * Eigen::Vector3d::UnitX() + Eigen::Vector3d::UnitX()).norm(), 0.0,
              kTol);
  EXPECT_NEAR((link * Eigen::Vector3d(1.0, 0.0, 0.0) - Eigen::Vector3d(0.0, 0.0, 0.5)).norm(), 0.0,
              kTol);
}

}  // namespace
}  // namespace contourd::rigid_body
