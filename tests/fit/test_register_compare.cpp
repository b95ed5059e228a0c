#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <numbers>
#include <random>
#include <stdexcept>
#include <vector>

#include "contourd/fit/compare.hpp"
#include "contourd/fit/register.hpp"

namespace contourd::fit {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

// Offset along the outward normal at a point of the ideal outline (table frame of the part).
using Profile = std::function<double(Vec2)>;

// A w x h rectangle centred on c, sampled clockwise (as a CW trace records it) every
// `spacing_m` from `phase_m` along the perimeter, each point moved out by `profile`.
std::vector<Vec2> rectangle(Vec2 c, double w, double h, double spacing_m, double phase_m,
                            const Profile& profile = {}) {
  const Vec2 corners[4] = {{c.x - w / 2, c.y + h / 2},
                           {c.x + w / 2, c.y + h / 2},
                           {c.x + w / 2, c.y - h / 2},
                           {c.x - w / 2, c.y - h / 2}};
  std::vector<Vec2> pts;
  const double perimeter = 2 * (w + h);
  for (double s = phase_m; s < perimeter; s += spacing_m) {
    double left = s;
    for (int e = 0; e < 4; ++e) {
      const Vec2 a = corners[e], b = corners[(e + 1) % 4];
      const double len = (b - a).norm();
      if (left <= len || e == 3) {
        const Vec2 dir = (b - a) * (1.0 / len);
        const Vec2 p = a + dir * left;
        pts.push_back(profile ? p + dir.perp_ccw() * profile(p) : p);  // CW: outward is left
        break;
      }
      left -= len;
    }
  }
  return pts;
}

std::vector<Vec2> disc(Vec2 c, double r, int n, double phase_rad) {
  std::vector<Vec2> pts;
  for (int i = 0; i < n; ++i) {
    const double a = phase_rad - 2.0 * std::numbers::pi * i / n;
    pts.push_back(c + Vec2{std::cos(a), std::sin(a)} * r);
  }
  return pts;
}

std::vector<Vec2> moved(const std::vector<Vec2>& pts, const Pose2& pose, double noise_m,
                        unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> g(0.0, noise_m);
  std::vector<Vec2> out;
  for (const Vec2 p : pts) out.push_back(pose.apply(p) + Vec2{g(rng), g(rng)});
  return out;
}

double raised_cosine(double u, double base) {
  return std::abs(u) >= base / 2 ? 0.0 : 0.5 * (1.0 + std::cos(2.0 * std::numbers::pi * u / base));
}

// The part of the tests: an 80 x 50 mm rectangle centred on (20, -10) mm; a bump of 0.5 mm
// over 6 mm on its top edge at x = 31 mm (flash), a chip 0.4 mm deep over 5 mm on its right
// edge at y = -18 mm.
const Vec2 kCentre{0.020, -0.010};
constexpr double kW = 0.080, kH = 0.050;
const Vec2 kBump{0.031, -0.010 + 0.025};
constexpr double kBumpHeight = 0.0005, kBumpBase = 0.006;
const Vec2 kChip{0.020 + 0.040, -0.018};
constexpr double kChipDepth = 0.0004, kChipBase = 0.005;

double bump(Vec2 p) {
  return std::abs(p.y - kBump.y) < 1e-12 ? kBumpHeight * raised_cosine(p.x - kBump.x, kBumpBase)
                                         : 0.0;
}
double bump_and_chip(Vec2 p) {
  const double chip =
      std::abs(p.x - kChip.x) < 1e-12 ? -kChipDepth * raised_cosine(p.y - kChip.y, kChipBase) : 0.0;
  return bump(p) + chip;
}

void expect_pose_near(const Pose2& got, const Pose2& want) {
  EXPECT_NEAR(got.x_m, want.x_m, 5e-5);
  EXPECT_NEAR(got.y_m, want.y_m, 5e-5);
  EXPECT_NEAR(wrap_angle_rad(got.theta_rad - want.theta_rad), 0.0, 0.05 * kDeg);
}

TEST(Register, RecoversAKnownPoseDespiteABumpTheReferenceHasNot) {
  const Outline reference(rectangle(kCentre, kW, kH, 0.0005, 0.0));
  // Measured at another spacing and phase than the reference, with 10 um of noise.
  const Pose2 truth{0.0123, -0.0078, 17.5 * kDeg};
  const auto measured =
      moved(rectangle(kCentre, kW, kH, 0.00037, 0.0001, bump_and_chip), truth, 1e-5, 1);
  const Registration r = register_outline(reference, measured);
  expect_pose_near(r.pose, truth);
  EXPECT_TRUE(r.determined[0] && r.determined[1] && r.determined[2]);
  // The bump and the chip are in the RMS (all points), the noise alone would be ~14 um.
  EXPECT_GT(r.rms_m, 1.2e-5);
  EXPECT_LT(r.rms_m, 1e-4);
  // A rectangle looks the same turned by 180 degrees: that pose is the alternative.
  ASSERT_EQ(r.alternatives.size(), 1u);
  EXPECT_NEAR(std::abs(wrap_angle_rad(r.alternatives[0].theta_rad - truth.theta_rad)),
              std::numbers::pi, 0.05 * kDeg);
}

TEST(Register, ALargeTurnIsFoundAndTheSymmetricPoseNearestNearIsTaken) {
  const Outline reference(rectangle(kCentre, kW, kH, 0.0005, 0.0));
  const Pose2 truth{-0.025, 0.030, 163.0 * kDeg};
  const auto measured = moved(rectangle(kCentre, kW, kH, 0.0004, 0.0002, bump), truth, 1e-5, 2);
  const Registration r = register_outline(reference, measured, Pose2{-0.02, 0.03, 150 * kDeg});
  expect_pose_near(r.pose, truth);
  // Near the other answer, that one is taken and the truth is the alternative.
  const Registration flipped = register_outline(reference, measured, Pose2{0, 0, -20 * kDeg});
  EXPECT_NEAR(wrap_angle_rad(flipped.pose.theta_rad - truth.theta_rad + std::numbers::pi), 0.0,
              0.05 * kDeg);
  ASSERT_EQ(flipped.alternatives.size(), 1u);
  expect_pose_near(flipped.alternatives[0], truth);
}

TEST(Register, ASquareHasFourAnswersNinetyDegreesApart) {
  const Vec2 c{0.005, 0.010};
  const Outline reference(rectangle(c, 0.040, 0.040, 0.0005, 0.0));
  const Pose2 truth{0.004, 0.003, 10.0 * kDeg};
  const auto measured = moved(rectangle(c, 0.040, 0.040, 0.0003, 0.0001), truth, 1e-5, 3);
  const Registration r = register_outline(reference, measured);
  expect_pose_near(r.pose, truth);
  ASSERT_EQ(r.alternatives.size(), 3u);
  std::vector<bool> seen(4, false);
  for (const Pose2& a : r.alternatives) {
    const double quarter = wrap_angle_rad(a.theta_rad - truth.theta_rad) / (0.5 * std::numbers::pi);
    const long k = std::lround(quarter);
    EXPECT_NEAR(quarter, static_cast<double>(k), 0.05 * kDeg / (0.5 * std::numbers::pi));
    seen[static_cast<std::size_t>((k + 4) % 4)] = true;
    // Every alternative carries the square's centre to the same place.
    EXPECT_NEAR((a.apply(c) - truth.apply(c)).norm(), 0.0, 5e-5);
  }
  EXPECT_TRUE(seen[1] && seen[2] && seen[3]);
  // Asked near 100 degrees, that quarter is the answer.
  const Registration r100 = register_outline(reference, measured, Pose2{0, 0, 95.0 * kDeg});
  EXPECT_NEAR(wrap_angle_rad(r100.pose.theta_rad - 100.0 * kDeg), 0.0, 0.05 * kDeg);
}

TEST(Register, ADiscsRotationIsUndeterminedAndTakenFromNear) {
  const Vec2 c{-0.010, 0.020};
  const Outline reference(disc(c, 0.030, 600, 0.0));
  const Pose2 truth{0.004, -0.006, 25.0 * kDeg};
  const auto measured = moved(disc(c, 0.030, 450, 0.3), truth, 1e-5, 4);
  const Pose2 near{0.0, 0.0, 40.0 * kDeg};
  const Registration r = register_outline(reference, measured, near);
  EXPECT_TRUE(r.determined[0]);
  EXPECT_TRUE(r.determined[1]);
  EXPECT_FALSE(r.determined[2]);
  EXPECT_NEAR(r.pose.theta_rad, near.theta_rad, 1e-9);
  EXPECT_NEAR((r.pose.apply(c) - truth.apply(c)).norm(), 0.0, 5e-5);
  EXPECT_TRUE(r.alternatives.empty());
  EXPECT_LT(r.rms_m, 3e-5);
}

TEST(Register, RefusesTooFewOrNonFinitePointsAndBadOptions) {
  const Outline reference(rectangle(kCentre, kW, kH, 0.001, 0.0));
  const std::vector<Vec2> two{{0, 0}, {0.01, 0}};
  EXPECT_THROW((void)register_outline(reference, two), std::invalid_argument);
  std::vector<Vec2> bad = rectangle(kCentre, kW, kH, 0.001, 0.0);
  bad[7].x = NAN;
  try {
    (void)register_outline(reference, bad);
    ADD_FAILURE() << "a NaN point was taken";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("point 7"), std::string::npos) << e.what();
  }
  RegisterOptions o;
  o.rotation_step_rad = 0.0;
  EXPECT_THROW((void)register_outline(reference, rectangle(kCentre, kW, kH, 0.001, 0.0), {}, o),
               std::invalid_argument);
}

