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

// The edges of `o` that are not measured surface. A tracer records no points while the contact
// force turns, so a traced corner is a chord between two measured points: a gap (longer than
// ratio x the median edge and than gap_min_m), or an edge ending at a point where the outline
// turns by more than corner_turn_rad (the surface between its ends is not known to within the
// chord's sagitta).
std::vector<char> gap_edges(const Outline& o, const CompareOptions& opt) {
  const auto& q = o.points();
  const std::size_t m = q.size();
  std::vector<double> len(m);
  for (std::size_t i = 0; i < m; ++i) len[i] = (q[(i + 1) % m] - q[i]).norm();
  std::vector<double> sorted = len;
  std::nth_element(sorted.begin(), sorted.begin() + static_cast<std::ptrdiff_t>(m / 2),
                   sorted.end());
  const double limit_m = std::max(opt.gap_ratio * sorted[m / 2], opt.gap_min_m);
  std::vector<char> sharp(m);
  for (std::size_t i = 0; i < m; ++i) sharp[i] = std::abs(o.turn_rad(i)) > opt.corner_turn_rad;
  std::vector<char> gap(m);
  for (std::size_t i = 0; i < m; ++i) {
    gap[i] = len[i] > limit_m || sharp[i] || sharp[(i + 1) % m] ? 1 : 0;
  }
  return gap;
}

// The crossing nearest p of the line p + t n with the other outline, |t| <= reach, and the
// other's edge it lies on.
bool nearest_crossing(const detail::SegmentGrid& g, Vec2 p, Vec2 n, double reach_m, double& t,
                      std::size_t& segment) {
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
      segment = s;
      found = true;
    }
  });
  t = best;
  return found;
}

// A run of consecutive stations of one class: +1 out, -1 in, 0 within the tolerance, kNone not
// measured. A run never spans a gap edge of the reference.
constexpr int kNone = 2;
struct Run {
  std::size_t first, count;
  int cls;
};

}  // namespace

