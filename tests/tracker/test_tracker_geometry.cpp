// The stepping geometry: the step is at a right angle to the force, on the tracing side; the
// paper's printed eq. 3-4 is not; the friction tilt is removed.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>

#include "contourd/tracker/tracker.hpp"

namespace contourd::tracker {
namespace {

TEST(TrackerGeometry, StepIsPerpendicularToTheForceAndOnTheTracingSide) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> angle(-std::numbers::pi, std::numbers::pi);
  std::uniform_real_distribution<double> mag(0.1, 9.0);
  for (int i = 0; i < 1000; ++i) {
    const double a = angle(rng);
    const Vec2 f{mag(rng) * std::cos(a), mag(rng) * std::sin(a)};  // table force: into the part
    for (const Direction d : {Direction::kCw, Direction::kCcw}) {
      const Vec2 t = tangent_from_force(f, d);
      EXPECT_NEAR(t.norm(), 1.0, 1e-12);
      EXPECT_NEAR(t.dot(f), 0.0, 1e-12 * f.norm());
      // kCw: the part (along f) is on the walker's right, i.e. t x f < 0; kCcw: on the left.
      const double side = t.cross(f.normalized());
      if (d == Direction::kCw) {
        EXPECT_NEAR(side, -1.0, 1e-12);
      } else {
        EXPECT_NEAR(side, 1.0, 1e-12);
      }
    }
  }
  // Concretely: the part below (force on it pointing -y), walking cw means walking +x.
  const Vec2 t = tangent_from_force(Vec2{0.0, -3.0}, Direction::kCw);
  EXPECT_NEAR(t.x, 1.0, 1e-12);
  EXPECT_NEAR(t.y, 0.0, 1e-12);
}

TEST(TrackerGeometry, ThePrintedEquations3And4AreNotPerpendicularForAGeneralForce) {
  // dPx = dr Fx/|F|, dPy = -dr Fy/|F| (Ahmad 1987, eq. 3-4 as printed).
  const auto eq34 = [](Vec2 f, double dr) {
    const double n = f.norm();
    return Vec2{dr * f.x / n, -dr * f.y / n};
  };
  const Vec2 f{1.0, 2.0};
  const Vec2 dp = eq34(f, 0.001);
  const double cos_angle = dp.dot(f) / (dp.norm() * f.norm());
  EXPECT_GT(std::fabs(cos_angle), 0.5);  // 127 degrees from F, not 90
  // It is perpendicular only where |Fx| = |Fy|: the rotation is right everywhere.
  int perpendicular = 0;
  for (int i = 0; i < 360; ++i) {
    const double a = i * std::numbers::pi / 180.0;
    const Vec2 g{std::cos(a), std::sin(a)};
    if (std::fabs(eq34(g, 1.0).dot(g)) < 1e-9) ++perpendicular;
    EXPECT_NEAR(tangent_from_force(g, Direction::kCw).dot(g), 0.0, 1e-12);
  }
  EXPECT_EQ(perpendicular, 4);  // 45, 135, 225, 315 degrees
}

TEST(TrackerGeometry, RemovingTheFrictionTiltRecoversTheSurfaceNormal) {
  for (const Direction d : {Direction::kCw, Direction::kCcw}) {
    for (const double mu : {0.0, 0.1, 0.3, 0.6}) {
      const Vec2 n_true = Vec2{0.6, -0.8};           // into the part
      const Vec2 t = tangent_from_force(n_true, d);  // sliding direction
      const Vec2 f = (n_true + t * mu) * 3.0;        // force on the part: N n + mu N t
      const Vec2 n = remove_friction_tilt(f.normalized(), mu, d);
      EXPECT_NEAR(n.x, n_true.x, 1e-12) << "mu " << mu;
      EXPECT_NEAR(n.y, n_true.y, 1e-12) << "mu " << mu;
    }
  }
}

}  // namespace
}  // namespace contourd::tracker