// Registration then comparison, as the daemon does it.
Comparison register_and_compare(const std::vector<Vec2>& ref_pts, const std::vector<Vec2>& measured,
                                double tolerance_m) {
  const Outline reference(ref_pts);
  const Registration r = register_outline(reference, measured);
  const Outline other = Outline(measured).transformed(r.pose.inverse());
  return compare_outlines(reference, other, tolerance_m);
}

TEST(Compare, FindsTheBumpOutAndTheChipInAtTheirPlacesAndSizes) {
  const Pose2 truth{0.0123, -0.0078, 17.5 * kDeg};
  const auto measured =
      moved(rectangle(kCentre, kW, kH, 0.00025, 0.0001, bump_and_chip), truth, 1e-5, 5);
  const Comparison c =
      register_and_compare(rectangle(kCentre, kW, kH, 0.0005, 0.0), measured, 1e-4);
  ASSERT_EQ(c.features.size(), 2u);
  const Feature& out = c.features[0];  // the taller
  EXPECT_EQ(out.kind, Feature::Kind::kOut);
  EXPECT_LT((out.peak_m - kBump).norm(), 0.001);
  EXPECT_NEAR(out.height_m, kBumpHeight, 5e-5);
  // Where the raised cosine stands above the tolerance: 2 u with 0.5 (1 + cos(2 pi u / base)) h
  // = tolerance.
  const double bump_len = kBumpBase / std::numbers::pi * std::acos(2.0 * 1e-4 / kBumpHeight - 1.0);
  EXPECT_NEAR(out.length_m, bump_len, 3e-4);
  const Feature& in = c.features[1];
  EXPECT_EQ(in.kind, Feature::Kind::kIn);
  EXPECT_LT((in.peak_m - kChip).norm(), 0.001);
  EXPECT_NEAR(in.height_m, kChipDepth, 5e-5);
  EXPECT_NEAR(c.max_out_m, kBumpHeight, 5e-5);
  EXPECT_NEAR(c.max_in_m, kChipDepth, 5e-5);
  // The arc length of the peak is where the reference is at the peak.
  const Outline reference(rectangle(kCentre, kW, kH, 0.0005, 0.0));
  EXPECT_LT((reference.at(out.s_m) - out.peak_m).norm(), 1e-9);
  ASSERT_EQ(c.deviations.size(), reference.points().size());
}

