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

// A 2 mm tip beside a 10 mm square 20 mm high: its gap to the side while it can meet it, none
// above the top.
TEST(PartGeometry, TheSideGapIsTheDistanceOffTheSideLessTheTipWhileBelowTheTop) {
  const Part p = parse_part(part_json("[[0,0],[10,0],[10,10],[0,10]]"), "sq.json");
  EXPECT_NEAR(side_gap_m(p, {0.013, 0.005, 0.010}, 0.002), 0.001, 1e-12);
  EXPECT_NEAR(side_gap_m(p, {0.0115, 0.005, 0.021}, 0.002), -0.0005, 1e-12);
  EXPECT_EQ(side_gap_m(p, {0.013, 0.005, 0.023}, 0.002), std::numeric_limits<double>::infinity());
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

// --- Parts of several solids ------------------------------------------------------------

/// A part file of solids; each entry of `solids` is the text of one solid object.
std::string solids_json(const std::vector<std::string>& solids, const std::string& extra = "") {
  std::string list;
  for (const std::string& s : solids) list += (list.empty() ? "" : ", ") + s;
  return R"({"name": "plate", "units": "mm", "solids": [)" + list + "]" + extra + "}";
}

std::string solid_json(const std::string& outline, const std::string& at,
                       const std::string& height = R"("height_mm": 20)") {
  return R"({"outline": )" + outline + ", " + height + (at.empty() ? "" : R"(, "at": )" + at) + "}";
}

const std::string kTenSquare = "[[0,0],[10,0],[10,10],[0,10]]";

TEST(PartSolids, PlacesEachSolidByItsAtThenThePartByItsPose) {
  const Part p =
      parse_part(solids_json({solid_json(kTenSquare, R"({"x_mm": -50, "y_mm": 0})"),
                              solid_json(kTenSquare, R"({"x_mm": 30, "y_mm": 5, "theta_deg": 90})",
                                         R"("height_mm": 12)")},
                             R"(, "pose": {"x_mm": 10, "y_mm": -20, "theta_deg": 90})"),
                 "plate.json");
  ASSERT_EQ(p.solids.size(), 2u);
  EXPECT_TRUE(p.warnings.empty());
  // Solid 1's vertex (10, 0): turned by 90 deg to (0, 10), at (30, 5) -> (30, 15) in the part's
  // frame; the pose turns that to (-15, 30) and moves it to (-5, 10).
  EXPECT_NEAR(p.solids[1].local_outline_m[1].x, 0.030, 1e-12);
  EXPECT_NEAR(p.solids[1].local_outline_m[1].y, 0.015, 1e-12);
  EXPECT_NEAR(p.solids[1].outline_m[1].x, -0.005, 1e-12);
  EXPECT_NEAR(p.solids[1].outline_m[1].y, 0.010, 1e-12);
  EXPECT_NEAR(p.solids[1].height_m, 0.012, 1e-12);
  EXPECT_NEAR(p.solids[0].height_m, 0.020, 1e-12);
  EXPECT_GT(signed_area(p.solids[1].outline_m), 0.0);
  // The one-outline fields are solid 0's.
  EXPECT_EQ(p.outline_m.size(), p.solids[0].outline_m.size());
  for (std::size_t i = 0; i < p.outline_m.size(); ++i) {
    EXPECT_EQ(p.outline_m[i].x, p.solids[0].outline_m[i].x);
    EXPECT_EQ(p.outline_m[i].y, p.solids[0].outline_m[i].y);
    EXPECT_EQ(p.local_outline_m[i].x, p.solids[0].local_outline_m[i].x);
  }
  EXPECT_EQ(p.height_m, p.solids[0].height_m);
}

TEST(PartSolids, WithPoseMovesEverySolidAndAOneOutlinePartHasOneSolid) {
  const Part p = parse_part(solids_json({solid_json(kTenSquare, R"({"x_mm": -50})"),
                                         solid_json(kTenSquare, R"({"x_mm": 50})")}),
                            "plate.json");
  const Part moved = with_pose(p, {0.01, 0.02}, std::numbers::pi / 2);
  ASSERT_EQ(moved.solids.size(), 2u);
  for (std::size_t k = 0; k < 2; ++k) {
    for (std::size_t i = 0; i < 4; ++i) {
      const Vec2 want =
          p.solids[k].local_outline_m[i].rotated(std::numbers::pi / 2) + Vec2{0.01, 0.02};
      EXPECT_NEAR(moved.solids[k].outline_m[i].x, want.x, 1e-12);
      EXPECT_NEAR(moved.solids[k].outline_m[i].y, want.y, 1e-12);
    }
  }
  EXPECT_NEAR(moved.outline_m[0].x, moved.solids[0].outline_m[0].x, 0.0);

  const Part one = make_part("one", {{0, 0}, {0.01, 0}, {0, 0.01}}, 0.005, {0.02, 0}, 0.0);
  ASSERT_EQ(one.solids.size(), 1u);
  EXPECT_NEAR(one.solids[0].outline_m[1].x, 0.03, 1e-12);
  EXPECT_EQ(one.solids[0].height_m, 0.005);
  const Part file = load_part(kParts / "square-60.json");
  ASSERT_EQ(file.solids.size(), 1u);
  EXPECT_EQ(file.solids[0].outline_m.size(), 4u);
}

TEST(PartSolids, RejectsBothOrNeitherOutlineAndSolids) {
  EXPECT_THAT(rejection(R"({"units": "mm", "outline": )" + kTenSquare +
                        R"(, "height_mm": 5, "solids": [)" + solid_json(kTenSquare, "") + "]}"),
              HasSubstr("both \"outline\" and \"solids\""));
  EXPECT_THAT(rejection(R"({"units": "mm"})"), HasSubstr("\"solids\""));
  EXPECT_THAT(rejection(R"({"units": "mm", "height_mm": 5, "solids": [)" +
                        solid_json(kTenSquare, "") + "]}"),
              HasSubstr("\"height_mm\" is given next to \"solids\""));
  EXPECT_THAT(rejection(R"({"units": "mm", "solids": []})"), HasSubstr("non-empty array"));
  EXPECT_THAT(rejection(R"({"units": "mm", "solids": [5]})"),
              HasSubstr("solid 0: is not an object"));
}

TEST(PartSolids, NamesTheSolidThatIsWrong) {
  const std::string good = solid_json(kTenSquare, R"({"x_mm": -50})");
  const auto second = [&](const std::string& bad) {
    const std::string m = rejection(solids_json({good, bad}));
    EXPECT_THAT(m, HasSubstr("test.json: solid 1: "));
    return m;
  };
  EXPECT_THAT(second(R"({"height_mm": 20})"), HasSubstr("\"outline\" is missing"));
  EXPECT_THAT(second(solid_json("[[0,0],[10,0]]", "")), HasSubstr("at least 3"));
  EXPECT_THAT(second(solid_json("[[0,0],[10,10],[10,0],[0,10]]", "")),
              HasSubstr("intersects itself"));
  EXPECT_THAT(second(solid_json("[[0,0],[10,0],[10,0],[0,10]]", "")), HasSubstr("same point"));
  EXPECT_THAT(second(solid_json("[[0,0],[10,0],[20,0]]", "")), HasSubstr("collinear"));
  EXPECT_THAT(second(solid_json(kTenSquare, "", R"("height_m": 0)")), HasSubstr("height"));
  EXPECT_THAT(second(solid_json(kTenSquare, "", R"("depth_mm": 3)")),
              HasSubstr("\"height_mm\" is missing"));
  EXPECT_THAT(second(solid_json(kTenSquare, R"({"x_mm": "left"})")),
              HasSubstr("at x_mm is not a number"));
  EXPECT_THAT(second(solid_json(kTenSquare, R"({"x_mm": 145})")), HasSubstr("reachable area"));
  EXPECT_THAT(second(solid_json("[[0,0],[1,0],[1,1],[\"a\",1]]", "")),
              HasSubstr("outline vertex 3 x is not a number"));
}

TEST(PartSolids, RejectsSolidsThatOverlapTouchOrNest) {
  const std::string a = solid_json(kTenSquare, "");
  EXPECT_THAT(rejection(solids_json({a, solid_json(kTenSquare, R"({"x_mm": 5, "y_mm": 5})")})),
              HasSubstr("solids 0 and 1 overlap or touch"));
  EXPECT_THAT(rejection(solids_json({a, solid_json(kTenSquare, R"({"x_mm": 10})")})),
              HasSubstr("solids 0 and 1 overlap or touch"));
  // One inside the other, no edges crossing.
  EXPECT_THAT(rejection(solids_json({solid_json("[[-50,-50],[50,-50],[50,50],[-50,50]]", ""),
                                     solid_json("[[0,0],[40,0],[0,40]]", "")})),
              HasSubstr("solids 0 and 1 overlap or touch"));
  // Apart: accepted, clockwise solid reversed and named.
  const Part p =
      parse_part(solids_json({a, solid_json("[[0,0],[0,10],[10,10],[10,0]]", R"({"x_mm": 10.5})")}),
                 "apart.json");
  ASSERT_EQ(p.warnings.size(), 1u);
  EXPECT_THAT(p.warnings[0], HasSubstr("apart.json: solid 1: outline was clockwise"));
  EXPECT_THROW((void)make_part_from_solids("none", {}, {}, 0.0), std::invalid_argument);
}

TEST(PartSolids, TheCalibrationPlateIsSevenFineDiscsAndABar) {
  const Part p = load_part(kParts / "calibration-plate.json");
  EXPECT_EQ(p.name, "calibration-plate");
  EXPECT_TRUE(p.warnings.empty());
  EXPECT_EQ(p.pose_xy_m.x, 0.0);
  EXPECT_EQ(p.pose_xy_m.y, 0.0);
  EXPECT_EQ(p.pose_theta_rad, 0.0);
  ASSERT_EQ(p.solids.size(), 8u);
  // The file's documented geometry (sim/parts/README.md): 12 mm discs centred on the corners of
  // a 190 mm square (solids 0-3), on its centre and the middles of its x sides (5-7).
  const double radius_m = 0.012;
  const std::size_t discs[] = {0, 1, 2, 3, 5, 6, 7};
  const Vec2 centres_m[] = {{0.095, 0.095}, {-0.095, 0.095}, {-0.095, -0.095}, {0.095, -0.095},
                            {0.0, 0.0},     {-0.095, 0.0},   {0.095, 0.0}};
  for (std::size_t d = 0; d < 7; ++d) {
    const std::size_t k = discs[d];
    const Solid& disc = p.solids[k];
    EXPECT_NEAR(disc.height_m, 0.020, 1e-12);
    const Vec2 c = centroid(disc.outline_m);
    EXPECT_NEAR(c.x, centres_m[d].x, 1e-9) << "disc " << k;
    EXPECT_NEAR(c.y, centres_m[d].y, 1e-9) << "disc " << k;
    // Every vertex on the circle, every facet within 5 um of it.
    double worst_m = 0.0;
    const std::size_t n = disc.outline_m.size();
    for (std::size_t i = 0; i < n; ++i) {
      const Vec2 a = disc.outline_m[i], b = disc.outline_m[(i + 1) % n];
      EXPECT_NEAR((a - c).norm(), radius_m, 1e-8);
      worst_m = std::max(worst_m, radius_m - ((a + b) * 0.5 - c).norm());
    }
    EXPECT_LT(worst_m, 0.005e-3) << "disc " << k;
  }
  const Solid& bar = p.solids[4];
  ASSERT_EQ(bar.outline_m.size(), 4u);
  EXPECT_NEAR((bar.outline_m[1] - bar.outline_m[0]).norm(), 0.120, 1e-12);
  EXPECT_NEAR((bar.outline_m[2] - bar.outline_m[1]).norm(), 0.012, 1e-12);
  EXPECT_NEAR(bar.height_m, 0.020, 1e-12);
  // On the -y side, clear of the discs by more than a probe tip and 10 mm of approach.
  EXPECT_LT(centroid(bar.outline_m).y, -0.1);
  for (const std::size_t k : discs) {
    const Vec2 c = centroid(p.solids[k].outline_m);
    double gap_m = std::numeric_limits<double>::infinity();
    for (const Vec2& v : p.solids[k].outline_m)
      gap_m = std::min(gap_m, std::abs(signed_distance(bar.outline_m, v)));
    EXPECT_GT(gap_m, 0.024) << "disc " << k << " at " << c.x << ", " << c.y;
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
