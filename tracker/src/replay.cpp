// Replay planner: a stored contour -> a joint-space trajectory sampled at the tracker period.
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
//
// Time law (better than trapezoidal: a curvature-aware minimum-time profile along the path).
// With s the speed scale, v_lim = s * max_speed and a_lim = s^2 * max_accel (so the scale slows
// the whole motion: the same path, 1/s times longer). The speed at each path node is capped by
// v_lim and by the curvature: v^2 kappa <= 0.9 a_lim (the 10 % reserve leaves room for tangential
// acceleration on a curve). A forward pass from rest at the start and a backward pass to rest at
// the end then bound the speed change between nodes, ds apart, by v_next^2 <= v^2 + 2 a_t ds,
// where a_t = sqrt(a_lim^2 - (v^2 kappa)^2) is what is left of the acceleration budget after the
// centripetal part: the tip's total acceleration stays within max_accel (scaled). Between nodes
// the tangential acceleration is constant, which fixes the time of each node; the duration is
// rounded up to a whole number of periods by stretching time uniformly (slower, never faster), and
// the path is sampled every period. Each sample gets its joints by IK at tracing height with the
// probe vertical, seeded from the previous sample. If some joint would then exceed its velocity
// limit, time is stretched by the excess and the path resampled (once: a time scaling of a fixed
// path scales every joint velocity alike).
// Known limit: a path that doubles back on itself (a cusp, e.g. from points recorded out of
// order) is not stopped at; its curvature cap only keeps the speed low there, and the sampled
// acceleration can then exceed the limit by some tens of percent.

#include "contourd/tracker/replay.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

