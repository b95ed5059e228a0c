// Speeds along a replay path: a curvature-aware minimum-time profile (better than trapezoidal).
//
// With s the speed scale, v_lim = s * max_speed and a_lim = s^2 * max_accel (so the scale slows
// the whole motion: the same path, 1/s times longer). The speed at each path node is capped by
// v_lim and by the curvature: v^2 kappa <= 0.9 a_lim (the 10 % reserve leaves room for tangential
// acceleration on a curve). A forward pass from rest at the start and a backward pass to rest at
// the end then bound the speed change between nodes, ds apart, by v_next^2 <= v^2 + 2 a_t ds,
// where a_t = sqrt(a_lim^2 - (v^2 kappa)^2) is what is left of the acceleration budget after the
// centripetal part: the tip's total acceleration stays within max_accel (scaled). A separate
// tangential limit (contact mode) makes that an ellipse, a_t = at_lim sqrt(1 - (v^2 kappa /
// a_lim)^2): the total stays within the larger of the two. Between nodes
// the tangential acceleration is constant, which fixes the time of each node; the duration is
// rounded up to a whole number of periods by stretching time uniformly (slower, never faster), and
// the path is sampled every period. Each sample gets its joints by IK at tracing height with the
// probe vertical, seeded from the previous sample. If some joint would then exceed its velocity
// limit, time is stretched by the excess and the path resampled (once: a time scaling of a fixed
// path scales every joint velocity alike).
//
// Path mode (plan_path_speeds) splits the tip's acceleration into a centripetal limit (what
// swings the links into the part at a corner) and a limit on the whole, and adds the joints: with
// q' and q'' the joints' derivatives along the path (arc length), a joint moves at q' v and
// accelerates at q' a + q'' v^2 (a the tangential acceleration). Each node's speed is capped where
// some limit is reached at a = 0 (speed, joint speed, centripetal and q'' v^2 terms, the latter two
// with the 10 % reserve); each step of the passes takes the largest (forward) or most negative
// (backward) tangential acceleration that every limit allows at the step's start and at its end
// speed. This is the numerical integration of the time-optimal law: every node is as fast as some
// limit lets it be, so no time law under the same limits is faster, to within what the nodes'
// spacing resolves. Known limit: a path that doubles back on itself (a cusp, e.g. from points
// recorded out of order) is not stopped at; its curvature cap only keeps the speed low there, and
// the sampled acceleration can then exceed the limit by some tens of percent.

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "contourd/tracker/replay.hpp"
#include "replay_path.hpp"

namespace contourd::tracker {
namespace {

constexpr double kCurvatureReserve = 0.9;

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
                                double a_lim, const ContactOptions* contact, double at_lim) {
  if (!(at_lim > 0.0)) at_lim = a_lim;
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
  // Tangential acceleration left at speed v on curvature k (the ellipse; a circle when the two
  // limits are one).
  const auto a_t = [a_lim, at_lim](double speed, double k) {
    const double a_n = speed * speed * k / a_lim;
    return at_lim * std::sqrt(std::max(0.0, 1.0 - a_n * a_n));
  };
  // Highest speed one step (ds) on from speed v0 over curvature at most k: the largest v1 with
  // v1^2 <= v0^2 + 2 a_t(v1, k) ds, the budget taken at the higher end speed (conservative).
  // The left side minus the right grows with v1, so bisection finds it; it is above v0 whenever
  // v0 is below the curvature cap.
  const auto step = [&](double v0, double k) {
    double lo = v0, hi = std::sqrt(v0 * v0 + 2.0 * std::max(a_lim, at_lim) * ds);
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

namespace replay_detail {

std::vector<double> plan_path_speeds(const std::vector<double>& kappa, double ds,
                                     const std::vector<JointVector>& dq_ds,
                                     const std::vector<JointVector>& d2q_ds2,
                                     const PathLimits& lim) {
  const std::size_t m = kappa.size();
  const std::size_t joints = lim.joint_speed_rad_s.size();
  const auto at = [m](std::size_t i) { return i >= m ? i - m : i; };
  std::vector<double> v(m + 1);
  for (std::size_t i = 0; i <= m; ++i) {
    const std::size_t n = at(i);
    double cap = lim.v_max_m_s;
    if (kappa[n] > 0.0)
      cap = std::min(cap, std::sqrt(kCurvatureReserve * lim.a_normal_m_s2 / kappa[n]));
    for (std::size_t j = 0; j < joints; ++j) {
      const double d1 = std::fabs(dq_ds[n][j]), d2 = std::fabs(d2q_ds2[n][j]);
      if (d1 > 0.0) cap = std::min(cap, lim.joint_speed_rad_s[j] / d1);
      if (d2 > 0.0) cap = std::min(cap, std::sqrt(kCurvatureReserve * lim.joint_accel_rad_s2 / d2));
    }
    v[i] = cap;
  }
  v[0] = 0.0;
  v[m] = 0.0;
  // The tangential accelerations [lo, hi] every limit allows at node n and speed `speed`.
  const auto bounds = [&](std::size_t n, double speed, double& lo, double& hi) {
    const double v2 = speed * speed;
    const double a_n = v2 * kappa[n];
    const double a_t = lim.a_tangential_m_s2;
    hi = std::sqrt(std::max(0.0, a_t * a_t - a_n * a_n));
    lo = -hi;
    for (std::size_t j = 0; j < joints; ++j) {
      const double d1 = dq_ds[n][j], d2 = d2q_ds2[n][j];
      if (std::fabs(d1) < 1e-12) continue;
      double a = (-lim.joint_accel_rad_s2 - d2 * v2) / d1;
      double b = (lim.joint_accel_rad_s2 - d2 * v2) / d1;
      if (a > b) std::swap(a, b);
      lo = std::max(lo, a);
      hi = std::min(hi, b);
    }
  };
  for (std::size_t i = 0; i < m; ++i) {
    double lo = 0.0, hi = 0.0;
    bounds(at(i), v[i], lo, hi);
    const double first = std::sqrt(std::max(0.0, v[i] * v[i] + 2.0 * std::max(0.0, hi) * ds));
    double lo1 = 0.0, hi1 = 0.0;
    bounds(at(i + 1), std::min(first, v[i + 1]), lo1, hi1);
    const double a = std::max(0.0, std::min(hi, hi1));
    v[i + 1] = std::min(v[i + 1], std::sqrt(v[i] * v[i] + 2.0 * a * ds));
  }
  for (std::size_t i = m; i > 0; --i) {
    double lo = 0.0, hi = 0.0;
    bounds(at(i), v[i], lo, hi);
    const double first = std::sqrt(std::max(0.0, v[i] * v[i] - 2.0 * std::min(0.0, lo) * ds));
    double lo1 = 0.0, hi1 = 0.0;
    bounds(at(i - 1), std::min(first, v[i - 1]), lo1, hi1);
    const double a = std::max(0.0, -std::max(lo, lo1));
    v[i - 1] = std::min(v[i - 1], std::sqrt(v[i] * v[i] + 2.0 * a * ds));
  }
  return v;
}

}  // namespace replay_detail

}  // namespace contourd::tracker