Comparison compare_outlines(const Outline& reference, const Outline& other, double tolerance_m,
                            const CompareOptions& options) {
  if (!(tolerance_m > 0.0) || !std::isfinite(tolerance_m)) {
    throw std::invalid_argument("compare_outlines: the tolerance must be positive, got " +
                                std::to_string(tolerance_m) + " m");
  }
  if (!(options.gap_ratio >= 1.0) || !(options.gap_min_m >= 0.0) ||
      !(options.corner_turn_rad > 0.0) || !std::isfinite(options.corner_turn_rad) ||
      !(options.merge_gap_m >= 0.0) || !std::isfinite(options.gap_ratio) ||
      !std::isfinite(options.gap_min_m) || !std::isfinite(options.merge_gap_m)) {
    throw std::invalid_argument(
        "compare_outlines: options need gap_ratio >= 1, gap_min_m >= 0, merge_gap_m >= 0 and "
        "corner_turn_rad > 0 (all finite), got " +
        std::to_string(options.gap_ratio) + ", " + std::to_string(options.gap_min_m) + " m, " +
        std::to_string(options.merge_gap_m) + " m, " + std::to_string(options.corner_turn_rad) +
        " rad");
  }
  const detail::SegmentGrid grid(other);
  const auto& pts = reference.points();
  const auto& cum = reference.cumulative();
  const std::size_t n = pts.size();
  const double reach_m = std::max(kReachMin_m, 50.0 * tolerance_m);
  const std::vector<char> ref_gap = gap_edges(reference, options);
  const std::vector<char> other_gap = gap_edges(other, options);
  const auto prev = [n](std::size_t i) { return (i + n - 1) % n; };
  const double perimeter = reference.perimeter_m();

  Comparison c;
  c.deviations.reserve(n);
  double sw = 0.0, swd2 = 0.0, d_max = -INFINITY, d_min = INFINITY;
  for (std::size_t i = 0; i < n; ++i) {
    const Vec2 p = pts[i];
    const std::size_t e0 = prev(i), e1 = i;
    // The normal from the measured edges only: beside a gap the chord's direction is not the
    // surface's. At a point between two measured edges, their bisector (at a sharp corner of a
    // polygon, the corner's bisector).
    Vec2 normal{0.0, 0.0};
    if (!ref_gap[e0]) normal = normal + reference.edge_normal_out(e0);
    if (!ref_gap[e1]) normal = normal + reference.edge_normal_out(e1);
    const double len = normal.norm();
    // Each point stands for half of each neighbouring measured edge, so the RMS does not depend
    // on how densely a stretch was sampled.
    const double w = 0.5 * ((ref_gap[e0] ? 0.0 : (p - pts[e0]).norm()) +
                            (ref_gap[e1] ? 0.0 : (pts[(i + 1) % n] - p).norm()));
    bool measured = len > 1e-9;
    double d = 0.0;
    if (measured) {
      std::size_t seg = 0;
      if (nearest_crossing(grid, p, normal * (1.0 / len), reach_m, d, seg)) {
        measured = !other_gap[seg];
      } else {
        const Outline::Closest cl = other.closest(p);
        d = cl.distance_m;
        measured = !other_gap[cl.segment];
      }
    }
    if (!measured) d = 0.0;
    c.deviations.push_back({cum[i], p, d, measured});
    if (!measured) {
      c.unmeasured_length_m += w;
      continue;
    }
    sw += w;
    swd2 += w * d * d;
    d_max = std::max(d_max, d);
    d_min = std::min(d_min, d);
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (ref_gap[i]) c.unmeasured_length_m += (pts[(i + 1) % n] - pts[i]).norm();
  }
  c.rms_m = sw > 0.0 ? std::sqrt(swd2 / sw) : 0.0;
  c.max_out_m = std::max(0.0, d_max);
  c.max_in_m = std::max(0.0, -d_min);

  const auto cls = [&](std::size_t i) {
    const Deviation& dv = c.deviations[i % n];
    if (!dv.measured) return kNone;
    return dv.d_m > tolerance_m ? 1 : (dv.d_m < -tolerance_m ? -1 : 0);
  };
  // A run boundary before station i: the class changes or the edge into i is a gap.
  const auto boundary = [&](std::size_t i) {
    return cls(i) != cls(prev(i)) || ref_gap[prev(i)] != 0;
  };
  std::size_t k0 = n;
  for (std::size_t i = 0; i < n; ++i) {
    if (boundary(i)) {
      k0 = i;
      break;
    }
  }
  if (k0 == n) {
    // All one class: one stretch round the whole outline, or none.
    const int sgn = cls(0);
    if (sgn == 1 || sgn == -1) {
      std::size_t peak = 0;
      for (std::size_t i = 0; i < n; ++i) {
        if (sgn * c.deviations[i].d_m > sgn * c.deviations[peak].d_m) peak = i;
      }
      c.features.push_back({sgn > 0 ? Feature::Kind::kOut : Feature::Kind::kIn, pts[peak],
                            cum[peak], perimeter, sgn * c.deviations[peak].d_m});
    }
    return c;
  }
  std::vector<Run> runs;
  for (std::size_t step = 0; step < n;) {
    const std::size_t first = (k0 + step) % n;
    std::size_t count = 1;
    while (count < n - step && !boundary(first + count)) ++count;
    runs.push_back({first, count, cls(first)});
    step += count;
  }
  // Arc length from station a forward to station b.
  const auto arc = [&](std::size_t a, std::size_t b) {
    const double s = cum[b] - cum[a];
    return s < 0.0 ? s + perimeter : s;
  };
  // Two stretches of one kind with only a short, measured, gap-free stretch within the tolerance
  // between them are one: the 0-run between is absorbed. The runs are cyclic.
  const auto mergeable = [&](std::size_t r) {
    const std::size_t m = runs.size();
    if (m < 3) return false;
    const Run& a = runs[(r + m - 1) % m];
    const Run& z = runs[r];
    const Run& b = runs[(r + 1) % m];
    if (z.cls != 0 || a.cls != b.cls || (a.cls != 1 && a.cls != -1)) return false;
    if (&a == &b) return false;
    const std::size_t a_last = (a.first + a.count - 1) % n;
    // No gap edge from a's last station through z to b's first.
    for (std::size_t k = 0; k <= z.count; ++k) {
      if (ref_gap[(a_last + k) % n]) return false;
    }
    return arc(a_last, b.first) <= options.merge_gap_m;
  };
  for (std::size_t r = 0; r < runs.size() && runs.size() >= 3;) {
    if (!mergeable(r)) {
      ++r;
      continue;
    }
    const std::size_t m = runs.size();
    const std::size_t ia = (r + m - 1) % m, ib = (r + 1) % m;
    runs[ia].count += runs[r].count + runs[ib].count;
    // Erase z and b (higher index first so the other index stays valid).
    const std::size_t hi = std::max(r, ib), lo = std::min(r, ib);
    runs.erase(runs.begin() + static_cast<std::ptrdiff_t>(hi));
    runs.erase(runs.begin() + static_cast<std::ptrdiff_t>(lo));
    r = 0;
  }

  // Where |d| crosses the tolerance between station i and the next, as arc length; next to an
  // unmeasured station or across a gap, the stretch ends at its own station.
  const auto edge_s = [&](std::size_t i, int sgn, bool at_end) {
    const std::size_t j = (i + 1) % n;
    const std::size_t own = at_end ? i : j;
    if (ref_gap[i] || !c.deviations[i].measured || !c.deviations[j].measured) return cum[own];
    const double fi = sgn * c.deviations[i].d_m - tolerance_m;
    const double fj = sgn * c.deviations[j].d_m - tolerance_m;
    const double u = fi == fj ? 0.5 : std::clamp(fi / (fi - fj), 0.0, 1.0);
    return cum[i] + u * (pts[j] - pts[i]).norm();
  };
  for (const Run& run : runs) {
    const int sgn = run.cls;
    if (sgn != 1 && sgn != -1) continue;
    std::size_t peak = run.first;
    for (std::size_t k = 0; k < run.count; ++k) {
      const std::size_t i = (run.first + k) % n;
      if (c.deviations[i].measured && sgn * c.deviations[i].d_m > sgn * c.deviations[peak].d_m) {
        peak = i;
      }
    }
    const std::size_t last = (run.first + run.count - 1) % n;
    const double s0 = edge_s(prev(run.first), sgn, false);
    const double s1 = edge_s(last, sgn, true);
    double length = s1 - s0;
    if (length < 0.0) length += perimeter;
    c.features.push_back({sgn > 0 ? Feature::Kind::kOut : Feature::Kind::kIn, pts[peak], cum[peak],
                          length, sgn * c.deviations[peak].d_m});
  }
  std::sort(c.features.begin(), c.features.end(), [](const Feature& a, const Feature& b) {
    return a.height_m != b.height_m ? a.height_m > b.height_m : a.length_m > b.length_m;
  });
  return c;
}

}  // namespace contourd::fit
