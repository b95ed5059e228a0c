// The tip-centre path of a replay, from the recorded points.
//
// Path. Each recorded point's compensated contact point p is moved away from the part along
// -n_in by (tip_radius + normal_offset): that is where the tip centre must be for the tip (or a
// tool of radius normal_offset around it) to just touch the surface there. The resulting closed
// polygon (less any last points that overshoot the start, where the trace closed) is resampled
// at equal arc-length steps of 0.25 mm and lightly smoothed: a discrete
// Gaussian of sigma = 0.5 mm along the path (repeated [1 2 1]/4 passes on the closed loop), which
// removes the jitter of recorded normals and rounds sharp corners of the offset polygon to radii
// of about a millimetre, and barely changes smooth outlines (a 25 mm circle shrinks by 5 um). It is
// then resampled once more at equal steps, and those nodes are the control points of a uniform
// periodic cubic B-spline (C2: the velocity direction and the curvature change continuously, so
// the sampled acceleration is what the time law planned). Two guards keep the offset honest at
// corners: an arc about the vertex where the recorded normals turn round a convex corner (a chord
// there would cut it), and a final push of every node out of each recorded contact point's disc of
// radius (tip_radius + normal_offset + clearance), which trims the overlap of the two walls'
// offsets in concave corners. The path is closed: it starts and ends
// at (within a few micrometres of) the first recorded point's offset point.

#include "replay_path.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <stdexcept>

namespace contourd::tracker::replay_detail {

void fail(const std::string& what) { throw std::invalid_argument("plan_replay: " + what); }

std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", v);
  return buf;
}

// Convex corners. Where the probe rolled round a convex corner, the recorded contact points
// bunch at the vertex while the normal turns (or the tracker recorded none there at all), so the
// offset points of the two sides are far apart and the straight chord between them would cut the
// corner, closer to the vertex than the offset. Between two consecutive points whose normals turn
// by more than kCornerTurn_rad and whose offset points spread apart, insert an arc of radius
// offset_m about their midpoint (the vertex, as far as the points know it): the offset curve of a
// corner is such an arc.
constexpr double kCornerTurn_rad = 0.15;
constexpr double kArcStep_rad = 0.08;

void append_corner_arc(const ContourPoint& a, const ContourPoint& b, double offset_m,
                       std::size_t src_index, std::vector<Vec2>& poly,
                       std::vector<std::size_t>& src) {
  const Vec2 na = a.n_in.normalized(), nb = b.n_in.normalized();
  const double turn_rad = std::atan2(na.cross(nb), na.dot(nb));
  if (std::fabs(turn_rad) < kCornerTurn_rad) return;
  const Vec2 qa = a.p_m - na * offset_m, qb = b.p_m - nb * offset_m;
  if ((qb - qa).norm() <= (b.p_m - a.p_m).norm()) return;  // concave: offsets converge
  // The vertex: where the two sides' tangent lines meet (the points may stop millimetres short of
  // it), unless that is implausibly far or not between the two points along the way from a to b;
  // else the midpoint of the two contact points. A vertex beyond b (or before a) is no corner
  // between them: a misread normal on a straight edge meets the other side's tangent there, and an
  // arc about it would end past b's offset point, so that the path doubles back to it (a knot in
  // which the normal turns a full circle).
  Vec2 centre = (a.p_m + b.p_m) * 0.5;
  const Vec2 ta = na.perp_ccw(), tb = nb.perp_ccw();
  const double denom = ta.cross(tb);
  if (std::fabs(denom) > 1e-6) {
    const double t = (b.p_m - a.p_m).cross(tb) / denom;
    const Vec2 vertex = a.p_m + ta * t;
    const Vec2 chord = b.p_m - a.p_m;
    const double reach_m = 2.0 * chord.norm() + 1e-3;
    const bool between = (vertex - a.p_m).dot(chord) >= 0.0 && (b.p_m - vertex).dot(chord) >= 0.0;
    if (between && (vertex - a.p_m).norm() < reach_m && (vertex - b.p_m).norm() < reach_m)
      centre = vertex;
  }
  const int steps = static_cast<int>(std::ceil(std::fabs(turn_rad) / kArcStep_rad));
  for (int k = 1; k < steps; ++k) {
    const double f = static_cast<double>(k) / static_cast<double>(steps);
    poly.push_back(centre - na.rotated(turn_rad * f) * offset_m);
    src.push_back(src_index);
  }
}