bool near_corner(Vec2 p) {
  return std::abs(std::abs(p.x - kCentre.x) - kW / 2) < 0.001 &&
         std::abs(std::abs(p.y - kCentre.y) - kH / 2) < 0.001;
}

TEST(Compare, AnOutlineLargerAllRoundIsOneStretchOutOfTheWholeLength) {
  // 0.3 mm larger on every side, in the reference's frame already.
  const Outline reference(rectangle(kCentre, kW, kH, 0.0005, 0.0));
  const Outline other(rectangle(kCentre, kW + 0.0006, kH + 0.0006, 0.0004, 0.0));
  // Polygons whose vertices are the true corners: a sharp turn is surface, not a tracer's chord.
  CompareOptions polygon;
  polygon.corner_turn_rad = std::numbers::pi;
  const Comparison c = compare_outlines(reference, other, 1e-4, polygon);
  ASSERT_EQ(c.features.size(), 1u);
  EXPECT_EQ(c.features[0].kind, Feature::Kind::kOut);
  EXPECT_NEAR(c.features[0].length_m, reference.perimeter_m(), 1e-9);
  EXPECT_NEAR(c.rms_m, 3e-4, 1e-5);
  EXPECT_EQ(c.max_in_m, 0.0);
  // Along the normal: on the straight edges exactly the offset; at a corner along its bisector,
  // where the larger corner is sqrt(2) times as far.
  EXPECT_NEAR(c.max_out_m, 3e-4 * std::sqrt(2.0), 1e-9);
  for (const Deviation& d : c.deviations) {
    if (!near_corner(d.p_m)) {
      EXPECT_NEAR(d.d_m, 3e-4, 1e-9);
    }
  }
}

