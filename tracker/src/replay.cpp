// Replay planner: a stored contour -> a joint-space trajectory sampled at the tracker period.
// The tip-centre path is replay_path.cpp's, the speeds along it speed_plan.cpp's (both say how);
// here: the checks of the input, the joints of each sample by IK, and the three modes' plans.

#include "contourd/tracker/replay.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "replay_dynamics.hpp"
#include "replay_path.hpp"

namespace contourd::tracker {
namespace {

using replay_detail::fail;
using replay_detail::kNodeSpacing_m;
using replay_detail::LinkMode;
using replay_detail::Loop;
using replay_detail::loop_curvature;
using replay_detail::num;
using replay_detail::offset_loop;
using replay_detail::PathLimits;
using replay_detail::sample;
using replay_detail::Samples;
using replay_detail::Shaper;
using replay_detail::signed_area_m2;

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
  check_positive(o.max_normal_accel_m_s2, "max_normal_accel_m_s2");
  check_positive(o.max_tangential_accel_m_s2, "max_tangential_accel_m_s2");
  check_positive(o.max_joint_accel_rad_s2, "max_joint_accel_rad_s2");
  check_positive(o.free_speed_m_s, "free_speed_m_s");
  check_positive(o.free_accel_m_s2, "free_accel_m_s2");
  if (o.shaping.kind != ShaperKind::kNone && o.shaping.frequency_hz == 0.0 &&
      !(o.shaping.modes >= 1 && o.shaping.modes <= 2)) {
    fail("shaping.modes must be 1 or 2 (the lowest link modes shaped), got " +
         std::to_string(o.shaping.modes));
  }
  if (!std::isfinite(o.shaping.frequency_hz) || o.shaping.frequency_hz < 0.0) {
    fail("shaping.frequency_hz must be finite and >= 0 (0: the arm model's modes), got " +
         num(o.shaping.frequency_hz));
  }
  if (!(o.shaping.damping_ratio >= 0.0 && o.shaping.damping_ratio < 0.9)) {
    fail("shaping.damping_ratio must be in [0, 0.9), got " + num(o.shaping.damping_ratio));
  }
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
    check_positive(c.max_tangential_accel_m_s2, "contact.max_tangential_accel_m_s2");
    check_positive(c.approach_standoff_m, "contact.approach_standoff_m");
    check_positive(c.approach_speed_m_s, "contact.approach_speed_m_s");
    check_positive(c.approach_fast_speed_m_s, "contact.approach_fast_speed_m_s");
    check_positive(c.record_above_n, "contact.record_above_n");
    check_positive(c.load_rate_n_per_s, "contact.load_rate_n_per_s");
    check_positive(c.limit_gain_m_per_s_n, "contact.limit_gain_m_per_s_n");
    check_positive(c.feature_speed_m_s, "contact.feature_speed_m_s");
    check_positive(c.feature_back_m, "contact.feature_back_m");
    check_positive(c.feature_above_band_n, "contact.feature_above_band_n");
    if (!(c.feature_brake_factor >= 1.0))
      fail("contact.feature_brake_factor must be at least 1, got " + num(c.feature_brake_factor));
    check_positive(c.feature_clear_m, "contact.feature_clear_m");
    if (!(c.approach_slow_m >= 0.0 && c.approach_slow_m <= c.approach_standoff_m))
      fail("contact.approach_slow_m must be in [0, approach_standoff_m], got " +
           num(c.approach_slow_m));
    if (c.contact_samples < 1 || c.contact_samples > 10)
      fail("contact.contact_samples must be 1..10, got " + std::to_string(c.contact_samples));
    if (!(c.brake_factor >= 1.0))
      fail("contact.brake_factor must be at least 1, got " + num(c.brake_factor));
    if (!(c.full_speed_share_of_band >= 0.0 && c.full_speed_share_of_band < 1.0))
      fail("contact.full_speed_share_of_band must be in [0, 1), got " +
           num(c.full_speed_share_of_band));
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

JointVector seed_of(const std::vector<ContourPoint>& points, const Kinematics& arm) {
  JointVector seed = points.front().q_rad;
  if (seed.n != arm.joint_count() || !arm.within_limits(seed)) seed = arm.spec().home_rad;
  return seed;
}

/// Joints for each sample by IK at tracing height (seeded from the previous sample), time
/// stretched once if a joint would exceed its velocity limit; fills the plan's samples.
void sample_joints(const Loop& loop, const std::vector<double>& v, const Kinematics& arm,
                   const std::vector<ContourPoint>& points, double height_m, double period_s,
                   JointVector& seed, ReplayPlan& plan, Samples& smp, const Shaper& shaper = {}) {
  double stretch = 1.0;
  for (int attempt = 0; attempt < 2; ++attempt) {
    smp = sample(loop, v, period_s, stretch, shaper);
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
  const std::vector<double> v = plan_speeds(
      loop_curvature(loop), loop.ds_m, s * o.contact.max_speed_m_s,
      s * s * o.contact.max_accel_m_s2, &plan.contact, s * s * o.contact.max_tangential_accel_m_s2);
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

/// The window of the centred mean on the feed-forward (plan_path says why).
constexpr double kFeedForwardWindow_s = 0.025;

/// The shaper of a path replay: the arm model's lowest modes at `q_rad`, or the one given.
Shaper path_shaper(const Kinematics& arm, const JointVector& q_rad, const ShapingOptions& o) {
  if (o.kind == ShaperKind::kNone) return {};
  if (o.frequency_hz > 0.0)
    return replay_detail::make_shaper(o.kind, {o.frequency_hz, o.damping_ratio});
  const std::vector<LinkMode> modes = replay_detail::link_modes(arm.spec(), q_rad);
  Shaper s;
  for (std::size_t i = 0; i < modes.size() && i < static_cast<std::size_t>(o.modes); ++i)
    s = replay_detail::convolve(s, replay_detail::make_shaper(o.kind, modes[i]));
  return s;
}

ReplayPlan plan_path(const std::vector<ContourPoint>& points, const Kinematics& arm,
                     const ReplayOptions& o, double period_s) {
  // Tip-centre loop, away from the part.
  const double offset_m = o.tip_radius_m + o.normal_offset_m + o.clearance_m;
  const Loop loop = offset_loop(points, offset_m);
  const std::size_t m = loop.p.size();
  // The joints at each node.
  JointVector seed = seed_of(points, arm);
  std::vector<JointVector> q_node(m);
  for (std::size_t i = 0; i < m; ++i) {
    const Vec3 target{loop.p[i].x, loop.p[i].y, o.tracing_height_m};
    if (!arm.inverse(target, i == 0 ? seed : q_node[i - 1], q_node[i])) {
      const ContourPoint& cp = points[loop.src[i]];
      fail("the path near recorded point seq " + std::to_string(cp.seq) + " (tip centre at " +
           num(target.x * 1e3) + ", " + num(target.y * 1e3) + ", " + num(target.z * 1e3) +
           " mm) is out of the arm's reach or joint limits");
    }
  }
  const std::size_t joints = arm.joint_count();
  // The joints' derivatives along the path, node to node (the loop is closed).
  const double ds = loop.ds_m;
  std::vector<JointVector> dq(m, q_node[0]), d2q(m, q_node[0]);
  for (std::size_t i = 0; i < m; ++i) {
    const JointVector& a = q_node[(i + m - 1) % m];
    const JointVector& b = q_node[i];
    const JointVector& c = q_node[(i + 1) % m];
    for (std::size_t j = 0; j < joints; ++j) {
      dq[i][j] = (c[j] - a[j]) / (2.0 * ds);
      d2q[i][j] = (c[j] - 2.0 * b[j] + a[j]) / (ds * ds);
    }
  }
  const double s = o.speed_scale;
  PathLimits lim;
  lim.v_max_m_s = s * o.max_speed_m_s;
  lim.a_tangential_m_s2 = s * s * o.max_tangential_accel_m_s2;
  lim.a_normal_m_s2 = s * s * std::min(o.max_normal_accel_m_s2, o.max_tangential_accel_m_s2);
  lim.joint_accel_rad_s2 = s * s * o.max_joint_accel_rad_s2;
  for (std::size_t j = 0; j < joints; ++j)
    lim.joint_speed_rad_s.push_back(s * arm.spec().joints[j].velocity_limit_rad_s);
  const Shaper shaper = path_shaper(arm, q_node[0], o.shaping);
  const std::vector<double> v =
      replay_detail::plan_path_speeds(loop_curvature(loop), ds, dq, d2q, lim);
  ReplayPlan plan;
  plan.mode = ReplayMode::kPath;
  plan.period_s = period_s;
  plan.f_abort_n = o.f_abort_n;
  plan.tracing_height_m = o.tracing_height_m;
  plan.path_length_m = ds * static_cast<double>(m);
  Samples smp;
  sample_joints(loop, v, arm, points, o.tracing_height_m, period_s, seed, plan, smp, shaper);
  if (o.shaping.deflection_feed_forward) {
    // The motors ahead by the springs' bend at each sample's acceleration; the links then
    // follow the planned joints (p_tip_m stays the planned path). The planned acceleration
    // steps where a limit takes over, and so would the bend: a jump the servos reach only
    // through their own acceleration limit. A centred mean over kFeedForwardWindow_s turns each
    // step into a ramp, with no delay (measured on the simulated cell: the tip's largest
    // distance from the path at speed 0.13 mm with it, 0.34 mm without feed-forward; a
    // 50 ms mean lags, 0.35 mm).
    // Read here before the second loop moves the set-points, which reads only the bends.
    const std::vector<JointVector>& q = plan.q_rad;
    const std::size_t count = q.size();
    const double inv_dt2 = 1.0 / (period_s * period_s);
    std::vector<JointVector> bend(count, JointVector{});
    for (JointVector& b : bend) {
      b.n = joints;
      for (std::size_t j = 0; j < joints; ++j) b[j] = 0.0;
    }
    for (std::size_t k = 1; k + 1 < count; ++k) {
      JointVector qdd = q[k];
      for (std::size_t j = 0; j < joints; ++j)
        qdd[j] = (q[k + 1][j] - 2.0 * q[k][j] + q[k - 1][j]) * inv_dt2;
      bend[k] = replay_detail::elastic_deflection(arm.spec(), q[k], qdd);
    }
    const auto half = static_cast<std::size_t>(std::lround(0.5 * kFeedForwardWindow_s / period_s));
    for (std::size_t k = 1; k + 1 < count; ++k) {
      const std::size_t a = k > half ? k - half : 0, b = std::min(count - 1, k + half);
      for (std::size_t j = 0; j < joints; ++j) {
        double sum = 0.0;
        for (std::size_t i = a; i <= b; ++i) sum += bend[i][j];
        plan.q_rad[k][j] += sum / static_cast<double>(b - a + 1);
      }
    }
  }
  plan.descend_m = plan.p_tip_m.front();
  return plan;
}

}  // namespace

ReplayOptions replay_options_for(const TrackerParams& trace, double tip_radius_m, ReplayMode mode) {
  ReplayOptions o;
  o.mode = mode;
  o.tracing_height_m = trace.tracing_height_m;
  o.tip_radius_m = tip_radius_m;
  o.f_abort_n = trace.f_jam_n;
  o.contact.process_force_n = trace.f_touch_n;
  o.contact.band_half_width_n = trace.f_band_max_n - trace.f_touch_n;
  o.contact.f_contact_min_n = trace.f_contact_min_n;
  o.contact.point_spacing_m = trace.step_m;
  return o;
}

ReplayPlan plan_replay(const std::vector<ContourPoint>& points, const Kinematics& arm,
                       const ReplayOptions& options, double period_s) {
  validate(points, options, period_s);
  ReplayPlan plan =
      options.mode == ReplayMode::kJoints    ? plan_joints(points, arm, options, period_s)
      : options.mode == ReplayMode::kContact ? plan_contact(points, arm, options, period_s)
                                             : plan_path(points, arm, options, period_s);
  plan.free_speed_m_s = options.free_speed_m_s;
  plan.free_accel_m_s2 = options.free_accel_m_s2;
  return plan;
}

}  // namespace contourd::tracker