// Concave corners (and any other place where the smoothed path comes nearer a recorded contact
// point than offset_m): the tip there would press into the part. Push each path node radially
// out of every recorded point's offset disc; a few passes settle nodes near two walls.
// Nodes nearer than offset_m - tolerance_m are moved to that distance.
void keep_clear(std::vector<Vec2>& path, const std::vector<ContourPoint>& points, double offset_m,
                double tolerance_m) {
  const double r_m = offset_m - tolerance_m;
  for (int pass = 0; pass < 4; ++pass) {
    bool moved = false;
    for (Vec2& q : path) {
      for (const ContourPoint& c : points) {
        const Vec2 d = q - c.p_m;
        const double dist = d.norm();
        if (dist >= r_m || dist < 1e-9) continue;
        q = c.p_m + d * (r_m / dist);
        moved = true;
      }
    }
    if (!moved) return;
  }
}

Loop resample(const std::vector<Vec2>& poly, const std::vector<std::size_t>& src, double step_m) {
  const std::size_t k = poly.size();
  std::vector<double> cum(k + 1, 0.0);
  for (std::size_t i = 0; i < k; ++i) cum[i + 1] = cum[i] + (poly[(i + 1) % k] - poly[i]).norm();
  const double length_m = cum[k];
  if (!(length_m > 10 * step_m))
    fail("the recorded points span no usable path (length " + num(length_m) + " m)");
  const auto m = static_cast<std::size_t>(std::ceil(length_m / step_m));
  Loop out;
  out.ds_m = length_m / static_cast<double>(m);
  out.p.reserve(m);
  out.src.reserve(m);
  std::size_t seg = 0;
  for (std::size_t j = 0; j < m; ++j) {
    const double s = out.ds_m * static_cast<double>(j);
    while (seg + 1 < k && cum[seg + 1] <= s) ++seg;
    const double len = cum[seg + 1] - cum[seg];
    const double u = len > 0.0 ? (s - cum[seg]) / len : 0.0;
    out.p.push_back(poly[seg] + (poly[(seg + 1) % k] - poly[seg]) * u);
    out.src.push_back(u < 0.5 ? src[seg] : src[(seg + 1) % k]);
  }
  return out;
}

/// Curvature at node i of a closed loop, 1/m: the turning angle between the two adjacent
/// chords over their mean length (well defined even where the path doubles back).
double curvature(const std::vector<Vec2>& p, std::size_t i) {
  const std::size_t m = p.size();
  const Vec2 a = p[(i + m - 1) % m], b = p[i], c = p[(i + 1) % m];
  const Vec2 u = b - a, w = c - b;
  const double mean_m = 0.5 * (u.norm() + w.norm());
  if (!(mean_m > 0.0)) return 0.0;
  return std::atan2(std::fabs(u.cross(w)), u.dot(w)) / mean_m;
}

/// Point of the uniform periodic cubic B-spline whose control points are the nodes, on segment i
/// (between nodes i and i+1), u in [0, 1]. C2: curvature, and so the centripetal acceleration,
/// is continuous, and at each node its second derivative is the nodes' second difference, so the
/// node curvature the time law uses is the spline's. It passes within kappa ds^2 / 6 of the
/// nodes (under 10 um for any radius above 1 mm).
Vec2 bspline(const std::vector<Vec2>& p, std::size_t i, double u) {
  const std::size_t m = p.size();
  const Vec2 p0 = p[(i + m - 1) % m], p1 = p[i % m], p2 = p[(i + 1) % m], p3 = p[(i + 2) % m];
  const double u2 = u * u, u3 = u2 * u, w = 1.0 - u;
  return (p0 * (w * w * w) + p1 * (3 * u3 - 6 * u2 + 4) + p2 * (-3 * u3 + 3 * u2 + 3 * u + 1) +
          p3 * u3) *
         (1.0 / 6.0);
}