namespace contourd::tracker {
namespace {

constexpr double kNodeSpacing_m = 0.25e-3;
constexpr double kSmoothingSigma_m = 0.5e-3;
constexpr double kCurvatureReserve = 0.9;

[[noreturn]] void fail(const std::string& what) {
  throw std::invalid_argument("plan_replay: " + what);
}

std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", v);
  return buf;
}

void check_positive(double v, const char* name) {
  if (!std::isfinite(v) || !(v > 0.0))
    fail(std::string(name) + " must be finite and > 0, got " + num(v));
}

void validate(const std::vector<ContourPoint>& points, const ReplayOptions& o, double period_s) {
  if (points.size() < 3) {
    fail("need at least 3 recorded points, got " + std::to_string(points.size()));
  }
  if (!std::isfinite(o.speed_scale) || !(o.speed_scale > 0.0) || o.speed_scale > 1.0) {
    fail("speed_scale must be in (0, 1], got " + num(o.speed_scale));
  }
  check_positive(o.max_speed_m_s, "max_speed_m_s");
  check_positive(o.max_accel_m_s2, "max_accel_m_s2");
  check_positive(o.tip_radius_m, "tip_radius_m");
  check_positive(o.f_abort_n, "f_abort_n");
  check_positive(period_s, "period_s");
  if (!std::isfinite(o.normal_offset_m) || o.normal_offset_m < 0.0) {
    fail("normal_offset_m must be finite and >= 0 (it moves the path away from the part), got " +
         num(o.normal_offset_m));
  }
  if (!std::isfinite(o.clearance_m) || o.clearance_m < 0.0) {
    fail("clearance_m must be finite and >= 0, got " + num(o.clearance_m));
  }
  if (!std::isfinite(o.tracing_height_m)) fail("tracing_height_m must be finite");
  if (o.mode == ReplayMode::kContact) {
    const ContactOptions& c = o.contact;
    check_positive(c.process_force_n, "contact.process_force_n");
    check_positive(c.band_half_width_n, "contact.band_half_width_n");
    check_positive(c.f_contact_min_n, "contact.f_contact_min_n");
    check_positive(c.max_speed_m_s, "contact.max_speed_m_s");
    check_positive(c.max_accel_m_s2, "contact.max_accel_m_s2");
    check_positive(c.approach_standoff_m, "contact.approach_standoff_m");
    check_positive(c.approach_speed_m_s, "contact.approach_speed_m_s");
    check_positive(c.search_m, "contact.search_m");
    check_positive(c.point_spacing_m, "contact.point_spacing_m");
    check_positive(c.normal_speed_max_m_s, "contact.normal_speed_max_m_s");
    if (!(c.process_force_n - c.band_half_width_n > c.f_contact_min_n)) {
      fail("the force band's lower edge (process_force_n - band_half_width_n = " +
           num(c.process_force_n - c.band_half_width_n) + " N) must be above f_contact_min_n (" +
           num(c.f_contact_min_n) + " N): raise the process force or narrow the band");
    }
    if (!(c.process_force_n + c.band_half_width_n < o.f_abort_n)) {
      fail("the force band's upper edge (process_force_n + band_half_width_n = " +
           num(c.process_force_n + c.band_half_width_n) + " N) must be below f_abort_n (" +
           num(o.f_abort_n) + " N): lower the process force");
    }
    if (!(c.min_speed_share > 0.0 && c.min_speed_share <= 1.0)) {
      fail("contact.min_speed_share must be in (0, 1], got " + num(c.min_speed_share));
    }
  }
  for (const ContourPoint& p : points) {
    if (!std::isfinite(p.p_m.x) || !std::isfinite(p.p_m.y)) {
      fail("point seq " + std::to_string(p.seq) + " has a non-finite position");
    }
    const double n = p.n_in.norm();
    if (!std::isfinite(n) || n < 1e-6) {
      fail("point seq " + std::to_string(p.seq) + " has no usable normal n_in");
    }
  }
}

/// A closed polygon resampled at equal arc-length steps; src[i] is the index of the recorded
/// point the node came from (nearest polygon vertex).
struct Loop {
  std::vector<Vec2> p;
  std::vector<std::size_t> src;
  double ds_m = 0.0;
};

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
  // it), unless that is implausibly far; else the midpoint of the two contact points.
  Vec2 centre = (a.p_m + b.p_m) * 0.5;
  const Vec2 ta = na.perp_ccw(), tb = nb.perp_ccw();
  const double denom = ta.cross(tb);
  if (std::fabs(denom) > 1e-6) {
    const double t = (b.p_m - a.p_m).cross(tb) / denom;
    const Vec2 vertex = a.p_m + ta * t;
    const double reach_m = 2.0 * (b.p_m - a.p_m).norm() + 1e-3;
    if ((vertex - a.p_m).norm() < reach_m && (vertex - b.p_m).norm() < reach_m) centre = vertex;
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

struct Samples {
  std::vector<Vec2> p;
  std::vector<Vec2> tangent;  ///< unit direction of travel
  std::vector<double> v_m_s;  ///< speed
  std::vector<std::size_t> src;
  double duration_s = 0.0;
};

/// Samples the path every period_s with the node speeds v, time stretched by `stretch` >= 1.
Samples sample(const Loop& loop, const std::vector<double>& v, double period_s, double stretch) {
  const std::size_t m = loop.p.size();
  const double ds = loop.ds_m;
  std::vector<double> t(m + 1, 0.0);
  for (std::size_t i = 0; i < m; ++i) t[i + 1] = t[i] + 2.0 * ds / (v[i] + v[i + 1]);
  if (!std::isfinite(t[m]) || !(t[m] > 0.0)) fail("the time law did not give a finite duration");
  const double raw_duration_s = t[m] * stretch;
  const auto periods = static_cast<std::size_t>(std::ceil(raw_duration_s / period_s - 1e-9));
  const double duration_s = static_cast<double>(periods) * period_s;
  const double time_scale = duration_s / t[m];  // >= stretch: slower, never faster
  Samples out;
  out.duration_s = duration_s;
  out.p.reserve(periods + 1);
  out.tangent.reserve(periods + 1);
  out.v_m_s.reserve(periods + 1);
  out.src.reserve(periods + 1);
  std::size_t seg = 0;
  for (std::size_t k = 0; k <= periods; ++k) {
    if (k == periods) {  // the end is exactly the start: closed
      out.p.push_back(bspline(loop.p, 0, 0.0));
      out.tangent.push_back(bspline_tangent(loop.p, 0, 0.0).normalized());
      out.v_m_s.push_back(0.0);
      out.src.push_back(loop.src[0]);
      break;
    }
    const double tk = static_cast<double>(k) * period_s / time_scale;  // in unscaled time
    while (seg + 1 < m && t[seg + 1] <= tk) ++seg;
    const double tau = tk - t[seg];
    const double acc = (v[seg + 1] * v[seg + 1] - v[seg] * v[seg]) / (2.0 * ds);
    const double s = std::clamp(v[seg] * tau + 0.5 * acc * tau * tau, 0.0, ds);
    out.p.push_back(bspline(loop.p, seg, s / ds));
    out.tangent.push_back(bspline_tangent(loop.p, seg, s / ds).normalized());
    out.v_m_s.push_back((v[seg] + acc * tau) / time_scale);
    out.src.push_back(loop.src[seg]);
  }
  return out;
}

/// The tip-centre loop at `offset_m` from the recorded contact points, smoothed (see the top).
Loop offset_loop(const std::vector<ContourPoint>& points, double offset_m) {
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
  const int passes = static_cast<int>(
      std::lround(2.0 * kSmoothingSigma_m * kSmoothingSigma_m / (loop.ds_m * loop.ds_m)));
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

JointVector seed_of(const std::vector<ContourPoint>& points, const Kinematics& arm) {
  JointVector seed = points.front().q_rad;
  if (seed.n != arm.joint_count() || !arm.within_limits(seed)) seed = arm.spec().home_rad;
  return seed;
}

/// Joints for each sample by IK at tracing height (seeded from the previous sample), time
/// stretched once if a joint would exceed its velocity limit; fills the plan's samples.
void sample_joints(const Loop& loop, const std::vector<double>& v, const Kinematics& arm,
                   const std::vector<ContourPoint>& points, double height_m, double period_s,
                   JointVector& seed, ReplayPlan& plan, Samples& smp) {
  double stretch = 1.0;
  for (int attempt = 0; attempt < 2; ++attempt) {
    smp = sample(loop, v, period_s, stretch);
    plan.duration_s = smp.duration_s;
    plan.p_tip_m = smp.p;
    plan.q_rad.assign(smp.p.size(), JointVector{});
    JointVector q = seed;
    double worst_ratio = 0.0;
    for (std::size_t k = 0; k < smp.p.size(); ++k) {
      JointVector out;
      const Vec3 target{smp.p[k].x, smp.p[k].y, height_m};
      if (!arm.inverse(target, q, out)) {
        const ContourPoint& cp = points[smp.src[k]];
        fail("the path near recorded point seq " + std::to_string(cp.seq) + " (tip centre at " +
             num(target.x * 1e3) + ", " + num(target.y * 1e3) + ", " + num(target.z * 1e3) +
             " mm) is out of the arm's reach or joint limits");
      }
      if (k > 0) {
        for (std::size_t j = 0; j < arm.joint_count(); ++j) {
          const double rate = std::fabs(out[j] - q[j]) / period_s;
          worst_ratio = std::max(worst_ratio, rate / arm.spec().joints[j].velocity_limit_rad_s);
        }
      }
      plan.q_rad[k] = out;
      q = out;
    }
    if (worst_ratio <= 1.0) break;
    stretch *= worst_ratio * 1.02;
  }
}

/// A tip-centre point beside the path must be reachable too (the descent, the approach).
void check_reachable(const Kinematics& arm, Vec2 p_m, double height_m, const JointVector& seed,
                     const char* what) {
  JointVector out;
  if (!arm.inverse(Vec3{p_m.x, p_m.y, height_m}, seed, out)) {
    fail(std::string(what) + " (tip centre at " + num(p_m.x * 1e3) + ", " + num(p_m.y * 1e3) +
         ", " + num(height_m * 1e3) + " mm) is out of the arm's reach or joint limits");
  }
}

ReplayPlan plan_joints(const std::vector<ContourPoint>& points, const Kinematics& arm,
                       const ReplayOptions& o, double period_s) {
  // The recorded joints in their order, first to last, time by arc length of their FK tips.
  std::vector<Vec2> tip;
  std::vector<std::size_t> idx;
  for (std::size_t i = 0; i < points.size(); ++i) {
    const JointVector& q = points[i].q_rad;
    if (q.n != arm.joint_count()) {
      fail("point seq " + std::to_string(points[i].seq) + " has " + std::to_string(q.n) +
           " joints, the arm " + std::to_string(arm.joint_count()) +
           ": joints mode replays only a contour recorded on this arm");
    }
    if (!arm.within_limits(q)) {
      fail("point seq " + std::to_string(points[i].seq) + " has joints outside the arm's limits");
    }
    const Vec2 t = arm.tip_position(q).xy();
    if (!tip.empty() && (t - tip.back()).norm() < 1e-7) continue;
    tip.push_back(t);
    idx.push_back(i);
  }
  if (tip.size() < 3) fail("fewer than 3 distinct recorded joint positions");
  std::vector<double> cum(tip.size(), 0.0);
  for (std::size_t i = 1; i < tip.size(); ++i) cum[i] = cum[i - 1] + (tip[i] - tip[i - 1]).norm();
  const double length_m = cum.back();
  if (!(length_m > 10 * kNodeSpacing_m)) fail("the recorded joints span no usable path");
  const auto m = static_cast<std::size_t>(std::ceil(length_m / kNodeSpacing_m));
  const double ds = length_m / static_cast<double>(m);
  // Nodes 0..m along the polyline (open: node m is the last point); curvature over chords of
  // +-2 mm, so the recorded jitter does not read as tight turns.
  std::vector<Vec2> node(m + 1);
  std::size_t seg = 0;
  for (std::size_t j = 0; j <= m; ++j) {
    const double s = std::min(length_m, ds * static_cast<double>(j));
    while (seg + 2 < tip.size() && cum[seg + 1] <= s) ++seg;
    const double len = cum[seg + 1] - cum[seg];
    const double u = len > 0.0 ? (s - cum[seg]) / len : 0.0;
    node[j] = tip[seg] + (tip[seg + 1] - tip[seg]) * u;
  }
  const auto reach = static_cast<std::size_t>(8);
  std::vector<double> kappa(m, 0.0);
  for (std::size_t j = 0; j < m; ++j) {
    const Vec2 a = node[j >= reach ? j - reach : 0], b = node[j], c = node[std::min(m, j + reach)];
    const Vec2 u = b - a, w = c - b;
    const double mean_m = 0.5 * (u.norm() + w.norm());
    if (mean_m > 0.0 && u.norm() > 0.0 && w.norm() > 0.0)
      kappa[j] = std::atan2(std::fabs(u.cross(w)), u.dot(w)) / mean_m;
  }
  const double s = o.speed_scale;
  const std::vector<double> v =
      plan_speeds(kappa, ds, s * o.max_speed_m_s, s * s * o.max_accel_m_s2);
  std::vector<double> t(m + 1, 0.0);
  for (std::size_t i = 0; i < m; ++i) t[i + 1] = t[i] + 2.0 * ds / (v[i] + v[i + 1]);
  const auto periods = static_cast<std::size_t>(std::ceil(t[m] / period_s - 1e-9));
  const double scale = static_cast<double>(periods) * period_s / t[m];
  ReplayPlan plan;
  plan.mode = ReplayMode::kJoints;
  plan.period_s = period_s;
  plan.f_abort_n = o.f_abort_n;
  plan.tracing_height_m = o.tracing_height_m;
  plan.path_length_m = length_m;
  plan.duration_s = static_cast<double>(periods) * period_s;
  plan.q_rad.reserve(periods + 1);
  plan.p_tip_m.reserve(periods + 1);
  std::size_t node_seg = 0, pseg = 0;
  for (std::size_t k = 0; k <= periods; ++k) {
    const double tk = std::min(t[m], static_cast<double>(k) * period_s / scale);
    while (node_seg + 1 < m && t[node_seg + 1] <= tk) ++node_seg;
    const double tau = tk - t[node_seg];
    const double acc = (v[node_seg + 1] * v[node_seg + 1] - v[node_seg] * v[node_seg]) / (2 * ds);
    const double arc =
        std::min(length_m, ds * static_cast<double>(node_seg) +
                               std::clamp(v[node_seg] * tau + 0.5 * acc * tau * tau, 0.0, ds));
    while (pseg + 2 < tip.size() && cum[pseg + 1] <= arc) ++pseg;
    const double len = cum[pseg + 1] - cum[pseg];
    const double u = len > 0.0 ? std::clamp((arc - cum[pseg]) / len, 0.0, 1.0) : 0.0;
    const JointVector& qa = points[idx[pseg]].q_rad;
    const JointVector& qb = points[idx[pseg + 1]].q_rad;
    JointVector q = qa;
    for (std::size_t j = 0; j < q.n; ++j) q[j] = qa[j] + (qb[j] - qa[j]) * u;
    plan.q_rad.push_back(q);
    plan.p_tip_m.push_back(arm.tip_position(q).xy());
  }
  // The recorded joints press the part (the trace's deflection): join them from beside.
  const Vec2 n0 = points[idx.front()].n_in.normalized();
  plan.descend_m = plan.p_tip_m.front() - n0 * o.contact.approach_standoff_m;
  check_reachable(arm, plan.descend_m, o.tracing_height_m, plan.q_rad.front(),
                  "the descent beside the first recorded point");
  return plan;
}

ReplayPlan plan_contact(const std::vector<ContourPoint>& points, const Kinematics& arm,
                        const ReplayOptions& o, double period_s) {
  // The tip centre just touching the surface: the force loop adds the push along the normal.
  const double offset_m = o.tip_radius_m + o.normal_offset_m;
  const Loop loop = offset_loop(points, offset_m);
  ReplayPlan plan;
  plan.mode = ReplayMode::kContact;
  plan.period_s = period_s;
  plan.f_abort_n = o.f_abort_n;
  plan.tracing_height_m = o.tracing_height_m;
  plan.path_length_m = loop.ds_m * static_cast<double>(loop.p.size());
  plan.contact = o.contact;
  const bool ccw = signed_area_m2(loop.p) > 0.0;
  plan.contact.direction = ccw ? Direction::kCcw : Direction::kCw;
  JointVector seed = seed_of(points, arm);
  if (!(plan.contact.contact_stiffness_n_per_m > 0.0)) {
    // The arm and probe in series along the first normal (the part is far stiffer).
    JointVector q0;
    const Vec2 p0 = loop.p.front();
    if (arm.inverse(Vec3{p0.x, p0.y, o.tracing_height_m}, seed, q0)) seed = q0;
    const Vec2 n0 = points[loop.src.front()].n_in.normalized();
    const double c_m_per_n = n0.dot(arm.compliance_xy(seed) * n0);
    plan.contact.contact_stiffness_n_per_m = c_m_per_n > 0.0 ? 1.0 / c_m_per_n : 1e4;
  }
  const double s = o.speed_scale;
  const std::vector<double> v =
      plan_speeds(loop_curvature(loop), loop.ds_m, s * o.contact.max_speed_m_s,
                  s * s * o.contact.max_accel_m_s2, &plan.contact);
  Samples smp;
  sample_joints(loop, v, arm, points, o.tracing_height_m, period_s, seed, plan, smp);
  plan.n_in.resize(smp.p.size());
  plan.v_m_s = smp.v_m_s;
  for (std::size_t k = 0; k < smp.p.size(); ++k) {
    // Inward: the part is on the left of a counter-clockwise walk.
    plan.n_in[k] = ccw ? smp.tangent[k].perp_ccw() : smp.tangent[k].perp_cw();
  }
  const Vec2 n0 = plan.n_in.front();
  plan.descend_m = plan.p_tip_m.front() - n0 * o.contact.approach_standoff_m;
  check_reachable(arm, plan.descend_m, o.tracing_height_m, plan.q_rad.front(),
                  "the descent beside the start of the path");
  check_reachable(arm, plan.p_tip_m.front() + n0 * o.contact.search_m, o.tracing_height_m,
                  plan.q_rad.front(), "the end of the approach's search");
  return plan;
}

}  // namespace

double force_limited_speed_m_s(double kappa_per_m, const ContactOptions& c) noexcept {
  if (!(kappa_per_m > 0.0) || !(c.lag_s > 0.0) || !(c.contact_stiffness_n_per_m > 0.0)) {
    return std::numeric_limits<double>::infinity();
  }
  // kappa (v lag)^2 / 2 <= dF / k  =>  v <= sqrt(2 dF / (k kappa)) / lag.
  const double df_n = c.force_error_share * c.band_half_width_n;
  return std::sqrt(2.0 * df_n / (c.contact_stiffness_n_per_m * kappa_per_m)) / c.lag_s;
}

std::vector<double> plan_speeds(const std::vector<double>& kappa_in, double ds, double v_lim,
                                double a_lim, const ContactOptions* contact) {
  const std::size_t m = kappa_in.size();
  std::vector<double> kappa(m + 1), v(m + 1);
  for (std::size_t i = 0; i < m; ++i) kappa[i] = kappa_in[i];
  kappa[m] = m > 0 ? kappa[0] : 0.0;
  for (std::size_t i = 0; i <= m; ++i) {
    double cap = v_lim;
    if (kappa[i] > 0.0) cap = std::min(cap, std::sqrt(kCurvatureReserve * a_lim / kappa[i]));
    if (contact != nullptr) cap = std::min(cap, force_limited_speed_m_s(kappa[i], *contact));
    v[i] = cap;
  }
  v[0] = 0.0;
  v[m] = 0.0;
  // Tangential acceleration left at speed v on curvature k.
  const auto a_t = [a_lim](double speed, double k) {
    const double a_n = speed * speed * k;
    return std::sqrt(std::max(0.0, a_lim * a_lim - a_n * a_n));
  };
  // Highest speed one step (ds) on from speed v0 over curvature at most k: the largest v1 with
  // v1^2 <= v0^2 + 2 a_t(v1, k) ds, the budget taken at the higher end speed (conservative).
  // The left side minus the right grows with v1, so bisection finds it; it is above v0 whenever
  // v0 is below the curvature cap.
  const auto step = [&](double v0, double k) {
    double lo = v0, hi = std::sqrt(v0 * v0 + 2.0 * a_lim * ds);
    for (int it = 0; it < 40; ++it) {
      const double mid = 0.5 * (lo + hi);
      if (mid * mid <= v0 * v0 + 2.0 * a_t(mid, k) * ds) {
        lo = mid;
      } else {
        hi = mid;
      }
    }
    return lo;
  };
  for (std::size_t i = 0; i < m; ++i) {
    v[i + 1] = std::min(v[i + 1], step(v[i], std::max(kappa[i], kappa[i + 1])));
  }
  for (std::size_t i = m; i > 0; --i) {
    v[i - 1] = std::min(v[i - 1], step(v[i], std::max(kappa[i], kappa[i - 1])));
  }
  return v;
}

ReplayPlan plan_replay(const std::vector<ContourPoint>& points, const Kinematics& arm,
                       const ReplayOptions& options, double period_s) {
  validate(points, options, period_s);
  if (options.mode == ReplayMode::kJoints) return plan_joints(points, arm, options, period_s);
  if (options.mode == ReplayMode::kContact) return plan_contact(points, arm, options, period_s);

  // Tip-centre loop, away from the part.
  const double offset_m = options.tip_radius_m + options.normal_offset_m + options.clearance_m;
  const Loop loop = offset_loop(points, offset_m);
  const double s = options.speed_scale;
  const std::vector<double> v = plan_speeds(
      loop_curvature(loop), loop.ds_m, s * options.max_speed_m_s, s * s * options.max_accel_m_s2);
  ReplayPlan plan;
  plan.mode = ReplayMode::kPath;
  plan.period_s = period_s;
  plan.f_abort_n = options.f_abort_n;
  plan.tracing_height_m = options.tracing_height_m;
  plan.path_length_m = loop.ds_m * static_cast<double>(loop.p.size());
  JointVector seed = seed_of(points, arm);
  Samples smp;
  sample_joints(loop, v, arm, points, options.tracing_height_m, period_s, seed, plan, smp);
  plan.descend_m = plan.p_tip_m.front();
  return plan;
}

}  // namespace contourd::tracker
