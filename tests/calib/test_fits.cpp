// fit_compliance and fit_kinematics on synthetic readings with known answers.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <string>
#include <vector>

#include "contourd/calib/calib.hpp"
#include "contourd/fit/outline.hpp"
#include "synthetic.hpp"

namespace contourd::calib {
namespace {

using test::Disc;
using test::make_readings;
using test::perturbed_truth;
using test::plate_discs;
using test::Touches;

bool has(const std::vector<std::string>& v, const std::string& s) {
  return std::find(v.begin(), v.end(), s) != v.end();
}

std::vector<std::vector<Vec2>> outlines(const std::vector<Disc>& discs) {
  std::vector<std::vector<Vec2>> out;
  for (const Disc& d : discs) out.push_back(test::disc_outline(d));
  return out;
}

/// RMS residual of `arm` itself on the readings (its dead bands too, as the traces compensate
/// them): the noise level the fit can reach.
double residual_rms(const ArmSpec& arm, const std::vector<std::vector<Vec2>>& solids,
                    const std::vector<ContactGroup>& groups) {
  const tracker::Kinematics kin(arm);
  double ss = 0.0;
  std::size_t n = 0;
  for (const ContactGroup& g : groups) {
    const fit::Outline o(solids[g.solid]);
    for (const Reading& r : g.readings) {
      const Vec2 tip = kin.tip_position(r.q_rad).xy() + kin.deflection_xy(r.q_rad, r.f_n);
      const double d = o.closest(tip).distance_m - arm.tip_radius_m;
      ss += d * d;
      ++n;
    }
  }
  return std::sqrt(ss / static_cast<double>(n));
}

class Fits : public ::testing::Test {
 protected:
  const ArmSpec nominal = tracker::default_arm();
  const ArmSpec truth = perturbed_truth(nominal);
  const std::vector<Disc> discs = plate_discs();
  const std::vector<std::vector<Vec2>> solids = outlines(discs);
  const std::vector<ContactGroup> groups = make_readings(truth, discs);
};

TEST_F(Fits, ComplianceIdentifiesWhatThePlaneDetermines) {
  const ComplianceResult c = fit_compliance(nominal, groups);
  ASSERT_TRUE(c.ok) << c.message;
  // The wrist roll turns about the vertical probe: no lever in the plane. The shoulder and the
  // wrist pitch are always the same height above the tip at one touch height: their levers are
  // parallel in every pose and only their sum acts.
  EXPECT_TRUE(has(c.unidentifiable, "stiffness_j5"));
  // Under the prior the shoulder takes what the pair does (its lever is the longer): it is
  // determined to its error, the wrist pitch stays nominal.
  EXPECT_TRUE(has(c.unidentifiable, "stiffness_j4"));
  EXPECT_EQ(c.stiffness_nm_per_rad[3], nominal.joints[3].stiffness_nm_per_rad);
  EXPECT_TRUE(c.compliance_sum_names.empty());
  for (std::size_t j : {std::size_t{0}, std::size_t{1}, std::size_t{2}}) {
    const std::string name = "stiffness_j" + std::to_string(j + 1);
    EXPECT_FALSE(has(c.unidentifiable, name));
    const double k_true = truth.joints[j].stiffness_nm_per_rad;
    EXPECT_NEAR(c.stiffness_nm_per_rad[j], k_true, (j == 1 ? 0.1 : 0.03) * k_true) << name;
    EXPECT_GT(c.stiffness_sigma[j], 0.0);
    EXPECT_LT(std::abs(c.stiffness_nm_per_rad[j] - k_true), 4.0 * c.stiffness_sigma[j]) << name;
  }
  EXPECT_FALSE(has(c.unidentifiable, "probe_stiffness"));
  EXPECT_NEAR(c.probe_stiffness_n_per_m, truth.probe_stiffness_n_per_m,
              0.03 * truth.probe_stiffness_n_per_m);
  EXPECT_EQ(c.stiffness_nm_per_rad[4], nominal.joints[4].stiffness_nm_per_rad);
  // Applied, the radial compliance is right.
  const ArmSpec fitted = with_compliance(nominal, c);
  const JointVector q = groups[5].readings[2].q_rad;
  const tracker::Mat2 c_fit = tracker::Kinematics(fitted).compliance_xy(q);
  const tracker::Mat2 c_true = tracker::Kinematics(truth).compliance_xy(q);
  EXPECT_NEAR(c_fit.xx, c_true.xx, 0.02 * c_true.xx);
  EXPECT_NEAR(c_fit.yy, c_true.yy, 0.02 * c_true.yy);
  EXPECT_LT(c.residual_rms_m, 2e-5);
  EXPECT_GT(c.equations, 90u);  // one per reading (along the wall's normal) less one per group
}

TEST_F(Fits, ComplianceLumpsExactlyParallelLeversToo) {
  // No kinematic error and no noise: the shoulder's and wrist pitch's columns are exactly
  // parallel (the design is rank deficient), and the sum is still found.
  ArmSpec t = nominal;
  t.joints[0].stiffness_nm_per_rad *= 1.1;
  t.joints[1].stiffness_nm_per_rad *= 0.8;
  t.joints[3].stiffness_nm_per_rad *= 0.8;
  Touches exact;
  exact.q_noise_rad = 0.0;
  exact.f_noise_n = 0.0;
  const ComplianceResult c = fit_compliance(nominal, make_readings(t, discs, exact));
  ASSERT_TRUE(c.ok) << c.message;
  EXPECT_TRUE(has(c.unidentifiable, "stiffness_j4"));
  EXPECT_NEAR(c.stiffness_nm_per_rad[0], t.joints[0].stiffness_nm_per_rad,
              1e-3 * t.joints[0].stiffness_nm_per_rad);
  ComplianceOptions keep;
  keep.scale_sums = false;
  const ComplianceResult n = fit_compliance(nominal, make_readings(t, discs, exact), keep);
  ASSERT_TRUE(n.ok) << n.message;
  EXPECT_EQ(n.stiffness_nm_per_rad[3], nominal.joints[3].stiffness_nm_per_rad);
  ComplianceOptions prior_only;
  prior_only.scale_sums = true;
  const ComplianceResult s = fit_compliance(nominal, make_readings(t, discs, exact), prior_only);
  ASSERT_TRUE(s.ok) << s.message;
  EXPECT_NE(s.stiffness_nm_per_rad[3], nominal.joints[3].stiffness_nm_per_rad);
}

TEST_F(Fits, ContactNormalsAreTheOutlinesAndTheirForcesTiltGivesTheFriction) {
  // Readings whose forces lean along the wall by a known share (friction while sliding): the
  // normals come from the discs' outlines at the rest points, not from the forces, and the
  // friction coefficient is read off the lean.
  Touches sliding;
  sliding.friction = 0.25;
  std::vector<ContactGroup> g = make_readings(truth, discs, sliding);
  set_contact_normals(nominal, solids, g);
  ASSERT_EQ(g.size(), discs.size() * static_cast<std::size_t>(sliding.directions));
  for (std::size_t i = 0; i < g.size(); ++i) {
    // make_readings touches each disc in turn, round it from these directions.
    const double a = 2.0 * std::numbers::pi * (static_cast<double>(i % 8) + 0.25) / 8.0;
    // Within the nominal model's error of the true direction (up to 4 degrees at 12 mm), while
    // the force leans atan(0.25) = 14 degrees off it.
    EXPECT_GT(g[i].normal.x * std::cos(a) + g[i].normal.y * std::sin(a), std::cos(0.07)) << i;
  }
  // These synthetic readings lean along the wall but have no vertical friction force, so only
  // the coefficient read off the lean is checked here, not the compliances modelled with it
  // (to the normals' error: 4 degrees is 0.07 in the ratio, at the high quantile taken).
  EXPECT_NEAR(fit_compliance(nominal, g).z_friction_mu, 0.25, 0.06);
  ComplianceOptions off;
  off.z_friction = false;
  EXPECT_EQ(fit_compliance(nominal, g, off).z_friction_mu, 0.0);
  // Without normals the forces' own direction is taken: nothing to read the friction from.
  EXPECT_EQ(fit_compliance(nominal, groups).z_friction_mu, 0.0);
}

TEST_F(Fits, KinematicsPredictsTheTrueArmInThePlane) {
  const ComplianceResult c = fit_compliance(nominal, groups);
  ASSERT_TRUE(c.ok) << c.message;
  const ArmSpec compliant = with_compliance(nominal, c);
  const KinematicResult k = fit_kinematics(compliant, solids, groups);
  ASSERT_TRUE(k.ok) << k.message;
  const double noise = residual_rms(truth, solids, groups);
  EXPECT_LT(k.residual_after_m, 1.1 * noise);
  EXPECT_GT(k.residual_after_m, 0.5 * noise);
  EXPECT_GT(k.residual_before_m, 10.0 * k.residual_after_m);
  EXPECT_GT(k.condition_number, 1.0);
  EXPECT_LT(k.condition_number, 1e4);
  // Structurally invisible to planar touches with a vertical probe.
  EXPECT_TRUE(has(k.unidentifiable, "zero_offset_j5"));
  EXPECT_TRUE(has(k.unidentifiable, "origin_error_j1.z"));
  EXPECT_FALSE(has(k.unidentifiable, "zero_offset_j1"));
  EXPECT_FALSE(has(k.unidentifiable, "tip_radius"));
  // Where it matters: the tip the calibrated model predicts, loaded and unloaded, anywhere on
  // the table at the touch height, against the true arm's.
  const tracker::Kinematics true_kin(truth), cal_kin(k.calibrated), nom_kin(nominal);
  double worst_cal = 0.0, worst_nom = 0.0, ss_cal = 0.0;
  int points = 0;
  JointVector seed = truth.home_rad;
  for (double x = -0.14; x <= 0.141; x += 0.035) {
    for (double y = -0.14; y <= 0.141; y += 0.035) {
      JointVector q;
      ASSERT_TRUE(true_kin.inverse({x, y, 0.010}, seed, q));
      const Vec2 f{2.0, -1.5};
      const Vec2 p_true = true_kin.tip_position(q).xy() + true_kin.compliance_xy(q) * f;
      const Vec2 p_cal = cal_kin.tip_position(q).xy() + cal_kin.compliance_xy(q) * f;
      const Vec2 p_nom = nom_kin.tip_position(q).xy() + nom_kin.compliance_xy(q) * f;
      worst_cal = std::max(worst_cal, (p_cal - p_true).norm());
      ss_cal += (p_cal - p_true).dot(p_cal - p_true);
      ++points;
      worst_nom = std::max(worst_nom, (p_nom - p_true).norm());
    }
  }
  // Beyond the discs too (they are at +-95 mm; the grid reaches +-140 mm).
  EXPECT_LT(worst_cal, 0.02e-3) << "nominal model: " << worst_nom * 1e3 << " mm";
  EXPECT_LT(std::sqrt(ss_cal / points), 0.01e-3);
  EXPECT_GT(worst_nom, 0.2e-3);
  EXPECT_NEAR(k.calibrated.tip_radius_m, nominal.tip_radius_m + k.tip_radius_error_m, 1e-15);
}

TEST_F(Fits, KinematicsTakesABarAndUnloadedTouchesToo) {
  // A straight bar beside the discs, touched along both long faces once each (single readings:
  // no use to the compliance fit, which skips them, but each a kinematic equation).
  const double x0 = -0.06, x1 = 0.06, y0 = -0.14, y1 = -0.128;
  std::vector<std::vector<Vec2>> all = solids;
  all.push_back({{x0, y0}, {x1, y0}, {x1, y1}, {x0, y1}});
  std::vector<ContactGroup> g = groups;
  const tracker::Kinematics kin(truth);
  std::mt19937 rng(11);
  Touches once;
  once.forces_n = {3.0};
  int turn = 0;
  for (double x = -0.05; x <= 0.051; x += 0.02) {
    g.push_back(test::touch_at(kin, 4, {x, y1}, {0.0, 1.0}, turn++, once, rng));
    g.push_back(test::touch_at(kin, 4, {x, y0}, {0.0, -1.0}, turn++, once, rng));
  }
  const ComplianceResult c = fit_compliance(nominal, g);
  ASSERT_TRUE(c.ok) << c.message;
  EXPECT_EQ(c.equations, fit_compliance(nominal, groups).equations);
  const KinematicResult k = fit_kinematics(with_compliance(nominal, c), all, g);
  ASSERT_TRUE(k.ok) << k.message;
  EXPECT_LT(k.residual_after_m, 1.1 * residual_rms(truth, all, g));
}

TEST_F(Fits, KinematicsRecoversCleanOffsetsWithinTheirErrors) {
  // Deviations only in parameters the planar data tell apart: each is then unbiased.
  ArmSpec t = nominal;
  t.joints[0].zero_offset_rad = 1.3e-3;
  t.joints[2].zero_offset_rad = -0.9e-3;
  t.tip_radius_m += 0.02e-3;
  const std::vector<ContactGroup> g = make_readings(t, discs);
  const KinematicResult k = fit_kinematics(nominal, solids, g);
  ASSERT_TRUE(k.ok) << k.message;
  // The shoulder's and the elbow's zero offsets act much like the wrist pitch's and the radial
  // tool offset and origin errors: under their priors the four corner discs do not determine
  // them alone. The base yaw's is.
  EXPECT_TRUE(has(k.unidentifiable, "zero_offset_j2"));
  for (std::size_t j : {std::size_t{0}}) {
    const std::string name = "zero_offset_j" + std::to_string(j + 1);
    ASSERT_FALSE(has(k.unidentifiable, name));
    EXPECT_GT(k.zero_offset_sigma_rad[j], 0.0) << name;
    EXPECT_LT(std::abs(k.zero_offset_rad[j] - t.joints[j].zero_offset_rad),
              3.0 * k.zero_offset_sigma_rad[j])
        << name;
  }
  // The base yaw has the longest lever and nothing like it: it is determined to a few tens of
  // urad (its prior: 1.7 mrad).
  EXPECT_LT(k.zero_offset_sigma_rad[0], 4e-5);
  EXPECT_NEAR(k.tip_radius_error_m, 0.02e-3, 3e-6);
}

TEST_F(Fits, KinematicsLeavesWhatHasNoLeverInThePlaneNominal) {
  // The compliances left nominal: the kinematic fit sees a compliance error it has no parameter
  // for. A vertical origin error of a joint whose parent frame stays level, or the tool offset
  // along the vertical probe, would take it up through C(q)'s levers; they have no lever on the
  // unloaded tip and stay exactly nominal, named.
  const KinematicResult k = fit_kinematics(nominal, solids, groups);
  ASSERT_TRUE(k.ok) << k.message;
  EXPECT_EQ(k.origin_error_m[0].z, 0.0);
  EXPECT_EQ(k.origin_error_m[1].z, 0.0);
  EXPECT_EQ(k.origin_error_m[4].z, 0.0);
  EXPECT_EQ(k.tool_offset_error_m.z, 0.0);
  EXPECT_EQ(k.zero_offset_rad[4], 0.0);
  EXPECT_TRUE(has(k.unidentifiable, "origin_error_j1.z") ||
              has(k.unidentifiable, "origin_error_j1"));
  EXPECT_TRUE(has(k.unidentifiable, "origin_error_j5.z") ||
              has(k.unidentifiable, "origin_error_j5"));
  EXPECT_TRUE(has(k.unidentifiable, "zero_offset_j5"));
  // What has a lever is fitted: the elbow's origin error along its parent's (pitched) z.
  EXPECT_NE(k.origin_error_m[2].z, 0.0);
}

/// RMS over the readings of how far `arm`'s tip centre at rest (FK + C F, plus `half_band_rad`'s
/// dead band) is from the solids grown by the tip radius.
double residual_rms_with_band(const ArmSpec& arm, const std::vector<double>& half_band_rad,
                              const std::vector<std::vector<Vec2>>& solids,
                              const std::vector<ContactGroup>& groups) {
  const tracker::Kinematics kin(arm);
  double ss = 0.0;
  std::size_t n = 0;
  for (const ContactGroup& g : groups) {
    const fit::Outline o(solids[g.solid]);
    for (const Reading& r : g.readings) {
      const Vec2 tip = kin.tip_position(r.q_rad).xy() + kin.compliance_xy(r.q_rad) * r.f_n +
                       test::dead_band_offset(kin, r.q_rad, r.f_n, half_band_rad);
      const double d = o.closest(tip).distance_m - arm.tip_radius_m;
      ss += d * d;
      ++n;
    }
  }
  return std::sqrt(ss / static_cast<double>(n));
}

TEST_F(Fits, KinematicsFindsTheDeadBandAndTheCalibratedArmCompensatesIt) {
  // A worn arm: every joint but the roll with a dead band (whole widths 0.06-0.1 degree).
  const double deg = std::numbers::pi / 180.0;
  Touches worn;
  worn.half_band_rad = {0.03 * deg, 0.04 * deg, 0.05 * deg, 0.03 * deg, 0.0};
  const std::vector<ContactGroup> g = make_readings(truth, discs, worn);
  const ComplianceResult c = fit_compliance(nominal, g);
  ASSERT_TRUE(c.ok) << c.message;
  const KinematicResult k = fit_kinematics(with_compliance(nominal, c), solids, g);
  ASSERT_TRUE(k.ok) << k.message;
  // With the band modelled the touches are explained to their noise (its own model's level).
  EXPECT_LT(k.residual_after_m, 1.5 * residual_rms_with_band(truth, worn.half_band_rad, solids, g));
  // The base yaw's band: the tangential touches alone show it, to a few thousandths of a degree.
  ASSERT_EQ(k.dead_band_rad.size(), nominal.joints.size());
  EXPECT_GT(k.dead_band_sigma_rad[0], 0.0);
  EXPECT_LT(k.dead_band_sigma_rad[0], 0.01 * deg);
  EXPECT_NEAR(k.dead_band_rad[0], 2.0 * worn.half_band_rad[0], 3.0 * k.dead_band_sigma_rad[0]);
  // No joint's band comes out below none (a negative one is held at zero).
  for (double band_rad : k.dead_band_rad) EXPECT_GE(band_rad, 0.0);
  // The calibrated arm carries the bands, and with them (as the traces compensate) it explains
  // the touches as the fit did; the same arm without them is off by the bands' hundreds of
  // micrometres along the pitch joints' radial levers.
  for (std::size_t j = 0; j < nominal.joints.size(); ++j)
    EXPECT_EQ(k.calibrated.joints[j].dead_band_rad, k.dead_band_rad[j]) << j;
  EXPECT_NEAR(k.calibrated.tip_radius_m, nominal.tip_radius_m + k.tip_radius_error_m, 1e-15);
  const double applied = residual_rms(k.calibrated, solids, g);
  EXPECT_NEAR(applied, k.residual_after_m, 0.05 * k.residual_after_m);
  ArmSpec without = k.calibrated;
  for (tracker::JointSpec& j : without.joints) j.dead_band_rad = 0.0;
  const double unbanded = residual_rms(without, solids, g);
  std::printf("dead band: calibrated residual %.4f mm with the bands, %.4f mm without\n",
              applied * 1e3, unbanded * 1e3);
  EXPECT_GT(unbanded, 0.05e-3);
  EXPECT_GT(unbanded, 3.0 * applied);
  // A zero offset is not made up to stand in for the band: within its prior of the truth.
  for (std::size_t j = 0; j < 4; ++j)
    EXPECT_LT(std::abs(k.zero_offset_rad[j] - truth.joints[j].zero_offset_rad), 0.1 * deg) << j;
}

TEST_F(Fits, KinematicsFitsItsBandsFromNoneWhateverTheArmItStartsFrom) {
  // An earlier calibration's bands in the arm handed in do not add to the fitted ones.
  const double deg = std::numbers::pi / 180.0;
  Touches worn;
  worn.half_band_rad = {0.03 * deg, 0.04 * deg, 0.05 * deg, 0.03 * deg, 0.0};
  const std::vector<ContactGroup> g = make_readings(truth, discs, worn);
  const ArmSpec start = with_compliance(nominal, fit_compliance(nominal, g));
  ArmSpec banded = start;
  for (tracker::JointSpec& j : banded.joints) j.dead_band_rad = 0.3 * deg;
  const KinematicResult a = fit_kinematics(start, solids, g);
  const KinematicResult b = fit_kinematics(banded, solids, g);
  ASSERT_TRUE(a.ok) << a.message;
  ASSERT_TRUE(b.ok) << b.message;
  for (std::size_t j = 0; j < nominal.joints.size(); ++j)
    EXPECT_EQ(a.dead_band_rad[j], b.dead_band_rad[j]) << j;
  EXPECT_EQ(a.residual_after_m, b.residual_after_m);
}

TEST_F(Fits, RefusesADiscOfAnotherSize) {
  std::vector<Disc> touched = discs;
  touched[2].radius_m = 0.014;
  const std::vector<ContactGroup> g = make_readings(nominal, touched);
  const KinematicResult k = fit_kinematics(nominal, solids, g);
  EXPECT_FALSE(k.ok);
  EXPECT_NE(k.message.find("does not match"), std::string::npos) << k.message;
  EXPECT_NE(k.message.find("solid 2"), std::string::npos) << k.message;
}

TEST_F(Fits, RefusesDiscsAllOfAnotherSize) {
  // The tip radius could absorb it; a tip radius 1.5 mm off is no tip but a wrong artefact.
  const std::vector<ContactGroup> g = make_readings(nominal, plate_discs(0.0135));
  const KinematicResult k = fit_kinematics(nominal, solids, g);
  EXPECT_FALSE(k.ok);
  EXPECT_NE(k.message.find("tip_radius"), std::string::npos) << k.message;
}

TEST_F(Fits, RefusesAMeaninglessConditionNumber) {
  KinematicOptions o;
  o.condition_max = 1.5;
  const KinematicResult k = fit_kinematics(nominal, solids, groups, o);
  EXPECT_FALSE(k.ok);
  EXPECT_NE(k.message.find("condition number"), std::string::npos) << k.message;
}

TEST_F(Fits, RefusesNegativeCompliance) {
  // A force sensor mounted the wrong way round: the arm seems to move towards the force.
  std::vector<ContactGroup> g = groups;
  for (ContactGroup& gr : g) {
    for (Reading& r : gr.readings) r.f_n = -r.f_n;
  }
  const ComplianceResult c = fit_compliance(nominal, g);
  EXPECT_FALSE(c.ok);
  EXPECT_NE(c.message.find("negative"), std::string::npos) << c.message;
}

TEST_F(Fits, RefusesAStiffnessWildlyOffNominal) {
  ArmSpec soft = nominal;
  soft.joints[0].stiffness_nm_per_rad *= 0.2;
  const ComplianceResult c = fit_compliance(nominal, make_readings(soft, discs));
  EXPECT_FALSE(c.ok);
  EXPECT_NE(c.message.find("stiffness_j1"), std::string::npos) << c.message;
  EXPECT_NE(c.message.find("factor"), std::string::npos) << c.message;
}

TEST_F(Fits, RefusesTooFewGroupsOrLevels) {
  const std::vector<ContactGroup> two(groups.begin(), groups.begin() + 2);
  ComplianceResult c = fit_compliance(nominal, two);
  EXPECT_FALSE(c.ok);
  EXPECT_NE(c.message.find("usable contact groups"), std::string::npos) << c.message;
  Touches one_level;
  one_level.forces_n = {3.0, 3.0};
  one_level.friction = 0.0;
  c = fit_compliance(nominal, make_readings(truth, discs, one_level));
  EXPECT_FALSE(c.ok);
  EXPECT_NE(c.message.find("0 usable"), std::string::npos) << c.message;
}

TEST_F(Fits, RefusesReadingsOnOneSolidOnly) {
  std::vector<ContactGroup> g;
  for (const ContactGroup& gr : groups) {
    if (gr.solid == 1) g.push_back(gr);
  }
  const KinematicResult k = fit_kinematics(nominal, solids, g);
  EXPECT_FALSE(k.ok);
  EXPECT_NE(k.message.find("at least 2 solids"), std::string::npos) << k.message;
}

}  // namespace
}  // namespace contourd::calib
