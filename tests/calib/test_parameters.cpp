// apply_parameters / with_compliance: each parameter lands where the kinematics reads it.

#include <gtest/gtest.h>

#include <stdexcept>
#include <vector>

#include "contourd/calib/calib.hpp"
#include "contourd/tracker/kinematics.hpp"

namespace contourd::calib {
namespace {

TEST(ApplyParameters, EachParameterLandsInTheSpec) {
  const ArmSpec nominal = tracker::default_arm();
  const std::size_t n = nominal.joints.size();
  std::vector<double> k(n), z(n);
  std::vector<Vec3> o(n);
  for (std::size_t i = 0; i < n; ++i) {
    k[i] = 100.0 * static_cast<double>(i + 1);
    z[i] = 1e-3 * static_cast<double>(i + 1);
    o[i] = {1e-4 * static_cast<double>(i), -2e-4, 3e-4};
  }
  const ArmSpec a = apply_parameters(nominal, k, 12345.0, z, o, {1e-4, -1e-4, 0.0}, 2e-5);
  for (std::size_t i = 0; i < n; ++i) {
    EXPECT_EQ(a.joints[i].stiffness_nm_per_rad, k[i]);
    EXPECT_EQ(a.joints[i].zero_offset_rad, z[i]);
    EXPECT_NEAR(a.joints[i].origin_xyz_m.x, nominal.joints[i].origin_xyz_m.x + o[i].x, 1e-15);
    EXPECT_NEAR(a.joints[i].origin_xyz_m.z, nominal.joints[i].origin_xyz_m.z + 3e-4, 1e-15);
  }
  EXPECT_EQ(a.probe_stiffness_n_per_m, 12345.0);
  EXPECT_NEAR(a.tool_offset_m.x, nominal.tool_offset_m.x + 1e-4, 1e-15);
  EXPECT_NEAR(a.tip_radius_m, nominal.tip_radius_m + 2e-5, 1e-15);
  // Dead bands replace the nominal's (none).
  std::vector<double> b(n, 0.001);
  b[0] = 0.0;
  const ArmSpec banded = apply_parameters(nominal, {}, 0.0, {}, {}, {}, 0.0, b);
  for (std::size_t i = 0; i < n; ++i) {
    EXPECT_EQ(a.joints[i].dead_band_rad, 0.0);
    EXPECT_EQ(banded.joints[i].dead_band_rad, b[i]);
  }
}

TEST(ApplyParameters, EmptyListsKeepNominal) {
  const ArmSpec nominal = tracker::default_arm();
  const ArmSpec a = apply_parameters(nominal, {}, 0.0, {}, {}, {}, 0.0);
  for (std::size_t i = 0; i < nominal.joints.size(); ++i) {
    EXPECT_EQ(a.joints[i].stiffness_nm_per_rad, nominal.joints[i].stiffness_nm_per_rad);
    EXPECT_EQ(a.joints[i].zero_offset_rad, 0.0);
  }
  EXPECT_EQ(a.probe_stiffness_n_per_m, nominal.probe_stiffness_n_per_m);
}

TEST(ApplyParameters, RefusesWrongLengthsAndNonPositiveStiffness) {
  const ArmSpec nominal = tracker::default_arm();
  const std::vector<double> two{1.0, 2.0};
  EXPECT_THROW((void)apply_parameters(nominal, two, 0.0, {}, {}, {}, 0.0), std::invalid_argument);
  std::vector<double> k(nominal.joints.size(), 500.0);
  k[2] = -1.0;
  EXPECT_THROW((void)apply_parameters(nominal, k, 0.0, {}, {}, {}, 0.0), std::invalid_argument);
  EXPECT_THROW((void)apply_parameters(nominal, {}, 0.0, {}, {}, {}, -1.0), std::invalid_argument);
  std::vector<double> band(nominal.joints.size(), 0.0);
  band[1] = -1e-4;
  EXPECT_THROW((void)apply_parameters(nominal, {}, 0.0, {}, {}, {}, 0.0, band),
               std::invalid_argument);
  EXPECT_THROW((void)apply_parameters(nominal, {}, 0.0, {}, {}, {}, 0.0, two),
               std::invalid_argument);
}

TEST(WithCompliance, LeavesTheArmAloneForARefusedResult) {
  const ArmSpec nominal = tracker::default_arm();
  ComplianceResult c;
  c.ok = false;
  c.stiffness_nm_per_rad.assign(nominal.joints.size(), 1.0);
  EXPECT_EQ(with_compliance(nominal, c).joints[0].stiffness_nm_per_rad,
            nominal.joints[0].stiffness_nm_per_rad);
  c.ok = true;
  c.probe_stiffness_n_per_m = 9000.0;
  const ArmSpec a = with_compliance(nominal, c);
  EXPECT_EQ(a.joints[0].stiffness_nm_per_rad, 1.0);
  EXPECT_EQ(a.probe_stiffness_n_per_m, 9000.0);
}

}  // namespace
}  // namespace contourd::calib
