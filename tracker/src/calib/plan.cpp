#include "contourd/calib/plan.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>

namespace contourd::calib {
namespace {

using tracker::JointVector;
using tracker::Vec3;

double point_segment_distance(Vec2 p, Vec2 a, Vec2 b) noexcept {
  const Vec2 d = b - a;
  const double len2 = d.dot(d);
  const double t = len2 > 0.0 ? std::clamp((p - a).dot(d) / len2, 0.0, 1.0) : 0.0;
  return (p - (a + d * t)).norm();
}

bool segments_cross(Vec2 a, Vec2 b, Vec2 c, Vec2 d) noexcept {
  const double d1 = (b - a).cross(c - a), d2 = (b - a).cross(d - a);
  const double d3 = (d - c).cross(a - c), d4 = (d - c).cross(b - c);
  return ((d1 > 0.0) != (d2 > 0.0)) && ((d3 > 0.0) != (d4 > 0.0));
}

double segment_segment_distance(Vec2 a, Vec2 b, Vec2 c, Vec2 d) noexcept {
  if (segments_cross(a, b, c, d)) return 0.0;
  return std::min({point_segment_distance(a, c, d), point_segment_distance(b, c, d),
                   point_segment_distance(c, a, b), point_segment_distance(d, a, b)});
}

bool inside(std::span<const Vec2> poly, Vec2 p) noexcept {
  bool in = false;
  for (std::size_t i = 0, j = poly.size() - 1; i < poly.size(); j = i++) {
    const Vec2 a = poly[i], b = poly[j];
    if ((a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x) in = !in;
  }
  return in;
}

Vec2 vertex_mean(std::span<const Vec2> poly) noexcept {
  Vec2 c;
  for (const Vec2& v : poly) c += v * (1.0 / static_cast<double>(poly.size()));
  return c;
}

/// Outward unit normal of edge i of a counter-clockwise polygon.
Vec2 edge_normal(std::span<const Vec2> poly, std::size_t i) noexcept {
  const Vec2 d = poly[(i + 1) % poly.size()] - poly[i];
  return d.perp_cw().normalized();
}

/// The farthest crossing of the ray from `c` along `u` with the polygon's boundary (the edge
/// index in `edge`); false if it has none.
bool ray_exit(std::span<const Vec2> poly, Vec2 c, Vec2 u, Vec2& at, std::size_t& edge) noexcept {
  double best = -1.0;
  for (std::size_t i = 0; i < poly.size(); ++i) {
    const Vec2 a = poly[i], b = poly[(i + 1) % poly.size()];
    const Vec2 e = b - a;
    const double den = u.cross(e);
    if (std::abs(den) < 1e-15) continue;
    const double t = (a - c).cross(e) / den;  // along the ray
    const double s = (a - c).cross(u) / den;  // along the edge
    if (t > 0.0 && s >= 0.0 && s <= 1.0 && t > best) {
      best = t;
      edge = i;
    }
  }
  if (best < 0.0) return false;
  at = c + u * best;
  return true;
}

struct Candidate {
  Vec2 contact_m, normal;
};

/// Where to touch a solid: round it, or along its long edges.
std::vector<Candidate> candidates(std::span<const Vec2> poly, const PlanOptions& o) {
  std::vector<Candidate> out;
  bool long_edge = false;
  for (std::size_t i = 0; i < poly.size(); ++i) {
    const Vec2 a = poly[i], b = poly[(i + 1) % poly.size()];
    if ((b - a).norm() < o.edge_min_m) continue;
    long_edge = true;
    const Vec2 n = edge_normal(poly, i);
    for (std::size_t k = 0; k < o.points_per_edge; ++k) {
      // Spread over the middle of the edge, clear of its corners.
      const double t =
          0.1 + 0.8 * (static_cast<double>(k) + 0.5) / static_cast<double>(o.points_per_edge);
      out.push_back({a + (b - a) * t, n});
    }
  }
  if (long_edge) return out;
  const Vec2 c = vertex_mean(poly);
  for (std::size_t k = 0; k < o.directions_per_solid; ++k) {
    const double th = 2.0 * std::numbers::pi * static_cast<double>(k) /
                      static_cast<double>(o.directions_per_solid);
    const Vec2 u{std::cos(th), std::sin(th)};
    Vec2 at;
    std::size_t edge = 0;
    if (ray_exit(poly, c, u, at, edge)) out.push_back({at, edge_normal(poly, edge)});
  }
  return out;
}

bool reachable(const tracker::Kinematics& arm, Vec2 p, double z_m, JointVector& seed) noexcept {
  JointVector q;
  if (!arm.inverse(Vec3{p.x, p.y, z_m}, seed, q)) return false;
  seed = q;
  return true;
}

void check_distance(const char* name, double v, bool zero_ok) {
  if (!std::isfinite(v) || v < 0.0 || (!zero_ok && v == 0.0))
    throw std::invalid_argument(fmt::format("calibration plan: {} must be {} and finite, got {:g}",
                                            name, zero_ok ? "zero or more" : "positive", v));
}

}  // namespace

bool clear_between(std::span<const std::vector<Vec2>> solids_m, Vec2 a_m, Vec2 b_m,
                   double tip_radius_m, double clearance_m) noexcept {
  const double need = tip_radius_m + clearance_m;
  for (const auto& poly : solids_m) {
    if (poly.size() < 3) continue;
    if (inside(poly, a_m) || inside(poly, b_m)) return false;
    for (std::size_t i = 0; i < poly.size(); ++i) {
      if (segment_segment_distance(a_m, b_m, poly[i], poly[(i + 1) % poly.size()]) < need)
        return false;
    }
  }
  return true;
}

TouchPlan plan_touches(const tracker::Kinematics& arm, std::span<const std::vector<Vec2>> solids_m,
                       Vec2 from_m, const PlanOptions& o) {
  if (solids_m.empty()) throw std::invalid_argument("calibration plan: the artefact has no solids");
  for (std::size_t s = 0; s < solids_m.size(); ++s)
    if (solids_m[s].size() < 3)
      throw std::invalid_argument(
          fmt::format("calibration plan: solid {} has {} vertices; it needs at least 3", s + 1,
                      solids_m[s].size()));
  if (o.directions_per_solid == 0)
    throw std::invalid_argument("calibration plan: directions_per_solid must be at least 1");
  if (o.points_per_edge == 0)
    throw std::invalid_argument("calibration plan: points_per_edge must be at least 1");
  check_distance("edge_min_m", o.edge_min_m, false);
  check_distance("standoff_m", o.standoff_m, false);
  check_distance("overtravel_m", o.overtravel_m, false);
  check_distance("free_margin_m", o.free_margin_m, true);
  check_distance("tracing_height_m", o.tracing_height_m, false);
  check_distance("safe_height_m", o.safe_height_m, false);
  check_distance("low_clearance_m", o.low_clearance_m, true);
  check_distance("backoff_m", o.backoff_m, true);

  const double r_tip = arm.spec().tip_radius_m;
  TouchPlan plan;
  plan.per_solid.assign(solids_m.size(), 0);

  // Every solid's touches the arm can make, in turn round the solid.
  std::vector<std::vector<PlannedTouch>> by_solid(solids_m.size());
  for (std::size_t s = 0; s < solids_m.size(); ++s) {
    const auto& poly = solids_m[s];
    auto cands = candidates(poly, o);
    const Vec2 c = vertex_mean(poly);
    std::sort(cands.begin(), cands.end(), [&](const Candidate& a, const Candidate& b) {
      return std::atan2(a.contact_m.y - c.y, a.contact_m.x - c.x) <
             std::atan2(b.contact_m.y - c.y, b.contact_m.x - c.x);
    });
    for (const Candidate& k : cands) {
      PlannedTouch t;
      t.solid = s;
      t.contact_m = k.contact_m;
      t.normal = k.normal;
      t.direction = -k.normal;
      const Vec2 at_contact = k.contact_m + k.normal * r_tip;
      t.start_m = at_contact + k.normal * o.standoff_m;
      t.travel_max_m = o.standoff_m + o.overtravel_m;
      t.free_m = std::max(0.0, o.standoff_m - o.free_margin_m);
      const char* why = nullptr;
      JointVector seed = arm.spec().home_rad;
      if (!clear_between(solids_m, t.start_m, t.start_m, r_tip, 0.0))
        why = "its start is inside or against a solid";
      else if (!reachable(arm, t.start_m, o.safe_height_m, seed))
        why = "the arm cannot reach above its start";
      else if (!reachable(arm, t.start_m, o.tracing_height_m, seed))
        why = "the arm cannot reach its start";
      else if (!reachable(arm, at_contact, o.tracing_height_m, seed))
        why = "the arm cannot reach the contact";
      if (why != nullptr) {
        plan.left_out.push_back(
            fmt::format("solid {}: the touch at ({:.1f}, {:.1f}) mm from direction {:.0f} deg: {}",
                        s + 1, k.contact_m.x * 1e3, k.contact_m.y * 1e3,
                        std::atan2(t.direction.y, t.direction.x) * 180.0 / std::numbers::pi, why));
        continue;
      }
      by_solid[s].push_back(t);
    }
    plan.per_solid[s] = by_solid[s].size();
  }

  // Solids nearest first; round each from the touch nearest to where the arm comes from.
  std::vector<bool> done(solids_m.size(), false);
  Vec2 at = from_m;
  for (std::size_t visited = 0; visited < solids_m.size(); ++visited) {
    std::size_t best = solids_m.size();
    double best_d = std::numeric_limits<double>::infinity();
    for (std::size_t s = 0; s < solids_m.size(); ++s) {
      if (done[s] || by_solid[s].empty()) continue;
      for (const auto& t : by_solid[s]) {
        const double d = (t.start_m - at).norm();
        if (d < best_d) {
          best_d = d;
          best = s;
        }
      }
    }
    if (best == solids_m.size()) break;
    done[best] = true;
    auto& ts = by_solid[best];
    std::size_t first = 0;
    for (std::size_t i = 1; i < ts.size(); ++i)
      if ((ts[i].start_m - at).norm() < (ts[first].start_m - at).norm()) first = i;
    std::rotate(ts.begin(), ts.begin() + static_cast<std::ptrdiff_t>(first), ts.end());
    for (std::size_t i = 0; i < ts.size(); ++i) {
      PlannedTouch t = ts[i];
      if (i > 0) {
        const PlannedTouch& prev = ts[i - 1];
        const Vec2 end = prev.contact_m + prev.normal * (r_tip + o.backoff_m);
        t.low_from_previous = clear_between(solids_m, end, t.start_m, r_tip, o.low_clearance_m);
      }
      at = t.start_m;
      plan.touches.push_back(t);
    }
  }
  return plan;
}

}  // namespace contourd::calib