TEST(Compare, TheSameOutlineHasNoFeatureAndABadToleranceIsRefused) {
  const Outline reference(rectangle(kCentre, kW, kH, 0.0005, 0.0));
  const Outline other(rectangle(kCentre, kW, kH, 0.0003, 0.0001));
  CompareOptions polygon;
  polygon.corner_turn_rad = std::numbers::pi;
  const Comparison c = compare_outlines(reference, other, 1e-4, polygon);
  EXPECT_TRUE(c.features.empty());
  // Only where the other's samples cut the corners does it differ.
  EXPECT_LT(c.rms_m, 1e-5);
  for (const Deviation& d : c.deviations) {
    if (!near_corner(d.p_m)) {
      EXPECT_NEAR(d.d_m, 0.0, 1e-9);
    }
  }
  EXPECT_THROW((void)compare_outlines(reference, other, 0.0), std::invalid_argument);
  EXPECT_THROW((void)compare_outlines(reference, other, NAN), std::invalid_argument);
}

// A trace records no points while the contact force turns: the points of `pts` within `skip_m`
// of a corner of the kW x kH rectangle (along either edge) left out, a chord across each corner.
std::vector<Vec2> without_corners(const std::vector<Vec2>& pts, double skip_m, Vec2 c = kCentre,
                                  double w = kW, double h = kH) {
  std::vector<Vec2> out;
  for (const Vec2 p : pts) {
    const double dx = w / 2 - std::abs(p.x - c.x), dy = h / 2 - std::abs(p.y - c.y);
    if (std::abs(dx) < skip_m && std::abs(dy) < skip_m) continue;
    out.push_back(p);
  }
  return out;
}

double corner_distance(Vec2 p) {
  const double dx = kW / 2 - std::abs(p.x - kCentre.x), dy = kH / 2 - std::abs(p.y - kCentre.y);
  return std::max(std::abs(dx), std::abs(dy)) < 0.01 ? std::hypot(dx, dy) : INFINITY;
}

