#include "contourd/part/part.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <numbers>
#include <sstream>
#include <stdexcept>

namespace contourd::sim {
namespace {

using Json = nlohmann::json;

[[noreturn]] void fail(std::string_view source, const std::string& what) {
  throw std::invalid_argument(std::string(source) + ": " + what);
}

std::string fmt_mm(Vec2 p_m) {
  std::ostringstream s;
  s << "(" << p_m.x * 1000.0 << ", " << p_m.y * 1000.0 << ") mm";
  return s.str();
}

/// A finite number at `j`, or a failure naming `what`.
double number(const Json& j, std::string_view source, const std::string& what) {
  if (!j.is_number()) fail(source, what + " is not a number");
  const double v = j.get<double>();
  if (!std::isfinite(v)) fail(source, what + " is not a finite number");
  return v;
}

/// Orientation of (a, b, c): >0 counter-clockwise, <0 clockwise, 0 collinear.
double orient(Vec2 a, Vec2 b, Vec2 c) noexcept { return (b - a).cross(c - a); }

bool on_segment(Vec2 a, Vec2 b, Vec2 p) noexcept {
  return std::min(a.x, b.x) <= p.x && p.x <= std::max(a.x, b.x) && std::min(a.y, b.y) <= p.y &&
         p.y <= std::max(a.y, b.y);
}

/// True if closed segments ab and cd share a point.
bool segments_touch(Vec2 a, Vec2 b, Vec2 c, Vec2 d) noexcept {
  const double d1 = orient(c, d, a), d2 = orient(c, d, b);
  const double d3 = orient(a, b, c), d4 = orient(a, b, d);
  if (((d1 > 0 && d2 < 0) || (d1 < 0 && d2 > 0)) && ((d3 > 0 && d4 < 0) || (d3 < 0 && d4 > 0)))
    return true;
  if (d1 == 0 && on_segment(c, d, a)) return true;
  if (d2 == 0 && on_segment(c, d, b)) return true;
  if (d3 == 0 && on_segment(a, b, c)) return true;
  if (d4 == 0 && on_segment(a, b, d)) return true;
  return false;
}

/// Nearest point of segment ab to p, with its parameter.
Vec2 closest_on_segment(Vec2 a, Vec2 b, Vec2 p, double& t) noexcept {
  const Vec2 ab = b - a;
  const double len2 = ab.dot(ab);
  t = len2 > 0.0 ? std::clamp((p - a).dot(ab) / len2, 0.0, 1.0) : 0.0;
  return a + ab * t;
}

double segment_distance(Vec2 a, Vec2 b, Vec2 p) noexcept {
  double t = 0.0;
  return (closest_on_segment(a, b, p, t) - p).norm();
}

std::vector<Vec2> place(const std::vector<Vec2>& local_m, Vec2 pose_xy_m, double theta_rad) {
  std::vector<Vec2> out;
  out.reserve(local_m.size());
  for (const Vec2& v : local_m) out.push_back(v.rotated(theta_rad) + pose_xy_m);
  return out;
}

/// The vertices of an `outline` array, scaled to metres.
std::vector<Vec2> read_outline(const Json& outline, double scale, std::string_view source,
                               const std::string& where) {
  if (!outline.is_array()) fail(source, where + "\"outline\" is not an array of [x, y] pairs");
  std::vector<Vec2> local_m;
  local_m.reserve(outline.size());
  for (std::size_t i = 0; i < outline.size(); ++i) {
    const Json& v = outline[i];
    const std::string what = where + "outline vertex " + std::to_string(i);
    if (!v.is_array() || v.size() != 2) fail(source, what + " is not an [x, y] pair");
    local_m.push_back(
        {number(v[0], source, what + " x") * scale, number(v[1], source, what + " y") * scale});
  }
  return local_m;
}

/// `height_mm` (or `height_m`) of `obj`, metres.
double read_height(const Json& obj, std::string_view source, const std::string& where) {
  if (obj.contains("height_mm"))
    return number(obj["height_mm"], source, where + "\"height_mm\"") * 1e-3;
  if (obj.contains("height_m")) return number(obj["height_m"], source, where + "\"height_m\"");
  fail(source, where + "\"height_mm\" is missing");
}

/// A placement object (`pose`, `at`): `x_mm`/`y_mm` (or `x_m`/`y_m`), `theta_deg` (or
/// `theta_rad`), each 0 when absent.
void read_placement(const Json& obj, std::string_view source, const std::string& what, Vec2& xy_m,
                    double& theta_rad) {
  if (!obj.is_object()) fail(source, "\"" + what + "\" is not an object");
  auto coord = [&](const char* mm_key, const char* m_key) {
    if (obj.contains(mm_key)) return number(obj[mm_key], source, what + " " + mm_key) * 1e-3;
    if (obj.contains(m_key)) return number(obj[m_key], source, what + " " + m_key);
    return 0.0;
  };
  xy_m = {coord("x_mm", "x_m"), coord("y_mm", "y_m")};
  theta_rad = 0.0;
  if (obj.contains("theta_deg"))
    theta_rad = number(obj["theta_deg"], source, what + " theta_deg") * std::numbers::pi / 180.0;
  else if (obj.contains("theta_rad"))
    theta_rad = number(obj["theta_rad"], source, what + " theta_rad");
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Reader

namespace {

/// Checks one outline (its own frame) and makes it counter-clockwise; `where` prefixes every
/// message ("" for a one-outline part, "solid 2: " for a solid of a list).
void check_outline(std::vector<Vec2>& local_outline_m, double height_m,
                   std::string_view source_name, const std::string& where,
                   std::vector<std::string>& warnings) {
  const auto bad = [&](const std::string& what) { fail(source_name, where + what); };
  const std::size_t n = local_outline_m.size();
  if (n < 3) bad("outline has " + std::to_string(n) + " vertices, needs at least 3");
  for (std::size_t i = 0; i < n; ++i) {
    const Vec2 v = local_outline_m[i];
    if (!std::isfinite(v.x) || !std::isfinite(v.y))
      bad("outline vertex " + std::to_string(i) + " is not finite");
  }
  if (!std::isfinite(height_m) || height_m <= 0.0) bad("height must be a positive finite number");
  // Repeated vertices (including a repeated first vertex at the end).
  double extent_m = 0.0;
  for (const Vec2& v : local_outline_m)
    extent_m = std::max({extent_m, std::abs(v.x), std::abs(v.y)});
  const double same_tol_m = 1e-9 * std::max(1.0, extent_m);
  for (std::size_t i = 0; i < n; ++i) {
    for (std::size_t j = i + 1; j < n; ++j) {
      if ((local_outline_m[i] - local_outline_m[j]).norm() <= same_tol_m) {
        bad("outline vertices " + std::to_string(i) + " and " + std::to_string(j) +
            " are the same point " + fmt_mm(local_outline_m[i]) +
            (j == n - 1 && i == 0 ? " (do not repeat the first vertex)" : ""));
      }
    }
  }
  // Collinear only: every vertex on the line through vertex 0 and the vertex farthest from it.
  {
    const Vec2 v0 = local_outline_m[0];
    Vec2 far = v0;
    for (const Vec2& v : local_outline_m)
      if ((v - v0).norm() > (far - v0).norm()) far = v;
    const Vec2 dir = (far - v0).normalized();
    double off_m = 0.0;
    for (const Vec2& v : local_outline_m) off_m = std::max(off_m, std::abs(dir.cross(v - v0)));
    if (off_m <= 1e-9 * std::max(1.0, extent_m))
      bad("outline vertices are all collinear (the polygon has no area)");
  }
  if (self_intersects(local_outline_m)) bad("outline intersects itself");
  const double area_m2 = signed_area(local_outline_m);
  const double per_m = perimeter(local_outline_m);
  if (std::abs(area_m2) <= 1e-9 * per_m * per_m) bad("outline has no area");
  if (area_m2 < 0.0) {
    std::reverse(local_outline_m.begin(), local_outline_m.end());
    warnings.push_back(std::string(source_name) + ": " + where +
                       "outline was clockwise; reversed to counter-clockwise");
  }
}

/// True if two simple polygons share a point (edges crossing or touching, or one inside the
/// other).
bool polygons_meet(std::span<const Vec2> a, std::span<const Vec2> b) noexcept {
  Vec2 a_lo = a[0], a_hi = a[0], b_lo = b[0], b_hi = b[0];
  for (const Vec2& v : a) {
    a_lo = {std::min(a_lo.x, v.x), std::min(a_lo.y, v.y)};
    a_hi = {std::max(a_hi.x, v.x), std::max(a_hi.y, v.y)};
  }
  for (const Vec2& v : b) {
    b_lo = {std::min(b_lo.x, v.x), std::min(b_lo.y, v.y)};
    b_hi = {std::max(b_hi.x, v.x), std::max(b_hi.y, v.y)};
  }
  if (a_hi.x < b_lo.x || b_hi.x < a_lo.x || a_hi.y < b_lo.y || b_hi.y < a_lo.y) return false;
  for (std::size_t i = 0; i < a.size(); ++i)
    for (std::size_t j = 0; j < b.size(); ++j)
      if (segments_touch(a[i], a[(i + 1) % a.size()], b[j], b[(j + 1) % b.size()])) return true;
  return point_in_polygon(b, a[0]) || point_in_polygon(a, b[0]);
}

}  // namespace

Part make_part_from_solids(std::string name, std::vector<SolidShape> solids, Vec2 pose_xy_m,
                           double pose_theta_rad, std::string_view source_name) {
  Part part;
  part.name = std::move(name);
  part.source = std::string(source_name);
  if (solids.empty()) fail(source_name, "no solids (a part needs at least one)");
  if (!std::isfinite(pose_xy_m.x) || !std::isfinite(pose_xy_m.y) || !std::isfinite(pose_theta_rad))
    fail(source_name, "pose is not finite");
  const bool one = solids.size() == 1;
  const auto where = [&](std::size_t k) {
    return one ? std::string() : "solid " + std::to_string(k) + ": ";
  };
  for (std::size_t k = 0; k < solids.size(); ++k) {
    SolidShape& shape = solids[k];
    if (!std::isfinite(shape.at_xy_m.x) || !std::isfinite(shape.at_xy_m.y) ||
        !std::isfinite(shape.at_theta_rad))
      fail(source_name, where(k) + "\"at\" is not finite");
    check_outline(shape.outline_m, shape.height_m, source_name, where(k), part.warnings);
    Solid solid;
    solid.local_outline_m = place(shape.outline_m, shape.at_xy_m, shape.at_theta_rad);
    solid.outline_m = place(solid.local_outline_m, pose_xy_m, pose_theta_rad);
    solid.height_m = shape.height_m;
    for (const Vec2& v : solid.outline_m) {
      if (std::abs(v.x) > kReachableHalfWidthM || std::abs(v.y) > kReachableHalfWidthM) {
        fail(source_name, where(k) + "part does not fit the reachable area |x|,|y| <= " +
                              std::to_string(kReachableHalfWidthM * 1000.0) +
                              " mm: vertex after the pose is at " + fmt_mm(v));
      }
    }
    part.solids.push_back(std::move(solid));
  }
  for (std::size_t i = 0; i < part.solids.size(); ++i) {
    for (std::size_t j = i + 1; j < part.solids.size(); ++j) {
      if (polygons_meet(part.solids[i].local_outline_m, part.solids[j].local_outline_m)) {
        fail(source_name, "solids " + std::to_string(i) + " and " + std::to_string(j) +
                              " overlap or touch (after their \"at\"); move them apart");
      }
    }
  }
  part.local_outline_m = part.solids[0].local_outline_m;
  part.outline_m = part.solids[0].outline_m;
  part.height_m = part.solids[0].height_m;
  part.pose_xy_m = pose_xy_m;
  part.pose_theta_rad = pose_theta_rad;
  return part;
}

Part make_part(std::string name, std::vector<Vec2> local_outline_m, double height_m, Vec2 pose_xy_m,
               double pose_theta_rad, std::string_view source_name) {
  std::vector<SolidShape> one(1);
  one[0].outline_m = std::move(local_outline_m);
  one[0].height_m = height_m;
  return make_part_from_solids(std::move(name), std::move(one), pose_xy_m, pose_theta_rad,
                               source_name);
}

Part with_pose(const Part& part, Vec2 pose_xy_m, double pose_theta_rad) {
  Part out = part;
  out.pose_xy_m = pose_xy_m;
  out.pose_theta_rad = pose_theta_rad;
  out.outline_m = place(out.local_outline_m, pose_xy_m, pose_theta_rad);
  for (Solid& solid : out.solids)
    solid.outline_m = place(solid.local_outline_m, pose_xy_m, pose_theta_rad);
  return out;
}

Part parse_part(std::string_view json, std::string_view source_name) {
  Json doc;
  try {
    doc = Json::parse(json.begin(), json.end());
  } catch (const Json::parse_error& e) {
    fail(source_name, std::string("not valid JSON: ") + e.what());
  } catch (const Json::out_of_range& e) {  // e.g. 1e999
    fail(source_name, std::string("a number is not a finite number: ") + e.what());
  }
  if (!doc.is_object()) fail(source_name, "top level is not a JSON object");

  std::string name(source_name);
  if (doc.contains("name")) {
    if (!doc["name"].is_string()) fail(source_name, "\"name\" is not a string");
    name = doc["name"].get<std::string>();
  }
  if (!doc.contains("units")) fail(source_name, "\"units\" is missing (\"mm\" or \"m\")");
  if (!doc["units"].is_string()) fail(source_name, "\"units\" is not a string");
  const std::string units = doc["units"].get<std::string>();
  double scale = 0.0;
  if (units == "mm")
    scale = 1e-3;
  else if (units == "m")
    scale = 1.0;
  else
    fail(source_name, "unknown units \"" + units + "\" (accepted: \"mm\", \"m\")");

  const bool has_outline = doc.contains("outline"), has_solids = doc.contains("solids");
  if (has_outline && has_solids)
    fail(source_name,
         "both \"outline\" and \"solids\" are given (one solid: \"outline\" and "
         "\"height_mm\"; several: \"solids\", each with its own \"outline\" and \"height_mm\")");
  if (!has_outline && !has_solids)
    fail(source_name,
         "\"outline\" is missing (one solid: \"outline\" and \"height_mm\"; several: "
         "\"solids\")");
  if (has_solids && (doc.contains("height_mm") || doc.contains("height_m")))
    fail(source_name, "\"height_mm\" is given next to \"solids\"; give each solid its own");

  std::vector<SolidShape> shapes;
  if (has_outline) {
    SolidShape& shape = shapes.emplace_back();
    shape.outline_m = read_outline(doc["outline"], scale, source_name, "");
    shape.height_m = read_height(doc, source_name, "");
  } else {
    const Json& list = doc["solids"];
    if (!list.is_array() || list.empty())
      fail(source_name, "\"solids\" is not a non-empty array of solid objects");
    for (std::size_t k = 0; k < list.size(); ++k) {
      const Json& entry = list[k];
      const std::string where = "solid " + std::to_string(k) + ": ";
      if (!entry.is_object()) fail(source_name, where + "is not an object");
      SolidShape& shape = shapes.emplace_back();
      if (!entry.contains("outline")) fail(source_name, where + "\"outline\" is missing");
      shape.outline_m = read_outline(entry["outline"], scale, source_name, where);
      shape.height_m = read_height(entry, source_name, where);
      if (entry.contains("at"))
        read_placement(entry["at"], source_name, where + "at", shape.at_xy_m, shape.at_theta_rad);
    }
  }

  Vec2 pose_m;
  double theta_rad = 0.0;
  if (doc.contains("pose")) read_placement(doc["pose"], source_name, "pose", pose_m, theta_rad);
  return make_part_from_solids(std::move(name), std::move(shapes), pose_m, theta_rad, source_name);
}

Part load_part(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(path.string() + ": cannot open part file");
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) throw std::runtime_error(path.string() + ": cannot read part file");
  return parse_part(text.str(), path.string());
}

// ---------------------------------------------------------------------------------------------
// Geometry

OutlinePoint closest_point_on_outline(std::span<const Vec2> polygon, Vec2 p_m) noexcept {
  OutlinePoint best;
  best.distance_m = std::numeric_limits<double>::infinity();
  const std::size_t n = polygon.size();
  for (std::size_t i = 0; i < n; ++i) {
    double t = 0.0;
    const Vec2 q = closest_on_segment(polygon[i], polygon[(i + 1) % n], p_m, t);
    const double d = (q - p_m).norm();
    if (d < best.distance_m) best = {q, d, i, t};
  }
  return best;
}

bool point_in_polygon(std::span<const Vec2> polygon, Vec2 p_m) noexcept {
  bool inside = false;
  const std::size_t n = polygon.size();
  for (std::size_t i = 0, j = n - 1; i < n; j = i++) {
    const Vec2 a = polygon[i], b = polygon[j];
    if ((a.y > p_m.y) != (b.y > p_m.y)) {
      const double x_cross = a.x + (p_m.y - a.y) * (b.x - a.x) / (b.y - a.y);
      if (p_m.x < x_cross) inside = !inside;
    }
  }
  return inside;
}

double signed_distance(std::span<const Vec2> polygon, Vec2 p_m) noexcept {
  const double d = closest_point_on_outline(polygon, p_m).distance_m;
  return point_in_polygon(polygon, p_m) ? -d : d;
}

double side_gap_m(const Part& part, tracker::Vec3 tip_m, double tip_radius_m) noexcept {
  if (!(tip_m.z < part.height_m + tip_radius_m)) return std::numeric_limits<double>::infinity();
  return signed_distance(part.outline_m, tip_m.xy()) - tip_radius_m;
}

double perimeter(std::span<const Vec2> polygon) noexcept {
  double sum = 0.0;
  const std::size_t n = polygon.size();
  for (std::size_t i = 0; i < n; ++i) sum += (polygon[(i + 1) % n] - polygon[i]).norm();
  return sum;
}

double signed_area(std::span<const Vec2> polygon) noexcept {
  double twice = 0.0;
  const std::size_t n = polygon.size();
  for (std::size_t i = 0; i < n; ++i) twice += polygon[i].cross(polygon[(i + 1) % n]);
  return 0.5 * twice;
}

bool self_intersects(std::span<const Vec2> polygon) noexcept {
  const std::size_t n = polygon.size();
  if (n < 3) return false;
  for (std::size_t i = 0; i < n; ++i) {
    const Vec2 a = polygon[i], b = polygon[(i + 1) % n];
    // Adjacent edge (i+1): shares vertex b; they overlap if it folds back along ab.
    const Vec2 c = polygon[(i + 2) % n];
    if (orient(a, b, c) == 0.0 && (a - b).dot(c - b) > 0.0) return true;
    for (std::size_t j = i + 2; j < n; ++j) {
      if (i == 0 && j == n - 1) continue;  // adjacent through the closing edge
      if (segments_touch(a, b, polygon[j], polygon[(j + 1) % n])) return true;
    }
  }
  return false;
}

Vec2 centroid(std::span<const Vec2> polygon) noexcept {
  const std::size_t n = polygon.size();
  if (n == 0) return {};
  const double a = signed_area(polygon);
  Vec2 mean;
  for (const Vec2& v : polygon) mean += v;
  mean = mean * (1.0 / static_cast<double>(n));
  if (std::abs(a) < 1e-18) return mean;
  // Shift to the mean for accuracy.
  Vec2 c;
  for (std::size_t i = 0; i < n; ++i) {
    const Vec2 p = polygon[i] - mean, q = polygon[(i + 1) % n] - mean;
    const double w = p.cross(q);
    c += (p + q) * w;
  }
  return mean + c * (1.0 / (6.0 * a));
}

Vec2 interior_point(std::span<const Vec2> polygon) {
  const Vec2 c = centroid(polygon);
  if (polygon.size() < 3 || point_in_polygon(polygon, c)) return c;
  // Scan horizontal lines through the polygon; take the midpoint of the widest inside span.
  double y_min = polygon[0].y, y_max = polygon[0].y;
  for (const Vec2& v : polygon) {
    y_min = std::min(y_min, v.y);
    y_max = std::max(y_max, v.y);
  }
  Vec2 best = c;
  double best_width = -1.0;
  constexpr int kLines = 64;
  const std::size_t n = polygon.size();
  for (int k = 1; k < kLines; ++k) {
    const double y = y_min + (y_max - y_min) * (k + 0.5) / kLines;
    // Crossings, insertion-sorted in a fixed buffer is enough for a scan line; keep it simple.
    std::vector<double> xs;
    for (std::size_t i = 0, j = n - 1; i < n; j = i++) {
      const Vec2 a = polygon[i], b = polygon[j];
      if ((a.y > y) != (b.y > y)) xs.push_back(a.x + (y - a.y) * (b.x - a.x) / (b.y - a.y));
    }
    std::sort(xs.begin(), xs.end());
    for (std::size_t i = 0; i + 1 < xs.size(); i += 2) {
      if (xs[i + 1] - xs[i] > best_width) {
        best_width = xs[i + 1] - xs[i];
        best = {(xs[i] + xs[i + 1]) / 2.0, y};
      }
    }
  }
  return best;
}

// ---------------------------------------------------------------------------------------------
// Score

ContourScore score_contour(const Part& part, std::span<const Vec2> points_m,
                           const ScoreOptions& options) {
  ContourScore s;
  s.points = points_m.size();
  if (points_m.empty() || part.outline_m.size() < 3) return s;
  const std::span<const Vec2> outline(part.outline_m);
  double sum2 = 0.0, sum_signed = 0.0;
  for (const Vec2& p : points_m) {
    const double d = signed_distance(outline, p);
    sum2 += d * d;
    sum_signed += d;
    s.max_m = std::max(s.max_m, std::abs(d));
  }
  const auto count = static_cast<double>(points_m.size());
  s.rms_m = std::sqrt(sum2 / count);
  s.mean_signed_m = sum_signed / count;

  // Coverage: sample the outline, find the nearest recorded path element for each sample.
  std::size_t samples = 0, covered = 0;
  const std::size_t n = outline.size();
  const double spacing_m = options.sample_spacing_m > 0.0 ? options.sample_spacing_m : 0.0005;
  for (std::size_t i = 0; i < n; ++i) {
    const Vec2 a = outline[i], b = outline[(i + 1) % n];
    const auto steps =
        static_cast<std::size_t>(std::max(1.0, std::ceil((b - a).norm() / spacing_m)));
    for (std::size_t k = 0; k < steps; ++k) {
      const Vec2 q = a + (b - a) * (static_cast<double>(k) / static_cast<double>(steps));
      ++samples;
      bool hit = false;
      for (std::size_t j = 0; j < points_m.size() && !hit; ++j) {
        if ((points_m[j] - q).norm() <= options.coverage_tolerance_m)
          hit = true;
        else if (j + 1 < points_m.size() &&
                 (points_m[j + 1] - points_m[j]).norm() <= options.join_gap_m &&
                 segment_distance(points_m[j], points_m[j + 1], q) <= options.coverage_tolerance_m)
          hit = true;
      }
      if (hit) ++covered;
    }
  }
  s.coverage = samples > 0 ? static_cast<double>(covered) / static_cast<double>(samples) : 0.0;

  // Closure: back near the start, having gone round an interior point.
  s.closure_gap_m = (points_m.back() - points_m.front()).norm();
  const Vec2 c = interior_point(outline);
  double angle_rad = 0.0;
  for (std::size_t j = 1; j < points_m.size(); ++j) {
    const Vec2 u = points_m[j - 1] - c, v = points_m[j] - c;
    angle_rad += std::atan2(u.cross(v), u.dot(v));
  }
  s.turns = angle_rad / (2.0 * std::numbers::pi);
  s.closed = points_m.size() >= 3 && s.closure_gap_m <= options.closure_tolerance_m &&
             std::abs(s.turns) >= options.min_turn_share;
  return s;
}

}  // namespace contourd::sim
