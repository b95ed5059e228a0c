// Exports: CSV, JSON, SVG and DXF structure, round trips and edge cases.

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <locale>
#include <map>
#include <nlohmann/json.hpp>
#include <numbers>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "contourd/clients/export.hpp"
#include "xml_check.hpp"

namespace contourd::clients {
namespace {

using test_support::parse_xml;
using test_support::polyline_points;
using test_support::XmlDocument;
using test_support::XmlElement;
using ::testing::HasSubstr;

// A wobbly closed loop of `n` points round (cx, cy), seeded, with 3 joints.
ExportContour sample_contour(std::size_t n, unsigned seed, bool closed = true) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> wobble(-0.3, 0.3);
  std::uniform_real_distribution<double> force(2.0, 4.5);
  ExportContour c;
  c.meta.id = 42;
  c.meta.name = "square-60";
  c.meta.mode = "continuous";
  c.meta.params = {{"f_touch_n", 3.0}, {"step_m", 0.001}, {"stop_radius_m", 0.003}};
  c.meta.closed = closed;
  c.meta.complete = true;
  c.meta.duration_s = 12.5;
  c.meta.created = std::chrono::system_clock::time_point(std::chrono::seconds(1'797'000'000));
  const double cx = -12.25, cy = 7.5, r = 30.0;
  double perimeter = 0.0;
  for (std::size_t i = 0; i < n; ++i) {
    const double a = -2.0 * std::numbers::pi * static_cast<double>(i) / static_cast<double>(n);
    ExportPoint p;
    p.seq = static_cast<std::uint32_t>(i);
    p.t_s = 0.0123456 * static_cast<double>(i);
    p.x_mm = cx + (r + wobble(rng)) * std::cos(a);
    p.y_mm = cy + (r + wobble(rng)) * std::sin(a);
    p.raw_x_mm = p.x_mm + 0.4 * std::cos(a);
    p.raw_y_mm = p.y_mm + 0.4 * std::sin(a);
    const double f = force(rng);
    p.fx_n = -f * std::cos(a);
    p.fy_n = -f * std::sin(a);
    p.q_rad = {0.1 + 1e-3 * static_cast<double>(i), -0.7123456789, 1.23456789012};
    if (i > 0) {
      perimeter += std::hypot(p.x_mm - c.points.back().x_mm, p.y_mm - c.points.back().y_mm);
    }
    c.points.push_back(std::move(p));
  }
  c.meta.perimeter_mm = perimeter;
  return c;
}

std::vector<std::string> split(const std::string& s, char sep) {
  std::vector<std::string> out;
  std::string cur;
  for (const char ch : s) {
    if (ch == sep) {
      out.push_back(cur);
      cur.clear();
    } else {
      cur += ch;
    }
  }
  out.push_back(cur);
  return out;
}

std::vector<std::string> lines_of(const std::string& s) {
  std::vector<std::string> out = split(s, '\n');
  if (!out.empty() && out.back().empty()) out.pop_back();
  return out;
}

std::string caption_text(const XmlDocument& doc) {
  std::string all;
  for (const auto& e : doc.elements) {
    if (e.name == "text") all += e.text + "\n";
  }
  return all;
}

// ---------------------------------------------------------------------------------------------
// Formats

TEST(ExportFormat, ParsesTheFourNamesAndRejectsOthersByName) {
  EXPECT_EQ(parse_export_format("csv"), ExportFormat::kCsv);
  EXPECT_EQ(parse_export_format("json"), ExportFormat::kJson);
  EXPECT_EQ(parse_export_format("svg"), ExportFormat::kSvg);
  EXPECT_EQ(parse_export_format("dxf"), ExportFormat::kDxf);
  try {
    (void)parse_export_format("pdf");
    FAIL() << "pdf accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("pdf"));
  }
}

TEST(ExportFormat, WritesUtcTimesInIso8601) {
  EXPECT_EQ(format_utc(std::chrono::system_clock::time_point(std::chrono::seconds(0))),
            "1970-01-01T00:00:00Z");
  EXPECT_EQ(format_utc(std::chrono::system_clock::time_point(std::chrono::seconds(1'797'000'000))),
            "2026-12-11T14:40:00Z");
}

// ---------------------------------------------------------------------------------------------
// CSV

TEST(CsvExport, HeaderNamesEveryColumnWithItsUnit) {
  EXPECT_EQ(csv_header(0), "seq,t_s,x_mm,y_mm,raw_x_mm,raw_y_mm,fx_n,fy_n");
  EXPECT_EQ(csv_header(3), "seq,t_s,x_mm,y_mm,raw_x_mm,raw_y_mm,fx_n,fy_n,q1_rad,q2_rad,q3_rad");
}

TEST(CsvExport, HasOneRowPerPointWithEveryColumn) {
  const ExportContour c = sample_contour(257, 1);
  std::ostringstream out;
  write_csv(out, c);
  const auto lines = lines_of(out.str());
  ASSERT_EQ(lines.size(), c.points.size() + 1);
  EXPECT_EQ(lines[0], csv_header(3));
  for (std::size_t i = 1; i < lines.size(); ++i) {
    const auto fields = split(lines[i], ',');
    ASSERT_EQ(fields.size(), 11U) << "row " << i << ": " << lines[i];
    EXPECT_EQ(fields[0], std::to_string(i - 1));
  }
}

TEST(CsvExport, NumbersRoundTripToTheirPrintedPrecision) {
  const ExportContour c = sample_contour(100, 2);
  std::ostringstream out;
  write_csv(out, c);
  const auto lines = lines_of(out.str());
  ASSERT_EQ(lines.size(), c.points.size() + 1);
  for (std::size_t i = 0; i < c.points.size(); ++i) {
    const ExportPoint& p = c.points[i];
    const auto f = split(lines[i + 1], ',');
    ASSERT_EQ(f.size(), 11U);
    EXPECT_EQ(std::stoul(f[0]), p.seq);
    EXPECT_NEAR(std::stod(f[1]), p.t_s, 0.5e-6);
    EXPECT_NEAR(std::stod(f[2]), p.x_mm, 0.5e-4);
    EXPECT_NEAR(std::stod(f[3]), p.y_mm, 0.5e-4);
    EXPECT_NEAR(std::stod(f[4]), p.raw_x_mm, 0.5e-4);
    EXPECT_NEAR(std::stod(f[5]), p.raw_y_mm, 0.5e-4);
    EXPECT_NEAR(std::stod(f[6]), p.fx_n, 0.5e-4);
    EXPECT_NEAR(std::stod(f[7]), p.fy_n, 0.5e-4);
    for (std::size_t j = 0; j < 3; ++j) EXPECT_NEAR(std::stod(f[8 + j]), p.q_rad[j], 0.5e-8);
  }
}

TEST(CsvExport, UsesFixedNotationWithoutNegativeZero) {
  ExportPoint p;
  p.seq = 7;
  p.x_mm = -0.00001;  // rounds to zero at 4 decimals
  p.y_mm = 1e-9;
  p.fx_n = 1234567.0;
  p.q_rad = {-1e-12};
  EXPECT_EQ(csv_row(p, 1), "7,0.000000,0.0000,0.0000,0.0000,0.0000,1234567.0000,0.0000,0.00000000");
}

TEST(CsvExport, LeavesMissingJointFieldsEmpty) {
  ExportContour c = sample_contour(3, 3);
  c.points[1].q_rad.resize(1);
  std::ostringstream out;
  write_csv(out, c);
  const auto lines = lines_of(out.str());
  ASSERT_EQ(lines.size(), 4U);
  const auto f = split(lines[2], ',');
  ASSERT_EQ(f.size(), 11U);
  EXPECT_FALSE(f[8].empty());
  EXPECT_TRUE(f[9].empty());
  EXPECT_TRUE(f[10].empty());
}

// A locale whose decimal point is a comma, like de_DE (not installed on these machines).
struct CommaDecimal : std::numpunct<char> {
  char do_decimal_point() const override { return ','; }
  char do_thousands_sep() const override { return '.'; }
  std::string do_grouping() const override { return "\3"; }
};

TEST(CsvExport, IgnoresTheGlobalLocale) {
  const ExportContour c = sample_contour(20, 4);
  std::ostringstream plain;
  write_csv(plain, c);
  const std::locale previous =
      std::locale::global(std::locale(std::locale::classic(), new CommaDecimal));
  std::ostringstream localized;
  localized.imbue(std::locale());
  write_csv(localized, c);
  const std::string json = to_json(c);
  const std::string svg = to_svg(c);
  std::locale::global(previous);
  EXPECT_EQ(localized.str(), plain.str());
  EXPECT_EQ(json, to_json(c));
  EXPECT_EQ(svg, to_svg(c));
}

// ---------------------------------------------------------------------------------------------
// JSON

TEST(JsonExport, ParsesAndHoldsEveryMetadataField) {
  ExportContour c = sample_contour(30, 5, /*closed=*/false);
  c.meta.complete = false;
  c.meta.fault = ExportFault{"LOST_CONTACT", "contact lost after 6 bisections"};
  const auto j = nlohmann::json::parse(to_json(c));
  EXPECT_EQ(j.at("format"), "contourd.contour");
  EXPECT_EQ(j.at("version"), 1);
  EXPECT_EQ(j.at("id"), 42);
  EXPECT_EQ(j.at("name"), "square-60");
  EXPECT_EQ(j.at("mode"), "continuous");
  EXPECT_EQ(j.at("params").size(), 3U);
  EXPECT_DOUBLE_EQ(j.at("params").at("f_touch_n").get<double>(), 3.0);
  EXPECT_EQ(j.at("closed"), false);
  EXPECT_EQ(j.at("complete"), false);
  EXPECT_DOUBLE_EQ(j.at("perimeter_mm").get<double>(), c.meta.perimeter_mm);
  EXPECT_DOUBLE_EQ(j.at("duration_s").get<double>(), 12.5);
  EXPECT_EQ(j.at("fault").at("code"), "LOST_CONTACT");
  EXPECT_EQ(j.at("fault").at("message"), "contact lost after 6 bisections");
  EXPECT_EQ(j.at("created"), "2026-12-11T14:40:00Z");
  EXPECT_EQ(j.at("point_count"), 30);
  EXPECT_EQ(j.at("joints"), 3);
}

TEST(JsonExport, HoldsEveryPointExactly) {
  const ExportContour c = sample_contour(64, 6);
  const auto j = nlohmann::json::parse(to_json(c));
  EXPECT_TRUE(j.at("fault").is_null());
  const auto& pts = j.at("points");
  ASSERT_EQ(pts.size(), c.points.size());
  for (std::size_t i = 0; i < c.points.size(); ++i) {
    const ExportPoint& p = c.points[i];
    const auto& q = pts[i];
    EXPECT_EQ(q.at("seq"), p.seq);
    // JSON numbers are written shortest-round-trip: exact.
    EXPECT_EQ(q.at("t_s").get<double>(), p.t_s);
    EXPECT_EQ(q.at("x_mm").get<double>(), p.x_mm);
    EXPECT_EQ(q.at("y_mm").get<double>(), p.y_mm);
    EXPECT_EQ(q.at("raw_x_mm").get<double>(), p.raw_x_mm);
    EXPECT_EQ(q.at("raw_y_mm").get<double>(), p.raw_y_mm);
    EXPECT_EQ(q.at("fx_n").get<double>(), p.fx_n);
    EXPECT_EQ(q.at("fy_n").get<double>(), p.fy_n);
    EXPECT_EQ(q.at("q_rad").get<std::vector<double>>(), p.q_rad);
  }
}

TEST(JsonExport, WritesNonFiniteNumbersAsNull) {
  ExportContour c = sample_contour(2, 7);
  c.points[1].fx_n = std::numeric_limits<double>::quiet_NaN();
  c.meta.perimeter_mm = std::numeric_limits<double>::infinity();
  const auto j = nlohmann::json::parse(to_json(c));
  EXPECT_TRUE(j.at("points")[1].at("fx_n").is_null());
  EXPECT_TRUE(j.at("perimeter_mm").is_null());
}

// ---------------------------------------------------------------------------------------------
// SVG

TEST(SvgExport, IsWellFormedXmlWithAnSvgRoot) {
  const XmlDocument doc = parse_xml(to_svg(sample_contour(500, 8)));
  ASSERT_TRUE(doc.well_formed) << doc.error;
  EXPECT_EQ(doc.root, "svg");
  EXPECT_EQ(doc.elements.front().attributes.at("xmlns"), "http://www.w3.org/2000/svg");
}

TEST(SvgExport, PolylinesHoldOneVertexPerPointInMillimetres) {
  const ExportContour c = sample_contour(321, 9);
  const XmlDocument doc = parse_xml(to_svg(c));
  ASSERT_TRUE(doc.well_formed) << doc.error;
  const XmlElement* contour = doc.by_id("contour");
  const XmlElement* raw = doc.by_id("raw");
  ASSERT_NE(contour, nullptr);
  ASSERT_NE(raw, nullptr);
  EXPECT_EQ(contour->name, "polyline");
  const auto cp = polyline_points(*contour);
  const auto rp = polyline_points(*raw);
  ASSERT_EQ(cp.size(), c.points.size());
  ASSERT_EQ(rp.size(), c.points.size());
  for (std::size_t i = 0; i < cp.size(); ++i) {
    EXPECT_NEAR(cp[i].first, c.points[i].x_mm, 0.5e-3);
    EXPECT_NEAR(cp[i].second, c.points[i].y_mm, 0.5e-3);
    EXPECT_NEAR(rp[i].first, c.points[i].raw_x_mm, 0.5e-3);
    EXPECT_NEAR(rp[i].second, c.points[i].raw_y_mm, 0.5e-3);
  }
  EXPECT_NE(contour->attributes.at("stroke"), raw->attributes.at("stroke"));
}

TEST(SvgExport, IsDrawnToScaleInMillimetres) {
  const ExportContour c = sample_contour(100, 10);
  const XmlDocument doc = parse_xml(to_svg(c));
  ASSERT_TRUE(doc.well_formed) << doc.error;
  const auto& svg = doc.elements.front().attributes;
  const std::string width = svg.at("width");
  const std::string height = svg.at("height");
  ASSERT_EQ(width.substr(width.size() - 2), "mm");
  ASSERT_EQ(height.substr(height.size() - 2), "mm");
  std::istringstream vb(svg.at("viewBox"));
  double x = 0, y = 0, w = 0, h = 0;
  vb >> x >> y >> w >> h;
  EXPECT_DOUBLE_EQ(w, std::stod(width));
  EXPECT_DOUBLE_EQ(h, std::stod(height));
  // The drawing group maps table millimetres 1:1 (y flipped).
  const XmlElement* drawing = doc.by_id("drawing");
  ASSERT_NE(drawing, nullptr);
  EXPECT_EQ(drawing->attributes.at("transform").rfind("matrix(1 0 0 -1 ", 0), 0U);
  // The picture is at least as large as the outline's extent (about 60 mm here).
  EXPECT_GT(w, 60.0);
  EXPECT_GT(h, 60.0);
}

TEST(SvgExport, MarksStartDirectionForceScaleBarAndCaption) {
  const ExportContour c = sample_contour(200, 11);
  const XmlDocument doc = parse_xml(to_svg(c));
  ASSERT_TRUE(doc.well_formed) << doc.error;
  ASSERT_NE(doc.by_id("start"), nullptr);
  EXPECT_NEAR(std::stod(doc.by_id("start")->attributes.at("cx")), c.points[0].x_mm, 1e-3);
  ASSERT_NE(doc.by_id("direction"), nullptr);
  EXPECT_EQ(doc.by_id("direction")->attributes.at("marker-end"), "url(#arrow)");
  ASSERT_NE(doc.by_id("scale-bar"), nullptr);
  ASSERT_NE(doc.by_id("force-legend"), nullptr);
  ASSERT_NE(doc.by_id("grid"), nullptr);
  // One force dot per point, coloured by |F|: forces differ, so colours do.
  const XmlElement* force = doc.by_id("force");
  ASSERT_NE(force, nullptr);
  const std::ptrdiff_t force_index = force - doc.elements.data();
  std::size_t dots = 0;
  std::map<std::string, int> colours;
  for (const auto& e : doc.elements) {
    if (e.parent == force_index && e.name == "circle") {
      ++dots;
      ++colours[e.attributes.at("fill")];
    }
  }
  EXPECT_EQ(dots, c.points.size());
  EXPECT_GT(colours.size(), 10U);
  const std::string caption = caption_text(doc);
  EXPECT_THAT(caption, HasSubstr("square-60"));
  EXPECT_THAT(caption, HasSubstr("contour 42"));
  EXPECT_THAT(caption, HasSubstr("200 points"));
  EXPECT_THAT(caption, HasSubstr("continuous"));
  EXPECT_THAT(caption, HasSubstr("2026-12-11T14:40:00Z"));
  char perimeter[32];
  std::snprintf(perimeter, sizeof perimeter, "perimeter %.1f mm", c.meta.perimeter_mm);
  EXPECT_THAT(caption, HasSubstr(perimeter));
}

TEST(SvgExport, EscapesMarkupInNamesAndFaults) {
  ExportContour c = sample_contour(10, 12, false);
  c.meta.name = "<b>&\"part\"'";
  c.meta.fault = ExportFault{"JAM", "force 12 N > 10 N & rising"};
  const XmlDocument doc = parse_xml(to_svg(c));
  ASSERT_TRUE(doc.well_formed) << doc.error;
  const std::string caption = caption_text(doc);
  EXPECT_THAT(caption, HasSubstr("<b>&\"part\"'"));
  EXPECT_THAT(caption, HasSubstr("JAM: force 12 N > 10 N & rising"));
  EXPECT_EQ(doc.by_id("closure"), nullptr);  // an open contour is not drawn closed
}

TEST(SvgExport, EmptyAndSinglePointContoursStayWellFormed) {
  ExportContour c = sample_contour(0, 13);
  XmlDocument doc = parse_xml(to_svg(c));
  ASSERT_TRUE(doc.well_formed) << doc.error;
  ASSERT_NE(doc.by_id("contour"), nullptr);
  EXPECT_TRUE(polyline_points(*doc.by_id("contour")).empty());
  c = sample_contour(1, 13);
  doc = parse_xml(to_svg(c));
  ASSERT_TRUE(doc.well_formed) << doc.error;
  EXPECT_EQ(polyline_points(*doc.by_id("contour")).size(), 1U);
}

// ---------------------------------------------------------------------------------------------
// DXF

class DxfExport : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::temp_directory_path() /
           ("contourd-test-dxf-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::create_directories(dir_);
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }
  std::filesystem::path dir_;
};

TEST_F(DxfExport, ReadsBackAClosedPolylineWithEveryVertex) {
  const ExportContour c = sample_contour(345, 14);
  const auto path = dir_ / "c.dxf";
  write_dxf(path, c);
  const DxfOutline o = read_dxf_outline(path);
  EXPECT_EQ(o.polyline_count, 1U);
  EXPECT_TRUE(o.closed);
  EXPECT_EQ(o.layer, "CONTOUR");
  ASSERT_EQ(o.vertices.size(), c.points.size());
  for (std::size_t i = 0; i < c.points.size(); ++i) {
    EXPECT_NEAR(o.vertices[i].x_mm, c.points[i].x_mm, 1e-9);
    EXPECT_NEAR(o.vertices[i].y_mm, c.points[i].y_mm, 1e-9);
  }
}

TEST_F(DxfExport, IsAnLwPolylineInMillimetres) {
  const std::string text = to_dxf(sample_contour(12, 15));
  EXPECT_THAT(text, HasSubstr("LWPOLYLINE"));
  EXPECT_THAT(text, HasSubstr("AC1015"));
  // $INSUNITS followed by group 70 = 4 (millimetres).
  const auto at = text.find("$INSUNITS");
  ASSERT_NE(at, std::string::npos);
  const auto lines = lines_of(text.substr(at));
  ASSERT_GE(lines.size(), 3U);
  const auto trim = [](std::string s) {
    s.erase(0, s.find_first_not_of(" \r"));
    s.erase(s.find_last_not_of(" \r") + 1);
    return s;
  };
  EXPECT_EQ(trim(lines[1]), "70");
  EXPECT_EQ(trim(lines[2]), "4");
  EXPECT_EQ(trim(lines_of(text).back()), "EOF");
  const DxfOutline o = parse_dxf_outline(text, "<string>");
  EXPECT_EQ(o.vertices.size(), 12U);
}

TEST_F(DxfExport, OpenContourIsNotFlaggedClosed) {
  const auto path = dir_ / "open.dxf";
  write_dxf(path, sample_contour(40, 16, /*closed=*/false));
  const DxfOutline o = read_dxf_outline(path);
  EXPECT_FALSE(o.closed);
  EXPECT_EQ(o.vertices.size(), 40U);
}

TEST_F(DxfExport, RejectsContoursTooShortForAPolyline) {
  EXPECT_THROW(write_dxf(dir_ / "x.dxf", sample_contour(1, 17)), std::invalid_argument);
  ExportContour c = sample_contour(5, 17);
  c.points[2].x_mm = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(write_dxf(dir_ / "y.dxf", c), std::invalid_argument);
}

TEST_F(DxfExport, ReaderNamesTheFileItCannotUse) {
  try {
    (void)read_dxf_outline(dir_ / "missing.dxf");
    FAIL() << "missing file accepted";
  } catch (const std::runtime_error& e) {
    EXPECT_THAT(e.what(), HasSubstr("missing.dxf"));
  }
  const auto empty = dir_ / "no-polyline.dxf";
  std::ofstream(empty)
      << "  0\nSECTION\n  2\nENTITIES\n  0\nLINE\n  8\n0\n 10\n0\n 20\n0\n 11\n1\n 21\n1\n"
         "  0\nENDSEC\n  0\nEOF\n";
  try {
    (void)read_dxf_outline(empty);
    FAIL() << "file without polyline accepted";
  } catch (const std::runtime_error& e) {
    EXPECT_THAT(e.what(), HasSubstr("no-polyline.dxf"));
    EXPECT_THAT(e.what(), HasSubstr("POLYLINE"));
  }
}

TEST_F(DxfExport, ReaderAcceptsAHandWrittenLwPolyline) {
  // The minimal form other CAD tools write: no header, no tables.
  const std::string text =
      "  0\nSECTION\n  2\nENTITIES\n  0\nLWPOLYLINE\n  8\nPART\n 90\n4\n 70\n1\n"
      " 10\n0.0\n 20\n0.0\n 10\n60.0\n 20\n0.0\n 10\n60.0\n 20\n40.5\n 10\n0.0\n 20\n40.5\n"
      "  0\nENDSEC\n  0\nEOF\n";
  const DxfOutline o = parse_dxf_outline(text, "hand.dxf");
  EXPECT_TRUE(o.closed);
  EXPECT_EQ(o.layer, "PART");
  ASSERT_EQ(o.vertices.size(), 4U);
  EXPECT_DOUBLE_EQ(o.vertices[2].x_mm, 60.0);
  EXPECT_DOUBLE_EQ(o.vertices[2].y_mm, 40.5);
}

}  // namespace
}  // namespace contourd::clients