/// Tangent (derivative in u) of the spline on segment i at u; its direction is the path's.
Vec2 bspline_tangent(const std::vector<Vec2>& p, std::size_t i, double u) {
  const std::size_t m = p.size();
  const Vec2 p0 = p[(i + m - 1) % m], p1 = p[i % m], p2 = p[(i + 1) % m], p3 = p[(i + 2) % m];
  const double w = 1.0 - u;
  return (p0 * (-w * w) + p1 * (3 * u * u - 4 * u) + p2 * (-3 * u * u + 2 * u + 1) + p3 * (u * u)) *
         0.5;
}

/// Samples the path every period_s (see the header).
Samples sample(const Loop& loop, const std::vector<double>& v, double period_s, double stretch,
               const Shaper& shaper) {
  const std::size_t m = loop.p.size();
  const double ds = loop.ds_m;
  const double length_m = ds * static_cast<double>(m);
  std::vector<double> t(m + 1, 0.0);
  for (std::size_t i = 0; i < m; ++i) t[i + 1] = t[i] + 2.0 * ds / (v[i] + v[i + 1]);
  if (!std::isfinite(t[m]) || !(t[m] > 0.0)) fail("the time law did not give a finite duration");
  const double raw_duration_s = t[m] * stretch + shaper.duration_s();
  const auto periods = static_cast<std::size_t>(std::ceil(raw_duration_s / period_s - 1e-9));
  const double duration_s = static_cast<double>(periods) * period_s;
  const double time_scale = duration_s / raw_duration_s;  // >= 1: slower, never faster
  // Arc length and speed of the unshaped time law at unscaled time tau.
  const auto along = [&](double tau, double& s_m, double& v_m_s) {
    if (!(tau > 0.0)) {
      s_m = 0.0;
      v_m_s = 0.0;
      return;
    }
    if (tau >= t[m]) {
      s_m = length_m;
      v_m_s = 0.0;
      return;
    }
    const auto seg =
        static_cast<std::size_t>(std::upper_bound(t.begin(), t.end(), tau) - t.begin()) - 1;
    const double dt = tau - t[seg];
    const double acc = (v[seg + 1] * v[seg + 1] - v[seg] * v[seg]) / (2.0 * ds);
    s_m = ds * static_cast<double>(seg) + std::clamp(v[seg] * dt + 0.5 * acc * dt * dt, 0.0, ds);
    v_m_s = v[seg] + acc * dt;
  };
  Samples out;
  out.duration_s = duration_s;
  out.p.reserve(periods + 1);
  out.tangent.reserve(periods + 1);
  out.v_m_s.reserve(periods + 1);
  out.src.reserve(periods + 1);
  for (std::size_t k = 0; k <= periods; ++k) {
    if (k == periods) {  // the end is exactly the start: closed
      out.p.push_back(bspline(loop.p, 0, 0.0));
      out.tangent.push_back(bspline_tangent(loop.p, 0, 0.0).normalized());
      out.v_m_s.push_back(0.0);
      out.src.push_back(loop.src[0]);
      break;
    }
    const double tk = static_cast<double>(k) * period_s / time_scale;  // shaped, unscaled
    double s_m = 0.0, v_m_s = 0.0;
    for (std::size_t i = 0; i < shaper.count; ++i) {
      double si = 0.0, vi = 0.0;
      along((tk - shaper.t_s[i]) / stretch, si, vi);
      s_m += shaper.amplitude[i] * si;
      v_m_s += shaper.amplitude[i] * vi;
    }
    const auto seg = std::min(m - 1, static_cast<std::size_t>(std::max(0.0, s_m / ds)));
    const double u = std::clamp((s_m - ds * static_cast<double>(seg)) / ds, 0.0, 1.0);
    out.p.push_back(bspline(loop.p, seg, u));
    out.tangent.push_back(bspline_tangent(loop.p, seg, u).normalized());
    out.v_m_s.push_back(v_m_s / (stretch * time_scale));
    out.src.push_back(loop.src[seg]);
  }
  return out;
}

