// The part reader, polygon geometry and contour scoring.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <limits>
#include <numbers>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "contourd/part/contour_csv.hpp"
#include "contourd/part/part.hpp"

namespace contourd::sim {
namespace {

using ::testing::HasSubstr;

const std::filesystem::path kParts = CONTOURD_PARTS_DIR;

std::string part_json(const std::string& outline, const std::string& extra = "",
                      const std::string& units = "mm") {
  return R"({"name": "t", "units": ")" + units + R"(", "outline": )" + outline +
         R"(, "height_mm": 20)" + extra + "}";
}

/// The message of the invalid_argument parse_part() throws for `json`.
std::string rejection(const std::string& json) {
  try {
    (void)parse_part(json, "test.json");
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  ADD_FAILURE() << "accepted: " << json;
  return {};
}

TEST(PartFile, LoadsTheThreeSamples) {
  for (const char* name : {"square-60", "l-bracket", "disc-40"}) {
    const Part p = load_part(kParts / (std::string(name) + ".json"));
    EXPECT_EQ(p.name, name);
    EXPECT_GT(signed_area(p.outline_m), 0.0) << name;
    EXPECT_NEAR(p.height_m, 0.025, 1e-12);
    EXPECT_TRUE(p.warnings.empty()) << name;
  }
}

TEST(PartFile, AppliesThePoseAndConvertsMillimetres) {
  const Part p = load_part(kParts / "l-bracket.json");
  ASSERT_EQ(p.outline_m.size(), 6u);
  // Vertex (80, 0) mm rotated by 12 degrees and moved by (-35, -30) mm.
  const double th = 12.0 * std::numbers::pi / 180.0;
  EXPECT_NEAR(p.outline_m[1].x, 0.080 * std::cos(th) - 0.035, 1e-12);
  EXPECT_NEAR(p.outline_m[1].y, 0.080 * std::sin(th) - 0.030, 1e-12);
  EXPECT_NEAR(p.pose_theta_rad, th, 1e-12);
}

TEST(PartFile, AcceptsMetres) {
  const Part p = parse_part(part_json("[[0,0],[0.05,0],[0,0.05]]", "", "m"), "m.json");
  EXPECT_NEAR(p.outline_m[1].x, 0.05, 1e-12);
}

TEST(PartFile, RejectsFewerThanThreeVertices) {
  const std::string m = rejection(part_json("[[0,0],[10,0]]"));
  EXPECT_THAT(m, HasSubstr("test.json"));
  EXPECT_THAT(m, HasSubstr("at least 3"));
}

TEST(PartFile, RejectsRepeatedVertices) {
  EXPECT_THAT(rejection(part_json("[[0,0],[10,0],[10,0],[0,10]]")), HasSubstr("same point"));
  EXPECT_THAT(rejection(part_json("[[0,0],[10,0],[0,10],[0,0]]")),
              HasSubstr("do not repeat the first vertex"));
}

TEST(PartFile, RejectsCollinearOnlyVertices) {
  EXPECT_THAT(rejection(part_json("[[0,0],[10,0],[20,0],[30,0]]")), HasSubstr("collinear"));
}

TEST(PartFile, RejectsSelfIntersection) {
  // A bow tie.
  EXPECT_THAT(rejection(part_json("[[0,0],[10,10],[10,0],[0,10]]")),
              HasSubstr("intersects itself"));
  // A vertex touching another edge.
  EXPECT_THAT(rejection(part_json("[[0,0],[20,0],[20,20],[10,0],[0,20]]")),
              HasSubstr("intersects itself"));
  // An edge folding back on its neighbour.
  EXPECT_THAT(rejection(part_json("[[0,0],[20,0],[10,0],[10,10]]")),
              HasSubstr("intersects itself"));
}

TEST(PartFile, ReversesAClockwiseOutlineAndSaysSo) {
  const Part p = parse_part(part_json("[[0,0],[0,10],[10,10],[10,0]]"), "cw.json");
  EXPECT_GT(signed_area(p.outline_m), 0.0);
  ASSERT_EQ(p.warnings.size(), 1u);
  EXPECT_THAT(p.warnings[0], HasSubstr("cw.json"));
  EXPECT_THAT(p.warnings[0], HasSubstr("clockwise"));
}

TEST(PartFile, RejectsNonFiniteAndNonNumericValues) {
  EXPECT_THAT(rejection(part_json("[[0,0],[1e999,0],[0,10]]")), HasSubstr("not a finite number"));
  EXPECT_THAT(rejection(part_json(R"([[0,0],["10",0],[0,10]])")), HasSubstr("not a number"));
  EXPECT_THAT(rejection(part_json("[[0,0],[NaN,0],[0,10]]")), HasSubstr("not valid JSON"));
  EXPECT_THAT(rejection(part_json("[[0,0],[10,0],[0,10]]", R"(, "pose": {"x_mm": "left"})")),
              HasSubstr("pose x_mm is not a number"));
  // Non-finite values reaching make_part() directly.
  const double nan = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW((void)make_part("n", {{0, 0}, {nan, 0}, {0, 0.01}}, 0.01, {}, 0.0),
               std::invalid_argument);
  EXPECT_THROW((void)make_part("n", {{0, 0}, {0.01, 0}, {0, 0.01}}, 0.01, {nan, 0}, 0.0),
               std::invalid_argument);
}

TEST(PartFile, RejectsUnknownUnits) {
  const std::string m = rejection(part_json("[[0,0],[10,0],[0,10]]", "", "inch"));
  EXPECT_THAT(m, HasSubstr("unknown units \"inch\""));
}

TEST(PartFile, RejectsAPartOutsideTheReachableArea) {
  EXPECT_THAT(rejection(part_json("[[0,0],[10,0],[0,10]]", R"(, "pose": {"x_mm": 145})")),
              HasSubstr("reachable area"));
  EXPECT_THAT(rejection(part_json("[[-200,-10],[10,-10],[0,10]]")), HasSubstr("reachable area"));
}

TEST(PartFile, RejectsMissingFieldsAndBadHeight) {
  EXPECT_THAT(rejection(R"({"units": "mm", "height_mm": 5})"), HasSubstr("\"outline\" is missing"));
  EXPECT_THAT(rejection(R"({"outline": [[0,0],[1,0],[0,1]], "height_mm": 5})"),
              HasSubstr("\"units\" is missing"));
  EXPECT_THAT(rejection(R"({"units": "mm", "outline": [[0,0],[1,0],[0,1]]})"),
              HasSubstr("height_mm"));
  EXPECT_THAT(rejection(R"({"units": "mm", "outline": [[0,0],[1,0],[0,1]], "height_mm": -1})"),
              HasSubstr("height"));
  EXPECT_THAT(rejection(R"({"units": "mm", "outline": [[0,0],[1],[0,1]], "height_mm": 1})"),
              HasSubstr("vertex 1"));
  EXPECT_THAT(rejection("{ not json"), HasSubstr("not valid JSON"));
}

TEST(PartFile, MissingFileThrowsNamingIt) {
  try {
    (void)load_part("/nonexistent/part.json");
    FAIL() << "no exception";
  } catch (const std::runtime_error& e) {
    EXPECT_THAT(e.what(), HasSubstr("/nonexistent/part.json"));
  }
}

// --- Geometry -----------------------------------------------------------------------------

const std::vector<Vec2> kSquare{{-0.03, -0.03}, {0.03, -0.03}, {0.03, 0.03}, {-0.03, 0.03}};
// An L: concave corner at (0.03, 0.03).
const std::vector<Vec2> kEll{{0, 0},       {0.08, 0},    {0.08, 0.03},
                             {0.03, 0.03}, {0.03, 0.07}, {0, 0.07}};

TEST(Geometry, ClosestPointOnTheSquare) {
  const OutlinePoint c = closest_point_on_outline(kSquare, {0.05, 0.01});
  EXPECT_NEAR(c.p_m.x, 0.03, 1e-15);
  EXPECT_NEAR(c.p_m.y, 0.01, 1e-15);
  EXPECT_NEAR(c.distance_m, 0.02, 1e-15);
  EXPECT_EQ(c.edge, 1u);
  // Beyond a corner the corner is nearest.
  const OutlinePoint k = closest_point_on_outline(kSquare, {0.04, 0.04});
  EXPECT_NEAR(k.distance_m, std::sqrt(2.0) * 0.01, 1e-15);
}

TEST(Geometry, SignedDistanceIsNegativeInside) {
  EXPECT_NEAR(signed_distance(kSquare, {0.0, 0.0}), -0.03, 1e-15);
  EXPECT_NEAR(signed_distance(kSquare, {0.029, 0.0}), -0.001, 1e-15);
  EXPECT_NEAR(signed_distance(kSquare, {0.031, 0.0}), 0.001, 1e-15);
  // In the L's notch (outside, near the concave corner).
  EXPECT_NEAR(signed_distance(kEll, {0.05, 0.05}), 0.02, 1e-15);
  EXPECT_NEAR(signed_distance(kEll, {0.02, 0.02}), -std::hypot(0.01, 0.01),
              1e-15);  // concave corner
}

TEST(Geometry, PointInPolygonHandlesConcaveParts) {
  EXPECT_TRUE(point_in_polygon(kEll, {0.01, 0.06}));
  EXPECT_TRUE(point_in_polygon(kEll, {0.07, 0.01}));
  EXPECT_FALSE(point_in_polygon(kEll, {0.05, 0.05}));
  EXPECT_FALSE(point_in_polygon(kEll, {-0.01, 0.01}));
}

TEST(Geometry, PerimeterAreaAndCentroid) {
  EXPECT_NEAR(perimeter(kSquare), 0.24, 1e-15);
  EXPECT_NEAR(signed_area(kSquare), 0.0036, 1e-15);
  EXPECT_NEAR(perimeter(kEll), 0.08 + 0.03 + 0.05 + 0.04 + 0.03 + 0.07, 1e-15);
  EXPECT_NEAR(signed_area(kEll), 0.08 * 0.03 + 0.03 * 0.04, 1e-15);
  const Vec2 c = centroid(kSquare);
  EXPECT_NEAR(c.x, 0.0, 1e-15);
  EXPECT_NEAR(c.y, 0.0, 1e-15);
  EXPECT_TRUE(point_in_polygon(kEll, interior_point(kEll)));
  // A thin C whose centroid is outside it still gets an interior point.
  const std::vector<Vec2> c_shape{{0, 0},         {0.05, 0},     {0.05, 0.005}, {0.005, 0.005},
                                  {0.005, 0.045}, {0.05, 0.045}, {0.05, 0.05},  {0, 0.05}};
  EXPECT_FALSE(point_in_polygon(c_shape, centroid(c_shape)));
  EXPECT_TRUE(point_in_polygon(c_shape, interior_point(c_shape)));
}

// --- Score --------------------------------------------------------------------------------

Part square_part() { return make_part("sq", kSquare, 0.02, {}, 0.0); }

/// Points around the square offset by `offset_m` along the outward normal (negative = inside),
/// every `step_m`, starting mid-edge, going CCW `turns` of the way round.
std::vector<Vec2> around_square(double offset_m, double step_m, double share = 1.0) {
  std::vector<Vec2> pts;
  const double h = 0.03 + offset_m;
  const double side = 2.0 * h;
  const double total = 4.0 * side * share;
  for (double s = 0.0; s <= total + 1e-12; s += step_m) {
    double u = std::fmod(s + h, 4.0 * side);  // start at (h, 0) on the right edge
    Vec2 p;
    if (u < side)
      p = {h, -h + u};
    else if ((u -= side) < side)
      p = {h - u, h};
    else if ((u -= side) < side)
      p = {-h, h - u};
    else {
      u -= side;
      p = {-h + u, -h};
    }
    pts.push_back(p);
  }
  return pts;
}

TEST(Score, AShrunkLoopScoresItsShrink) {
  const auto pts = around_square(-0.0005, 0.002);
  const ContourScore s = score_contour(square_part(), pts);
  EXPECT_NEAR(s.rms_m, 0.0005, 1e-9);
  EXPECT_NEAR(s.max_m, 0.0005, 1e-9);
  EXPECT_NEAR(s.mean_signed_m, -0.0005, 1e-9);
  EXPECT_TRUE(s.closed);
  EXPECT_NEAR(s.turns, 1.0, 1e-9);
  // The corners of a loop shrunk by 0.5 mm stay within 1 mm: full coverage.
  EXPECT_GT(s.coverage, 0.98);
}

TEST(Score, AnOversizedLoopHasPositiveMeanAndLessCoverage) {
  const ContourScore s = score_contour(square_part(), around_square(0.0015, 0.002));
  EXPECT_NEAR(s.mean_signed_m, 0.0015, 2e-5);  // corners are farther
  EXPECT_LT(s.coverage, 0.05);
}

TEST(Score, HalfALoopIsNotClosedAndCoversHalf) {
  const ContourScore s = score_contour(square_part(), around_square(0.0, 0.001, 0.5));
  EXPECT_FALSE(s.closed);
  EXPECT_NEAR(s.coverage, 0.5, 0.01);
  EXPECT_NEAR(s.turns, 0.5, 0.01);
}

TEST(Score, ABackAndForthScribbleIsNotClosed) {
  // Ends where it started but never goes round.
  std::vector<Vec2> pts{{0.03, 0.0}, {0.03, 0.01}, {0.03, 0.02}, {0.03, 0.01}, {0.03, 0.0}};
  const ContourScore s = score_contour(square_part(), pts);
  EXPECT_NEAR(s.closure_gap_m, 0.0, 1e-15);
  EXPECT_FALSE(s.closed);
}

TEST(Score, NoisyPointsGiveTheirRms) {
  std::mt19937 rng(7);
  std::normal_distribution<double> noise(0.0, 0.0002);
  auto pts = around_square(0.0, 0.001);
  // Move each point along its outward normal by noise; normals are axis-aligned away from corners.
  std::vector<Vec2> moved;
  for (const Vec2& p : pts) {
    if (std::abs(std::abs(p.x) - std::abs(p.y)) < 0.002) continue;  // skip corners
    const double d = noise(rng);
    moved.push_back(std::abs(p.x) > std::abs(p.y) ? Vec2{p.x + (p.x > 0 ? d : -d), p.y}
                                                  : Vec2{p.x, p.y + (p.y > 0 ? d : -d)});
  }
  const ContourScore s = score_contour(square_part(), moved);
  EXPECT_NEAR(s.rms_m, 0.0002, 0.00003);
  EXPECT_NEAR(s.mean_signed_m, 0.0, 0.00003);
}

TEST(Score, NoPointsScoreNothing) {
  const ContourScore s = score_contour(square_part(), std::vector<Vec2>{});
  EXPECT_EQ(s.points, 0u);
  EXPECT_FALSE(s.closed);
  EXPECT_EQ(s.coverage, 0.0);
}

}  // namespace
}  // namespace contourd::sim

// --- Contour CSV ---------------------------------------------------------------------------

namespace contourd::sim {
namespace {

std::string csv_rejection(const std::string& text, std::string_view x = "x_mm",
                          std::string_view y = "y_mm") {
  try {
    (void)parse_contour_csv(text, "c.csv", x, y);
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  ADD_FAILURE() << "accepted: " << text;
  return {};
}

TEST(ContourCsv, ReadsTheExportColumnsInMetres) {
  const std::string text =
      "# comment\nseq,t_s,x_mm,y_mm,raw_x_mm,raw_y_mm,fx_n,fy_n,q1_rad\n"
      "0,0.0,30.5,1.0,29.5,1.0,0.1,0.2,0.3\n\n1,0.1,30.5,2.0,29.4,2.0,0.1,0.2,0.3\r\n";
  const auto p = parse_contour_csv(text, "c.csv");
  ASSERT_EQ(p.size(), 2u);
  EXPECT_NEAR(p[1].x, 0.0305, 1e-15);
  EXPECT_NEAR(p[1].y, 0.002, 1e-15);
  const auto raw = parse_contour_csv(text, "c.csv", "raw_x_mm", "raw_y_mm");
  EXPECT_NEAR(raw[1].x, 0.0294, 1e-15);
}

TEST(ContourCsv, RejectsBadFilesWithTheLineNumber) {
  EXPECT_THAT(csv_rejection(""), HasSubstr("no header"));
  EXPECT_THAT(csv_rejection("seq,t_s,x,y\n"), HasSubstr("c.csv:1: header has no column \"x_mm\""));
  EXPECT_THAT(csv_rejection("seq,x_mm,y_mm\n0,1,2\n1,2\n"),
              HasSubstr("c.csv:3: expected 3 fields, got 2"));
  EXPECT_THAT(csv_rejection("seq,x_mm,y_mm\n0,1,2\n1,2,zz\n"),
              HasSubstr("c.csv:3: field \"y_mm\" is not a finite number: \"zz\""));
  EXPECT_THAT(csv_rejection("seq,x_mm,y_mm\n0,1e999,2\n"), HasSubstr("c.csv:2:"));
  EXPECT_THAT(csv_rejection("seq,x_mm,y_mm\n0,1.5x,2\n"), HasSubstr("c.csv:2:"));
  EXPECT_THAT(csv_rejection("seq,x_mm,y_mm\n0,1,2\n", "raw_x_mm", "raw_y_mm"),
              HasSubstr("no column \"raw_x_mm\""));
}

}  // namespace
}  // namespace contourd::sim