TEST(Compare, ChordsAcrossCornersDrawnDifferentlyAreNotMeasuredAndGiveNoFeature) {
  // The reference skips 2 mm at each corner, the other 3 mm, sampled at other spacings and phases
  // and moved: the two chords across a corner are up to 0.7 mm apart, but neither is surface.
  const Pose2 truth{0.0071, 0.0042, -11.0 * kDeg};
  const auto ref_pts = without_corners(rectangle(kCentre, kW, kH, 0.0005, 0.0), 0.002);
  const auto measured =
      moved(without_corners(rectangle(kCentre, kW, kH, 0.0004, 0.00013), 0.003), truth, 1e-5, 7);
  const Comparison c = register_and_compare(ref_pts, measured, 1e-4);
  for (const Feature& f : c.features) {
    ADD_FAILURE() << "a feature at (" << f.peak_m.x << ", " << f.peak_m.y << ") " << f.height_m
                  << " m";
  }
  EXPECT_LT(c.max_out_m, 5e-5);
  EXPECT_LT(c.max_in_m, 5e-5);
  EXPECT_LT(c.rms_m, 2e-5);
  // Not measured: the reference's four chords (2 sqrt(2) mm each, a chord joins points 2 to
  // 2.5 mm from the corner), the edges ending where a chord turns off and, on each side of each
  // corner, the stretch from 2 mm to 3 mm where the other has only its chord and the edge before.
  EXPECT_GT(c.unmeasured_length_m, 4 * std::sqrt(2.0) * 0.002 + 8 * 0.001);
  EXPECT_LT(c.unmeasured_length_m, 4 * std::sqrt(2.0) * 0.0025 + 8 * 0.0025);
  for (const Deviation& d : c.deviations) {
    if (corner_distance(d.p_m) > 0.0045) {
      EXPECT_TRUE(d.measured) << d.p_m.x << ", " << d.p_m.y;
    }
  }
}

TEST(Compare, ABumpBesideACornerGapIsFoundWholeAndTheCornerIsNot) {
  // The bump's foot 2 mm from the top-right corner; both outlines skip their corners.
  const Vec2 corner{kCentre.x + kW / 2, kCentre.y + kH / 2};
  const Vec2 peak{corner.x - 0.005, corner.y};
  const auto near_bump = [&](Vec2 p) {
    return std::abs(p.y - corner.y) < 1e-12 ? kBumpHeight * raised_cosine(p.x - peak.x, kBumpBase)
                                            : 0.0;
  };
  const Pose2 truth{-0.0052, 0.0093, 6.0 * kDeg};
  const auto ref_pts = without_corners(rectangle(kCentre, kW, kH, 0.0005, 0.0), 0.0015);
  const auto measured =
      moved(without_corners(rectangle(kCentre, kW, kH, 0.0003, 0.0001, near_bump), 0.001), truth,
            1e-5, 9);
  const Comparison c = register_and_compare(ref_pts, measured, 1e-4);
  ASSERT_EQ(c.features.size(), 1u);
  const Feature& f = c.features[0];
  EXPECT_EQ(f.kind, Feature::Kind::kOut);
  EXPECT_LT((f.peak_m - peak).norm(), 0.0005);
  EXPECT_NEAR(f.height_m, kBumpHeight, 5e-5);
  const double bump_len = kBumpBase / std::numbers::pi * std::acos(2.0 * 1e-4 / kBumpHeight - 1.0);
  EXPECT_NEAR(f.length_m, bump_len, 3e-4);
  // The reference's four chords and at most the edges either side of them (where a chord turns
  // off): the other is measured wherever the reference is.
  EXPECT_GT(c.unmeasured_length_m, 4 * std::sqrt(2.0) * 0.0015);
  EXPECT_LT(c.unmeasured_length_m, 4 * std::sqrt(2.0) * 0.002 + 8 * 0.0005 + 1e-4);
}

