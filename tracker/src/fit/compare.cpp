#include "contourd/fit/compare.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "segment_grid.hpp"

namespace contourd::fit {

namespace {

// How far along the normal a crossing of the other outline is looked for, each way. Beyond it
// (no crossing), the signed closest distance stands in.
constexpr double kReachMin_m = 0.010;

// The outward normal at reference point i: the bisector of its two edges' normals (the points
// of a traced contour are samples of a smooth edge; at a sharp corner, the corner's bisector).
Vec2 vertex_normal(const Outline& o, std::size_t i) {
  const std::size_t n = o.points().size();
  const Vec2 b = o.edge_normal_out((i + n - 1) % n) + o.edge_normal_out(i);
  const double len = b.norm();
  return len > 1e-9 ? b * (1.0 / len) : o.edge_normal_out(i);
}

// The crossing nearest p of the line p + t n with the other outline, |t| <= reach.
bool nearest_crossing(const detail::SegmentGrid& g, Vec2 p, Vec2 n, double reach_m, double& t) {
  const auto& q = g.outline().points();
  const std::size_t m = q.size();
  bool found = false;
  double best = INFINITY;
  g.for_each_near(p - n * reach_m, p + n * reach_m, [&](std::size_t s) {
    const Vec2 a = q[s], e = q[(s + 1) % m] - a;
    // p + t n = a + u e
    const double den = n.cross(e);
    if (std::abs(den) < 1e-15) return;
    const Vec2 ap = a - p;
    const double tt = ap.cross(e) / den;
    const double u = ap.cross(n) / den;
    if (u < 0.0 || u > 1.0 || std::abs(tt) > reach_m) return;
    if (std::abs(tt) < std::abs(best)) {
      best = tt;
      found = true;
    }
  });
  t = best;
  return found;
}

}  // namespace

Comparison compare_outlines(const Outline& reference, const Outline& other, double tolerance_m) {
  if (!(tolerance_m > 0.0) || !std::isfinite(tolerance_m)) {
    throw std::invalid_argument("compare_outlines: the tolerance must be positive, got " +
                                std::to_string(tolerance_m) + " m");
  }
  const detail::SegmentGrid grid(other);
  const auto& pts = reference.points();
  const auto& cum = reference.cumulative();
  const std::size_t n = pts.size();
  const double reach_m = std::max(kReachMin_m, 50.0 * tolerance_m);

  Comparison c;
  c.deviations.reserve(n);
  double sw = 0.0, swd2 = 0.0, d_max = -INFINITY, d_min = INFINITY;
  for (std::size_t i = 0; i < n; ++i) {
    const Vec2 p = pts[i];
    double d = 0.0;
    if (!nearest_crossing(grid, p, vertex_normal(reference, i), reach_m, d)) {
      d = other.closest(p).distance_m;
    }
    c.deviations.push_back({cum[i], p, d});
    // Each point stands for half of each neighbouring edge, so the RMS does not depend on how
    // densely a stretch was sampled.
    const double w = 0.5 * ((p - pts[(i + n - 1) % n]).norm() + (pts[(i + 1) % n] - p).norm());
    sw += w;
    swd2 += w * d * d;
    d_max = std::max(d_max, d);
    d_min = std::min(d_min, d);
  }
  c.rms_m = std::sqrt(swd2 / sw);
  c.max_out_m = std::max(0.0, d_max);
  c.max_in_m = std::max(0.0, -d_min);

  // Stretches of points beyond the tolerance, the same way out (or in).
  const auto side = [&](std::size_t i) {
    const double d = c.deviations[i % n].d_m;
    return d > tolerance_m ? 1 : (d < -tolerance_m ? -1 : 0);
  };
  const double perimeter = reference.perimeter_m();
  // Where |d| crosses the tolerance between point i and the next one, as arc length.
  const auto crossing_s = [&](std::size_t i, int sgn) {
    const std::size_t j = (i + 1) % n;
    const double fi = sgn * c.deviations[i].d_m - tolerance_m;
    const double fj = sgn * c.deviations[j].d_m - tolerance_m;
    const double u = fi == fj ? 0.5 : std::clamp(fi / (fi - fj), 0.0, 1.0);
    const double len = (pts[j] - pts[i]).norm();
    return cum[i] + u * len;
  };
  std::size_t k0 = n;
  for (std::size_t i = 0; i < n; ++i) {
    if (side(i) != side(i + n - 1)) {
      k0 = i;
      break;
    }
  }
  if (k0 == n) {
    // All one side: one stretch round the whole outline, or none.
    if (side(0) != 0) {
      std::size_t peak = 0;
      const int sgn = side(0);
      for (std::size_t i = 0; i < n; ++i) {
        if (sgn * c.deviations[i].d_m > sgn * c.deviations[peak].d_m) peak = i;
      }
      c.features.push_back({sgn > 0 ? Feature::Kind::kOut : Feature::Kind::kIn, pts[peak],
                            cum[peak], perimeter, sgn * c.deviations[peak].d_m});
    }
    return c;
  }
  for (std::size_t step = 0; step < n;) {
    const std::size_t first = (k0 + step) % n;
    const int sgn = side(first);
    std::size_t len = 1;
    while (len < n - step && side(first + len) == sgn) ++len;
    if (sgn != 0) {
      std::size_t peak = first;
      for (std::size_t k = 0; k < len; ++k) {
        const std::size_t i = (first + k) % n;
        if (sgn * c.deviations[i].d_m > sgn * c.deviations[peak].d_m) peak = i;
      }
      const std::size_t last = (first + len - 1) % n;
      const double s0 = crossing_s((first + n - 1) % n, sgn);
      const double s1 = crossing_s(last, sgn);
      double length = s1 - s0;
      if (length < 0.0) length += perimeter;
      c.features.push_back({sgn > 0 ? Feature::Kind::kOut : Feature::Kind::kIn, pts[peak],
                            cum[peak], length, sgn * c.deviations[peak].d_m});
    }
    step += len;
  }
  std::sort(c.features.begin(), c.features.end(), [](const Feature& a, const Feature& b) {
    return a.height_m != b.height_m ? a.height_m > b.height_m : a.length_m > b.length_m;
  });
  return c;
}

}  // namespace contourd::fit
