#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <stdexcept>

#include "contourd/fit/outline.hpp"

namespace contourd::fit {
namespace {

// A 40 x 20 mm rectangle centred on (10, 5) mm, clockwise as a CW trace records it.
std::vector<Vec2> rectangle_cw() {
  return {{-0.010, 0.015}, {0.030, 0.015}, {0.030, -0.005}, {-0.010, -0.005}};
}

TEST(Outline, AreaCentroidAndPerimeterOfARectangleEitherWay) {
  const Outline cw(rectangle_cw());
  EXPECT_FALSE(cw.counter_clockwise());
  EXPECT_NEAR(cw.signed_area_m2(), -0.040 * 0.020, 1e-12);
  EXPECT_NEAR(cw.perimeter_m(), 0.120, 1e-12);
  EXPECT_NEAR(cw.centroid_m().x, 0.010, 1e-12);
  EXPECT_NEAR(cw.centroid_m().y, 0.005, 1e-12);
  auto pts = rectangle_cw();
  std::reverse(pts.begin(), pts.end());
  const Outline ccw(pts);
  EXPECT_TRUE(ccw.counter_clockwise());
  EXPECT_NEAR(ccw.centroid_m().x, 0.010, 1e-12);
}

TEST(Outline, ClosestPointIsSignedAndItsNormalPointsOutEitherWay) {
  for (bool reverse : {false, true}) {
    auto pts = rectangle_cw();
    if (reverse) std::reverse(pts.begin(), pts.end());
    const Outline o(pts);
    const auto out = o.closest({0.010, 0.018});  // 3 mm above the top edge
    EXPECT_NEAR(out.distance_m, 0.003, 1e-12);
    EXPECT_NEAR(out.point_m.y, 0.015, 1e-12);
    EXPECT_NEAR(out.normal_out.y, 1.0, 1e-12);
    const auto in = o.closest({0.028, 0.005});  // 2 mm inside the right edge
    EXPECT_NEAR(in.distance_m, -0.002, 1e-12);
    EXPECT_NEAR(in.normal_out.x, 1.0, 1e-12);
    EXPECT_TRUE(o.contains({0.0, 0.0}));
    EXPECT_FALSE(o.contains({0.031, 0.0}));
  }
}

TEST(Outline, ArcLengthRunsInThePointsOrderAndWraps) {
  const Outline o(rectangle_cw());
  const auto c = o.closest({0.030 + 0.001, 0.005});  // right edge, middle: second edge
  EXPECT_EQ(c.segment, 1u);
  EXPECT_NEAR(c.s_m, 0.040 + 0.010, 1e-12);
  const Vec2 p = o.at(0.050 + o.perimeter_m());
  EXPECT_NEAR(p.x, 0.030, 1e-12);
  EXPECT_NEAR(p.y, 0.005, 1e-12);
  EXPECT_NEAR(o.normal_out_at(0.050).x, 1.0, 1e-12);
}

TEST(Outline, TurnIsPositiveAtConvexAndNegativeAtConcaveVertices) {
  // An L: the vertex at (0.01, 0.01) is re-entrant.
  const Outline l({{0, 0}, {0.02, 0}, {0.02, 0.01}, {0.01, 0.01}, {0.01, 0.02}, {0, 0.02}});
  EXPECT_NEAR(l.turn_rad(1), std::numbers::pi / 2, 1e-12);
  EXPECT_NEAR(l.turn_rad(3), -std::numbers::pi / 2, 1e-12);
}

TEST(Pose2, ComposesInvertsAndMovesAnOutline) {
  const Pose2 a{0.010, -0.020, 0.3};
  const Pose2 b{-0.004, 0.007, -1.1};
  const Vec2 p{0.05, 0.02};
  const Vec2 ab = (a * b).apply(p), a_b = a.apply(b.apply(p));
  EXPECT_NEAR(ab.x, a_b.x, 1e-15);
  EXPECT_NEAR(ab.y, a_b.y, 1e-15);
  const Vec2 back = a.inverse().apply(a.apply(p));
  EXPECT_NEAR(back.x, p.x, 1e-15);
  EXPECT_NEAR(back.y, p.y, 1e-15);
  const Outline moved = Outline(rectangle_cw()).transformed({0.0, 0.0, std::numbers::pi / 2});
  EXPECT_NEAR(moved.centroid_m().x, -0.005, 1e-12);
  EXPECT_NEAR(moved.centroid_m().y, 0.010, 1e-12);
  EXPECT_NEAR(wrap_angle_rad(3 * std::numbers::pi), std::numbers::pi, 1e-12);
}

TEST(Outline, RefusesTooFewPointsNonFiniteAndNoArea) {
  EXPECT_THROW(Outline({{0, 0}, {1, 0}, {1, 0}}), std::invalid_argument);
  EXPECT_THROW(Outline({{0, 0}, {1, NAN}, {1, 1}}), std::invalid_argument);
  EXPECT_THROW(Outline({{0, 0}, {1, 0}, {2, 0}}), std::invalid_argument);
}

}  // namespace
}  // namespace contourd::fit