/// The tip-centre loop at `offset_m` from the recorded contact points, smoothed (see the top).
Loop offset_loop(const std::vector<ContourPoint>& points, double offset_m, double sigma_m) {
  std::vector<Vec2> poly;
  std::vector<std::size_t> src;
  for (std::size_t i = 0; i < points.size(); ++i) {
    const Vec2 n_i = points[i].n_in.normalized();
    const Vec2 q = points[i].p_m - n_i * offset_m;
    if (!poly.empty() && (q - poly.back()).norm() < 1e-7) continue;
    poly.push_back(q);
    src.push_back(i);
    if (i + 1 < points.size()) append_corner_arc(points[i], points[i + 1], offset_m, i, poly, src);
  }
  while (poly.size() > 1 && (poly.back() - poly.front()).norm() < 1e-7) {
    poly.pop_back();
    src.pop_back();
  }
  // A trace may close a little past its first point (the stop circle is entered after the
  // start). Those last points would make the closed path double back: drop trailing points
  // that lie ahead of the start, along the path's starting direction, within kOverlap_m of it.
  constexpr double kOverlap_m = 5e-3;
  Vec2 start_dir{};
  for (std::size_t j = 1; j < poly.size(); ++j) {
    if ((poly[j] - poly[0]).norm() >= 1e-3) {
      start_dir = (poly[j] - poly[0]).normalized();
      break;
    }
  }
  while (poly.size() > 3 && (poly.back() - poly.front()).norm() < kOverlap_m &&
         (poly.back() - poly.front()).dot(start_dir) > 0.0) {
    poly.pop_back();
    src.pop_back();
  }
  if (poly.size() < 3) fail("fewer than 3 distinct path points");
  // The loop closes from the last point back to the first: round a corner there too.
  append_corner_arc(points[src.back()], points[src.front()], offset_m, src.back(), poly, src);

  // Light smoothing: binomial passes approximate a Gaussian of sigma^2 = passes * ds^2 / 2.
  Loop loop = resample(poly, src, kNodeSpacing_m);
  keep_clear(loop.p, points, offset_m, 0.0);
  const int passes =
      static_cast<int>(std::lround(2.0 * sigma_m * sigma_m / (loop.ds_m * loop.ds_m)));
  const std::size_t m = loop.p.size();
  std::vector<Vec2> tmp(m);
  for (int pass = 0; pass < passes; ++pass) {
    for (std::size_t i = 0; i < m; ++i) {
      tmp[i] = (loop.p[(i + m - 1) % m] + loop.p[i] * 2.0 + loop.p[(i + 1) % m]) * 0.25;
    }
    loop.p.swap(tmp);
  }
  loop = resample(loop.p, loop.src, kNodeSpacing_m);
  // Smoothing pulls convex stretches inwards by about sigma^2 / (2 R); only a larger intrusion
  // (noisy points) is pushed out again, so smooth outlines keep their smooth path.
  keep_clear(loop.p, points, offset_m, 0.05e-3);
  return loop;
}

std::vector<double> loop_curvature(const Loop& loop) {
  std::vector<double> kappa(loop.p.size());
  for (std::size_t i = 0; i < loop.p.size(); ++i) kappa[i] = curvature(loop.p, i);
  return kappa;
}

double signed_area_m2(const std::vector<Vec2>& p) {
  double a = 0.0;
  for (std::size_t i = 0; i < p.size(); ++i) a += p[i].cross(p[(i + 1) % p.size()]);
  return 0.5 * a;
}

}  // namespace contourd::tracker::replay_detail
