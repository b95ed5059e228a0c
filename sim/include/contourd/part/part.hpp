#pragma once
/// @file
/// Parts for the simulated cell and the ground truth that traces are scored against: the
/// outline-file reader (`sim/parts/README.md`), polygon geometry and the contour score.
/// This part of contourd::sim has no ODE in it (target contourd::part), so tests and tools that
/// only need the ground truth link little.

#include <cstddef>
#include <filesystem>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "contourd/tracker/types.hpp"

namespace contourd::sim {

using tracker::Vec2;

/// Half-width of the reachable area of the table: every outline vertex, after the pose, must
/// satisfy |x|, |y| <= this.
inline constexpr double kReachableHalfWidthM = 0.150;

/// One solid of a part: a footprint extruded to a height. A part file with one `outline` has one
/// solid; a `solids` list (an artefact of several features) has one per entry.
struct Solid {
  /// Footprint in the table frame (the part's pose and the solid's `at` applied), metres,
  /// counter-clockwise, not closed.
  std::vector<Vec2> outline_m;
  /// Footprint in the part's frame (the solid's `at` applied), metres, counter-clockwise.
  std::vector<Vec2> local_outline_m;
  /// Extrusion height, metres.
  double height_m = 0.0;
};

/// A part: its footprint extruded to a height, placed on the table.
struct Part {
  std::string name;
  /// Where it came from (file name or the source name given to parse_part()).
  std::string source;
  /// Footprint in the table frame (pose applied), metres, counter-clockwise, not closed
  /// (the first vertex is not repeated).
  std::vector<Vec2> outline_m;
  /// Footprint in the part's own frame, metres, counter-clockwise.
  std::vector<Vec2> local_outline_m;
  /// Extrusion height, metres.
  double height_m = 0.0;
  /// The pose the file gave: the part frame's origin in the table frame and its rotation.
  Vec2 pose_xy_m;
  double pose_theta_rad = 0.0;
  /// Things the reader fixed and the user should know ("outline was clockwise: reversed").
  std::vector<std::string> warnings;
  /// Every solid of the part, at least one. outline_m, local_outline_m and height_m above are
  /// solids[0]'s, so code that knows one outline keeps working.
  std::vector<Solid> solids;
};

/// Reads and validates an outline file.
/// @throws std::runtime_error if the file cannot be read; std::invalid_argument naming the file
/// and the problem if the content is invalid (see parse_part()).
Part load_part(const std::filesystem::path& path);

/// Parses and validates outline JSON. Accepted: `units` "mm" or "m" (applies to every outline);
/// either `outline` with `height_mm` (or `height_m`) for a one-solid part, or `solids`, a list
/// of objects each with `outline`, `height_mm` (or `height_m`) and optional `at` (the solid's
/// place in the part's frame, keys as `pose`); optional `pose` with `x_mm`/`y_mm` (or
/// `x_m`/`y_m`) and `theta_deg` (or `theta_rad`); optional `name` (default: the source name).
/// @throws std::invalid_argument starting with `source_name` and naming the problem (and the
/// solid's index in a list): malformed JSON, missing or non-numeric fields, non-finite numbers,
/// unknown units, both or neither of `outline` and `solids`, fewer than 3 vertices, repeated
/// vertices, collinear-only vertices, self-intersection, non-positive height, solids that
/// overlap or touch, or a placed outline outside |x|,|y| <= kReachableHalfWidthM. A clockwise
/// outline is reversed and a warning recorded.
Part parse_part(std::string_view json, std::string_view source_name);

/// Builds a one-solid part from an outline in its own frame (metres) and a pose, with the same
/// checks as parse_part(). @throws std::invalid_argument as parse_part().
Part make_part(std::string name, std::vector<Vec2> local_outline_m, double height_m, Vec2 pose_xy_m,
               double pose_theta_rad, std::string_view source_name = "<part>");

/// One solid as given to make_part_from_solids(): its outline in its own frame and where that
/// frame sits in the part's frame.
struct SolidShape {
  std::vector<Vec2> outline_m;
  double height_m = 0.0;
  Vec2 at_xy_m;
  double at_theta_rad = 0.0;
};

/// Builds a part of one or more solids placed by `pose`, with the checks of parse_part().
/// @throws std::invalid_argument as parse_part().
Part make_part_from_solids(std::string name, std::vector<SolidShape> solids, Vec2 pose_xy_m,
                           double pose_theta_rad, std::string_view source_name = "<part>");

/// The same part placed at a different pose (outline_m and every solid's recomputed; no
/// reachability check).
Part with_pose(const Part& part, Vec2 pose_xy_m, double pose_theta_rad);

// ---------------------------------------------------------------------------------------------
// Polygon geometry. Polygons are vertex lists, closed implicitly, either orientation unless said.

/// Nearest point of a polygon's boundary to a point.
struct OutlinePoint {
  Vec2 p_m;                 ///< the nearest boundary point
  double distance_m = 0.0;  ///< unsigned distance to it
  std::size_t edge = 0;     ///< edge index i: from vertex i to vertex (i+1) mod n
  double edge_t = 0.0;      ///< position along that edge, 0..1
};

/// Nearest boundary point of `polygon` to `p_m`. An empty polygon gives distance infinity.
[[nodiscard]] OutlinePoint closest_point_on_outline(std::span<const Vec2> polygon,
                                                    Vec2 p_m) noexcept;
/// True if `p_m` lies inside the polygon (even-odd rule; boundary points may go either way).
[[nodiscard]] bool point_in_polygon(std::span<const Vec2> polygon, Vec2 p_m) noexcept;
/// Distance from the boundary, negative inside.
[[nodiscard]] double signed_distance(std::span<const Vec2> polygon, Vec2 p_m) noexcept;
/// Gap between a spherical tip (centre `tip_m`, table frame) and the side of `part`'s outline
/// (negative: overlapping it) while the centre is below the part's top plus the radius, where the
/// side is what it can meet; +infinity above that.
[[nodiscard]] double side_gap_m(const Part& part, tracker::Vec3 tip_m,
                                double tip_radius_m) noexcept;
/// Boundary length.
[[nodiscard]] double perimeter(std::span<const Vec2> polygon) noexcept;
/// Signed area (shoelace): positive for counter-clockwise.
[[nodiscard]] double signed_area(std::span<const Vec2> polygon) noexcept;
/// True if two non-adjacent edges intersect or touch, or two adjacent edges overlap.
[[nodiscard]] bool self_intersects(std::span<const Vec2> polygon) noexcept;
/// Area centroid (vertex mean for a degenerate polygon).
[[nodiscard]] Vec2 centroid(std::span<const Vec2> polygon) noexcept;
/// A point strictly inside a simple polygon (the centroid if it is inside).
[[nodiscard]] Vec2 interior_point(std::span<const Vec2> polygon);

// ---------------------------------------------------------------------------------------------
// Scoring a traced contour against the true outline.

/// How score_contour() judges coverage and closure.
struct ScoreOptions {
  /// An outline sample counts as covered if the recorded path passes within this distance.
  double coverage_tolerance_m = 0.001;
  /// Spacing of the outline samples for coverage.
  double sample_spacing_m = 0.0005;
  /// Consecutive points closer than this are joined into the recorded path for coverage (a
  /// trace steps a few mm; 0 = judge the points alone).
  double join_gap_m = 0.005;
  /// The loop counts as closed if the last point is within this distance of the first ...
  double closure_tolerance_m = 0.005;
  /// ... and the points turn around an interior point of the part by at least this share of
  /// a full turn.
  double min_turn_share = 0.9;
};

/// Distances of recorded points to the true outline.
struct ContourScore {
  std::size_t points = 0;
  double rms_m = 0.0;          ///< root mean square of the unsigned distance
  double max_m = 0.0;          ///< largest unsigned distance
  double mean_signed_m = 0.0;  ///< mean signed distance: negative = inside (the outline shrank)
  double coverage = 0.0;       ///< share of the outline within coverage_tolerance_m, 0..1
  double closure_gap_m = 0.0;  ///< distance from the last point to the first
  double turns = 0.0;          ///< signed turns of the points around an interior point (+ = CCW)
  bool closed = false;         ///< closure_gap_m <= tolerance and |turns| >= min_turn_share
};

/// Scores recorded points (table frame, metres, in recording order) against the part's true
/// outline. No points give a zero score with closed = false.
[[nodiscard]] ContourScore score_contour(const Part& part, std::span<const Vec2> points_m,
                                         const ScoreOptions& options = {});

}  // namespace contourd::sim
