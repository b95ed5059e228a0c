// parse_urdf(): what it reads, what it folds, what it rejects; and the shipped default arm.

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>
#include <string>

#include "contourd/tracker/kinematics.hpp"

namespace contourd::tracker {
namespace {

using ::testing::HasSubstr;

std::string revolute(const std::string& name, const std::string& parent, const std::string& child,
                     const std::string& xyz = "0 0 0.1", const std::string& extra = "") {
  return "<joint name=\"" + name + "\" type=\"revolute\"><parent link=\"" + parent +
         "\"/><child link=\"" + child + "\"/><origin xyz=\"" + xyz +
         "\" rpy=\"0 0 0\"/><axis xyz=\"0 1 0\"/>"
         "<limit lower=\"-2\" upper=\"2\" effort=\"10\" velocity=\"1.2\"/>" +
         extra + "</joint>";
}

std::string fixed(const std::string& name, const std::string& parent, const std::string& child,
                  const std::string& xyz, const std::string& rpy = "0 0 0") {
  return "<joint name=\"" + name + "\" type=\"fixed\"><parent link=\"" + parent +
         "\"/><child link=\"" + child + "\"/><origin xyz=\"" + xyz + "\" rpy=\"" + rpy +
         "\"/></joint>";
}

std::string link(const std::string& name, const std::string& inertial = "") {
  return "<link name=\"" + name + "\">" + inertial + "</link>";
}

std::string robot(const std::string& body) {
  return "<?xml version=\"1.0\"?><robot name=\"test_arm\">" + body + "</robot>";
}

/// base -> j1 -> a -> j2 -> b -> fixed -> probe_tip
std::string two_joint_arm(const std::string& top = "", const std::string& j1_extra = "") {
  return robot(top + link("base") + link("a") + link("b") + link("probe_tip") +
               revolute("j1", "base", "a", "0 0 0.1", j1_extra) +
               revolute("j2", "a", "b", "0.2 0 0") + fixed("tip", "b", "probe_tip", "0 0 -0.05"));
}

std::string message_of(const std::string& xml, const std::string& tool = "probe_tip") {
  try {
    (void)parse_urdf(xml, tool);
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "(no exception)";
}

TEST(ParseUrdf, ReadsAMinimalChainAndKeepsDefaultsWhereUrdfIsSilent) {
  const ArmSpec arm = parse_urdf(two_joint_arm());
  EXPECT_EQ(arm.name, "test_arm");
  ASSERT_EQ(arm.joints.size(), 2U);
  EXPECT_EQ(arm.joints[0].name, "j1");
  EXPECT_EQ(arm.joints[1].name, "j2");
  EXPECT_DOUBLE_EQ(arm.joints[1].origin_xyz_m.x, 0.2);
  EXPECT_DOUBLE_EQ(arm.joints[1].axis.y, 1.0);
  EXPECT_DOUBLE_EQ(arm.joints[0].lower_rad, -2.0);
  EXPECT_DOUBLE_EQ(arm.joints[0].upper_rad, 2.0);
  EXPECT_DOUBLE_EQ(arm.joints[0].velocity_limit_rad_s, 1.2);
  EXPECT_DOUBLE_EQ(arm.joints[0].effort_limit_nm, 10.0);
  const JointSpec defaults;
  EXPECT_EQ(arm.joints[0].stiffness_nm_per_rad, defaults.stiffness_nm_per_rad);
  EXPECT_EQ(arm.joints[0].damping_nms_per_rad, defaults.damping_nms_per_rad);
  EXPECT_EQ(arm.joints[0].child_mass_kg, defaults.child_mass_kg);
  const ArmSpec arm_defaults;
  EXPECT_EQ(arm.tip_radius_m, arm_defaults.tip_radius_m);
  EXPECT_EQ(arm.probe_stiffness_n_per_m, arm_defaults.probe_stiffness_n_per_m);
  EXPECT_EQ(arm.base_xyz_m.x, 0.0);
  EXPECT_DOUBLE_EQ(arm.tool_offset_m.z, -0.05);
  ASSERT_EQ(arm.home_rad.n, 2U);
  EXPECT_EQ(arm.home_rad[0], 0.0);
}

TEST(ParseUrdf, ReadsTheContourdElements) {
  const ArmSpec arm = parse_urdf(two_joint_arm(
      "<contourd base_xyz_m=\"-0.3 0.01 0.02\" base_yaw_rad=\"0.5\" tip_radius_m=\"0.003\" "
      "probe_stiffness_n_per_m=\"15000\" home_rad=\"0.1 -0.2\"/>",
      "<contourd stiffness_nm_per_rad=\"750\" damping_nms_per_rad=\"0.5\"/>"));
  EXPECT_DOUBLE_EQ(arm.base_xyz_m.x, -0.3);
  EXPECT_DOUBLE_EQ(arm.base_xyz_m.y, 0.01);
  EXPECT_DOUBLE_EQ(arm.base_xyz_m.z, 0.02);
  EXPECT_DOUBLE_EQ(arm.base_yaw_rad, 0.5);
  EXPECT_DOUBLE_EQ(arm.tip_radius_m, 0.003);
  EXPECT_DOUBLE_EQ(arm.probe_stiffness_n_per_m, 15000.0);
  EXPECT_DOUBLE_EQ(arm.home_rad[0], 0.1);
  EXPECT_DOUBLE_EQ(arm.home_rad[1], -0.2);
  EXPECT_DOUBLE_EQ(arm.joints[0].stiffness_nm_per_rad, 750.0);
  EXPECT_DOUBLE_EQ(arm.joints[0].damping_nms_per_rad, 0.5);
  EXPECT_EQ(arm.joints[1].stiffness_nm_per_rad, JointSpec{}.stiffness_nm_per_rad);
}

TEST(ParseUrdf, FoldsFixedJointsIntoTheNextOriginAndTheirLinksIntoTheMovingBody) {
  // base -> j1 -> a -> fixed(0 0 0.1, yaw 90 deg) -> m -> j2(0.2 0 0) -> b -> fixed -> probe_tip
  const std::string inertial_a =
      "<inertial><origin xyz=\"0 0 0\"/><mass value=\"1.0\"/>"
      "<inertia ixx=\"0.01\" ixy=\"0\" ixz=\"0\" iyy=\"0.01\" iyz=\"0\" izz=\"0.01\"/></inertial>";
  const std::string inertial_m =
      "<inertial><origin xyz=\"0 0 0\"/><mass value=\"3.0\"/>"
      "<inertia ixx=\"0\" ixy=\"0\" ixz=\"0\" iyy=\"0\" iyz=\"0\" izz=\"0\"/></inertial>";
  const ArmSpec arm = parse_urdf(
      robot(link("base") + link("a", inertial_a) + link("m", inertial_m) + link("b") +
            link("probe_tip") + revolute("j1", "base", "a", "0 0 0.1") +
            fixed("mount", "a", "m", "0 0 0.1", "0 0 1.5707963267948966") +
            revolute("j2", "m", "b", "0.2 0 0") + fixed("tip", "b", "probe_tip", "0 0 -0.05")));
  ASSERT_EQ(arm.joints.size(), 2U);
  EXPECT_NEAR(arm.joints[1].origin_xyz_m.x, 0.0, 1e-12);
  EXPECT_NEAR(arm.joints[1].origin_xyz_m.y, 0.2, 1e-12);
  EXPECT_NEAR(arm.joints[1].origin_xyz_m.z, 0.1, 1e-12);
  EXPECT_NEAR(arm.joints[1].origin_rpy_rad.z, 1.5707963267948966, 1e-12);
  // Body moved by j1 = link a (1 kg at 0) + link m (3 kg at 0 0 0.1).
  EXPECT_DOUBLE_EQ(arm.joints[0].child_mass_kg, 4.0);
  EXPECT_NEAR(arm.joints[0].child_com_m.z, 0.075, 1e-12);
  // ixx about the common centre: 0.01 + 1*0.075^2 + 3*0.025^2.
  EXPECT_NEAR(arm.joints[0].child_inertia_kgm2.x, 0.01 + 0.075 * 0.075 + 3 * 0.025 * 0.025, 1e-12);
  EXPECT_NEAR(arm.joints[0].child_inertia_kgm2.z, 0.01, 1e-12);
}

TEST(ParseUrdf, RejectsPrismaticAndContinuousJointsNamingThem) {
  std::string xml = two_joint_arm();
  std::string prismatic = xml;
  prismatic.replace(prismatic.find("type=\"revolute\""), 15, "type=\"prismatic\"");
  EXPECT_THAT(message_of(prismatic), HasSubstr("j1"));
  EXPECT_THAT(message_of(prismatic), HasSubstr("prismatic"));
  std::string continuous = xml;
  continuous.replace(continuous.rfind("type=\"revolute\""), 15, "type=\"continuous\"");
  EXPECT_THAT(message_of(continuous), HasSubstr("j2"));
  EXPECT_THAT(message_of(continuous), HasSubstr("continuous"));
}

TEST(ParseUrdf, RejectsABranchingTreeNamingTheLink) {
  const std::string xml = robot(link("base") + link("a") + link("side") + link("probe_tip") +
                                revolute("j1", "base", "a") + revolute("j_side", "a", "side") +
                                fixed("tip", "a", "probe_tip", "0 0 -0.05"));
  const std::string msg = message_of(xml);
  EXPECT_THAT(msg, HasSubstr("\"a\""));
  EXPECT_THAT(msg, HasSubstr("branching"));
}

TEST(ParseUrdf, RejectsAMissingToolLink) {
  EXPECT_THAT(message_of(two_joint_arm(), "stylus"), HasSubstr("stylus"));
}

TEST(ParseUrdf, RejectsMoreThanMaxJointsRevoluteJoints) {
  std::string body = link("l0") + link("probe_tip");
  for (std::size_t i = 1; i <= kMaxJoints + 1; ++i) {
    body += link("l" + std::to_string(i));
    body += revolute("j" + std::to_string(i), "l" + std::to_string(i - 1), "l" + std::to_string(i));
  }
  body += fixed("tip", "l" + std::to_string(kMaxJoints + 1), "probe_tip", "0 0 -0.05");
  const std::string msg = message_of(robot(body));
  EXPECT_THAT(msg, HasSubstr("more than " + std::to_string(kMaxJoints)));
  EXPECT_THAT(msg, HasSubstr("j" + std::to_string(kMaxJoints + 1)));
}

TEST(ParseUrdf, RejectsBadXmlWithItsPosition) {
  const std::string msg = message_of("<robot name=\"x\"><link name=\"a\"></robot>");
  EXPECT_THAT(msg, HasSubstr("XML"));
  EXPECT_THAT(msg, HasSubstr("line"));
  EXPECT_THAT(message_of("<notarobot/>"), HasSubstr("<robot>"));
}

TEST(ParseUrdf, RejectsARevoluteJointWithoutLimits) {
  std::string xml = two_joint_arm();
  const auto start = xml.find("<limit");
  xml.erase(start, xml.find("/>", start) + 2 - start);
  const std::string msg = message_of(xml);
  EXPECT_THAT(msg, HasSubstr("j1"));
  EXPECT_THAT(msg, HasSubstr("<limit>"));
}

TEST(ParseUrdf, PassesOnUrdfdomsOwnComplaint) {
  // An unknown child link: well-formed XML that urdfdom refuses.
  std::string xml = two_joint_arm();
  const std::string from = "<child link=\"b\"";
  xml.replace(xml.find(from), from.size(), "<child link=\"zz\"");
  EXPECT_THAT(message_of(xml), HasSubstr("urdfdom"));
}

TEST(ParseUrdf, RejectsBadContourdElements) {
  EXPECT_THAT(message_of(two_joint_arm("<contourd tip_radius=\"0.002\"/>")),
              HasSubstr("unknown attribute 'tip_radius'"));
  EXPECT_THAT(message_of(two_joint_arm("<contourd tip_radius_m=\"two\"/>")),
              HasSubstr("tip_radius_m"));
  EXPECT_THAT(message_of(two_joint_arm("<contourd tip_radius_m=\"-0.002\"/>")),
              HasSubstr("tip_radius_m must be > 0"));
  EXPECT_THAT(message_of(two_joint_arm("<contourd base_xyz_m=\"1 2\"/>")), HasSubstr("base_xyz_m"));
  EXPECT_THAT(message_of(two_joint_arm("<contourd home_rad=\"0 0 0\"/>")), HasSubstr("home_rad"));
  EXPECT_THAT(message_of(two_joint_arm("<contourd home_rad=\"0 5\"/>")), HasSubstr("j2"));
  EXPECT_THAT(message_of(two_joint_arm("", "<contourd stiffness_nm_per_rad=\"0\"/>")),
              HasSubstr("j1"));
  EXPECT_THAT(message_of(two_joint_arm("", "<contourd stifness_nm_per_rad=\"10\"/>")),
              HasSubstr("stifness_nm_per_rad"));
}

TEST(ParseUrdf, RejectsJointsAfterTheToolLink) {
  const std::string xml =
      robot(link("base") + link("probe_tip") + link("c") + revolute("j1", "base", "probe_tip") +
            revolute("j2", "probe_tip", "c"));
  EXPECT_THAT(message_of(xml), HasSubstr("j2"));
}

TEST(DefaultArm, IsTheParsedShippedUrdf) {
  const ArmSpec a = default_arm();
  const ArmSpec b = parse_urdf(default_arm_urdf());
  EXPECT_EQ(a.name, b.name);
  EXPECT_EQ(a.base_xyz_m.x, b.base_xyz_m.x);
  EXPECT_EQ(a.base_xyz_m.y, b.base_xyz_m.y);
  EXPECT_EQ(a.base_xyz_m.z, b.base_xyz_m.z);
  EXPECT_EQ(a.base_yaw_rad, b.base_yaw_rad);
  EXPECT_EQ(a.tip_radius_m, b.tip_radius_m);
  EXPECT_EQ(a.probe_stiffness_n_per_m, b.probe_stiffness_n_per_m);
  EXPECT_EQ(a.tool_offset_m.z, b.tool_offset_m.z);
  ASSERT_EQ(a.joints.size(), b.joints.size());
  for (std::size_t i = 0; i < a.joints.size(); ++i) {
    const JointSpec& x = a.joints[i];
    const JointSpec& y = b.joints[i];
    EXPECT_EQ(x.name, y.name);
    EXPECT_EQ(x.origin_xyz_m.x, y.origin_xyz_m.x);
    EXPECT_EQ(x.origin_xyz_m.z, y.origin_xyz_m.z);
    EXPECT_EQ(x.origin_rpy_rad.z, y.origin_rpy_rad.z);
    EXPECT_EQ(x.axis.y, y.axis.y);
    EXPECT_EQ(x.lower_rad, y.lower_rad);
    EXPECT_EQ(x.upper_rad, y.upper_rad);
    EXPECT_EQ(x.stiffness_nm_per_rad, y.stiffness_nm_per_rad);
    EXPECT_EQ(x.damping_nms_per_rad, y.damping_nms_per_rad);
    EXPECT_EQ(x.child_mass_kg, y.child_mass_kg);
    EXPECT_EQ(x.child_inertia_kgm2.y, y.child_inertia_kgm2.y);
    EXPECT_EQ(x.child_com_m.x, y.child_com_m.x);
    EXPECT_EQ(a.home_rad[i], b.home_rad[i]);
  }
}

TEST(DefaultArm, IsTheDesignedFiveJointArm) {
  const ArmSpec arm = default_arm();
  ASSERT_EQ(arm.joints.size(), 5U);
  const char* names[] = {"base_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll"};
  double moving_mass_kg = 0.0;
  for (std::size_t i = 0; i < 5; ++i) {
    EXPECT_EQ(arm.joints[i].name, names[i]);
    EXPECT_GE(arm.joints[i].velocity_limit_rad_s, 1.0);
    EXPECT_LE(arm.joints[i].velocity_limit_rad_s, 2.0);
    EXPECT_GT(arm.joints[i].stiffness_nm_per_rad, 0.0);
    EXPECT_GT(arm.joints[i].child_inertia_kgm2.x, 0.0);
    moving_mass_kg += arm.joints[i].child_mass_kg;
  }
  EXPECT_GT(moving_mass_kg, 2.0);
  EXPECT_LT(moving_mass_kg, 6.0);
  EXPECT_EQ(arm.joints[0].axis.z, 1.0);
  EXPECT_EQ(arm.joints[1].axis.y, 1.0);
  EXPECT_EQ(arm.joints[4].axis.z, 1.0);
  EXPECT_DOUBLE_EQ(arm.tip_radius_m, 0.002);
  EXPECT_DOUBLE_EQ(arm.probe_stiffness_n_per_m, 20000.0);
  EXPECT_LE(arm.base_xyz_m.x, -0.30);
  EXPECT_GE(arm.base_xyz_m.x, -0.40);
  EXPECT_EQ(arm.base_xyz_m.y, 0.0);
  EXPECT_LT(arm.tool_offset_m.z, 0.0);
  EXPECT_TRUE(Kinematics(arm).within_limits(arm.home_rad));
}

}  // namespace
}  // namespace contourd::tracker