// The bump with a narrow notch at its top down to within the tolerance: the other's sampling (or
// a burr's shape) splits one defect into two stretches.
double split_bump(Vec2 p) {
  if (std::abs(p.y - kBump.y) > 1e-12) return 0.0;
  const double notch = 0.00045 * raised_cosine(p.x - kBump.x, 0.002);
  return kBumpHeight * raised_cosine(p.x - kBump.x, kBumpBase) - notch;
}

TEST(Compare, TwoStretchesOfOneKindALittleApartAreOneFeature) {
  const Outline reference(rectangle(kCentre, kW, kH, 0.0005, 0.0));
  const Outline other(rectangle(kCentre, kW, kH, 0.0001, 0.00003, split_bump));
  const Comparison c = compare_outlines(reference, other, 1e-4);
  ASSERT_EQ(c.features.size(), 1u);
  EXPECT_EQ(c.features[0].kind, Feature::Kind::kOut);
  EXPECT_LT((c.features[0].peak_m - kBump).norm(), 0.002);
  EXPECT_GT(c.features[0].height_m, 0.7 * kBumpHeight);
  // From the outer foot on one side to the other's: the whole bump above the tolerance.
  const double bump_len = kBumpBase / std::numbers::pi * std::acos(2.0 * 1e-4 / kBumpHeight - 1.0);
  EXPECT_NEAR(c.features[0].length_m, bump_len, 6e-4);
  // Without merging, the notch splits it.
  CompareOptions o;
  o.merge_gap_m = 0.0;
  EXPECT_EQ(compare_outlines(reference, other, 1e-4, o).features.size(), 2u);
}

TEST(Compare, StretchesFartherApartThanTheMergeGapStayTwo) {
  // Two bumps 8 mm apart on the top edge.
  const auto two = [](Vec2 p) {
    if (std::abs(p.y - kBump.y) > 1e-12) return 0.0;
    return kBumpHeight * (raised_cosine(p.x - kBump.x + 0.004, kBumpBase) +
                          raised_cosine(p.x - kBump.x - 0.004, kBumpBase));
  };
  const Outline reference(rectangle(kCentre, kW, kH, 0.0005, 0.0));
  const Outline other(rectangle(kCentre, kW, kH, 0.0003, 0.0001, two));
  EXPECT_EQ(compare_outlines(reference, other, 1e-4).features.size(), 2u);
}

TEST(Compare, AFeatureDoesNotRunAcrossAGap) {
  // 0.3 mm larger all round, both with corner gaps: one stretch out per side, not one round.
  const Outline reference(without_corners(rectangle(kCentre, kW, kH, 0.0005, 0.0), 0.002));
  const Outline other(without_corners(rectangle(kCentre, kW + 0.0006, kH + 0.0006, 0.0004, 0.0),
                                      0.002, kCentre, kW + 0.0006, kH + 0.0006));
  const Comparison c = compare_outlines(reference, other, 1e-4);
  ASSERT_EQ(c.features.size(), 4u);
  for (const Feature& f : c.features) {
    EXPECT_EQ(f.kind, Feature::Kind::kOut);
    EXPECT_NEAR(f.height_m, 3e-4, 2e-5);
    EXPECT_LT(f.length_m, kW);
  }
  EXPECT_NEAR(c.rms_m, 3e-4, 1e-5);
}

TEST(Compare, RefusesBadOptions) {
  const Outline reference(rectangle(kCentre, kW, kH, 0.0005, 0.0));
  CompareOptions o;
  o.gap_ratio = 0.5;
  EXPECT_THROW((void)compare_outlines(reference, reference, 1e-4, o), std::invalid_argument);
  o = {};
  o.merge_gap_m = -1.0;
  EXPECT_THROW((void)compare_outlines(reference, reference, 1e-4, o), std::invalid_argument);
  o = {};
  o.gap_min_m = NAN;
  EXPECT_THROW((void)compare_outlines(reference, reference, 1e-4, o), std::invalid_argument);
}

}  // namespace
}  // namespace contourd::fit
