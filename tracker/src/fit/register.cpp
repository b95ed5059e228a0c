#include "contourd/fit/register.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <numbers>
#include <stdexcept>
#include <string>

#include "segment_grid.hpp"

namespace contourd::fit {

namespace {

using detail::SegmentGrid;

// An RMS below this counts as this much when poses are compared, so that exact symmetric
// copies (RMS at rounding level) still count as equally good. Far below any measurement noise.
constexpr double kRmsFloor_m = 1e-6;
// Normalised information below this: the component is left free by the outline (a disc's
// rotation). Columns are unit normals and the rotation column divided by the outline's radius,
// so a square's rotation scores about 0.1 and a disc's rounding noise.
constexpr double kFreeInformation = 1e-3;

// U maps the measured points into the reference's frame; the registration's pose is U^-1.
struct Icp {
  Pose2 u;
  double trimmed_rms_m = INFINITY;
};

struct Residual {
  double r_m;     // along the edge's outward normal (point-to-line)
  double dist_m;  // to the outline (for the trimming)
  Vec2 n;         // edge normal
  Vec2 q_m;       // the measured point in the reference's frame
};

// Residuals of the points under U; points beyond `cap_m` are left out.
void residuals(const SegmentGrid& g, std::span<const Vec2> pts, const Pose2& u, double cap_m,
               std::vector<Residual>& out) {
  out.clear();
  for (const Vec2 m : pts) {
    const Vec2 q = u.apply(m);
    const auto hit = g.closest(q, cap_m);
    if (!hit.found) continue;
    const Vec2 n = g.outline().edge_normal_out(hit.segment);
    out.push_back({n.dot(q - hit.point_m), hit.distance_m, n, q});
  }
}

// Keeps the (1 - trim) share of the residuals nearest the outline, so a local difference (flash,
// a chip) does not pull the pose; returns how many are kept (first in `rs`).
std::size_t trim(std::vector<Residual>& rs, double trim_fraction) {
  const auto keep =
      static_cast<std::size_t>(std::ceil((1.0 - trim_fraction) * static_cast<double>(rs.size())));
  const std::size_t k =
      std::clamp<std::size_t>(keep, std::min<std::size_t>(rs.size(), 3), rs.size());
  if (k < rs.size()) {
    std::nth_element(rs.begin(), rs.begin() + static_cast<std::ptrdiff_t>(k), rs.end(),
                     [](const Residual& a, const Residual& b) { return a.dist_m < b.dist_m; });
  }
  return k;
}

double rms_of(const std::vector<Residual>& rs, std::size_t k) {
  if (k == 0) return INFINITY;
  double s = 0.0;
  for (std::size_t i = 0; i < k; ++i) s += rs[i].dist_m * rs[i].dist_m;
  return std::sqrt(s / static_cast<double>(k));
}

// Trimmed point-to-line ICP (Gauss-Newton on the kept points, the rotation about the reference
// centroid so the step is well conditioned).
Icp icp(const SegmentGrid& g, std::span<const Vec2> pts, Pose2 u, int iterations, double trim_f,
        Vec2 c_ref, double rho_m, double cap_m) {
  std::vector<Residual> rs;
  for (int it = 0; it < iterations; ++it) {
    residuals(g, pts, u, cap_m, rs);
    const std::size_t k = trim(rs, trim_f);
    if (k < 3) break;
    Eigen::Matrix3d a = Eigen::Matrix3d::Zero();
    Eigen::Vector3d b = Eigen::Vector3d::Zero();
    for (std::size_t i = 0; i < k; ++i) {
      const Residual& r = rs[i];
      const Eigen::Vector3d j(r.n.x, r.n.y, r.n.dot((r.q_m - c_ref).perp_ccw()) / rho_m);
      a += j * j.transpose();
      b -= j * r.r_m;
    }
    a += Eigen::Matrix3d::Identity() * (1e-9 * a.trace());
    const Eigen::Vector3d d = a.ldlt().solve(b);
    const double dtheta = d(2) / rho_m;
    const Vec2 shift = c_ref - c_ref.rotated(dtheta) + Vec2{d(0), d(1)};
    u = Pose2{shift.x, shift.y, dtheta} * u;
    if (std::hypot(d(0), d(1)) < 1e-10 && std::abs(d(2)) < 1e-10) break;
  }
  residuals(g, pts, u, cap_m, rs);
  const std::size_t k = trim(rs, trim_f);
  return {u, rms_of(rs, k)};
}

Vec2 centroid_of(std::span<const Vec2> pts) {
  try {
    return Outline(std::vector<Vec2>(pts.begin(), pts.end())).centroid_m();
  } catch (const std::invalid_argument&) {
    Vec2 c;
    for (const Vec2 p : pts) c += p;
    return c * (1.0 / static_cast<double>(pts.size()));
  }
}

std::vector<Vec2> subsample(std::span<const Vec2> pts, std::size_t most) {
  std::vector<Vec2> out;
  const std::size_t stride = std::max<std::size_t>(1, (pts.size() + most - 1) / most);
  for (std::size_t i = 0; i < pts.size(); i += stride) out.push_back(pts[i]);
  return out;
}

void check(const RegisterOptions& o, std::span<const Vec2> measured_m) {
  if (measured_m.size() < 3) {
    throw std::invalid_argument("register_outline: needs at least 3 measured points, got " +
                                std::to_string(measured_m.size()));
  }
  for (std::size_t i = 0; i < measured_m.size(); ++i) {
    if (!std::isfinite(measured_m[i].x) || !std::isfinite(measured_m[i].y)) {
      throw std::invalid_argument("register_outline: measured point " + std::to_string(i) +
                                  " is not finite");
    }
  }
  if (!(o.rotation_step_rad > 0.0 && o.rotation_step_rad <= std::numbers::pi / 2.0)) {
    throw std::invalid_argument("register_outline: rotation_step_rad must be in (0, pi/2], got " +
                                std::to_string(o.rotation_step_rad));
  }
  if (o.icp_iterations < 1) {
    throw std::invalid_argument("register_outline: icp_iterations must be at least 1, got " +
                                std::to_string(o.icp_iterations));
  }
  if (!(o.symmetric_rms_ratio >= 1.0)) {
    throw std::invalid_argument("register_outline: symmetric_rms_ratio must be at least 1, got " +
                                std::to_string(o.symmetric_rms_ratio));
  }
  if (!(o.trim_fraction >= 0.0 && o.trim_fraction <= 0.5)) {
    throw std::invalid_argument("register_outline: trim_fraction must be in [0, 0.5], got " +
                                std::to_string(o.trim_fraction));
  }
}

}  // namespace

Registration register_outline(const Outline& reference, std::span<const Vec2> measured_m,
                              const Pose2& near, const RegisterOptions& options) {
  check(options, measured_m);
  const SegmentGrid grid(reference);
  const Vec2 c_ref = reference.centroid_m();
  double rho2 = 0.0;
  for (const Vec2 p : reference.points()) rho2 += (p - c_ref).dot(p - c_ref);
  const double rho_m = std::sqrt(rho2 / static_cast<double>(reference.points().size()));
  const Vec2 c_meas = centroid_of(measured_m);

  // The sweep: centroids matched, every rotation scored on a subsample with distances capped
  // (a wrong rotation costs the cap, not a far search).
  const double sweep_cap_m = 0.25 * rho_m;
  const std::vector<Vec2> coarse = subsample(measured_m, 200);
  const int steps = static_cast<int>(std::ceil(2.0 * std::numbers::pi / options.rotation_step_rad));
  std::vector<double> score(static_cast<std::size_t>(steps));
  std::vector<Pose2> start(static_cast<std::size_t>(steps));
  std::vector<Residual> rs;
  for (int k = 0; k < steps; ++k) {
    const double th = 2.0 * std::numbers::pi * k / steps;
    const Vec2 t = c_ref - c_meas.rotated(th);
    const Pose2 u{t.x, t.y, th};
    double s = 0.0;
    for (const Vec2 m : coarse) {
      const auto hit = grid.closest(u.apply(m), sweep_cap_m);
      const double d = hit.found ? hit.distance_m : sweep_cap_m;
      s += d * d;
    }
    score[static_cast<std::size_t>(k)] = s;
    start[static_cast<std::size_t>(k)] = u;
  }
  // Local minima of the sweep, best first: the starts of the ICP.
  std::vector<int> minima;
  for (int k = 0; k < steps; ++k) {
    const double s = score[static_cast<std::size_t>(k)];
    if (s <= score[static_cast<std::size_t>((k + steps - 1) % steps)] &&
        s < score[static_cast<std::size_t>((k + 1) % steps)]) {
      minima.push_back(k);
    }
  }
  if (minima.empty()) minima.push_back(0);  // a flat sweep: every rotation as good
  std::sort(minima.begin(), minima.end(), [&](int a, int b) {
    return score[static_cast<std::size_t>(a)] < score[static_cast<std::size_t>(b)];
  });
  if (minima.size() > 12) minima.resize(12);

  // ICP from each start on the subsample, then on all points for those that came out near best.
  const double icp_cap_m = 0.5 * rho_m;
  const std::vector<Vec2> medium = subsample(measured_m, 500);
  std::vector<Icp> rough;
  for (const int k : minima) {
    rough.push_back(icp(grid, medium, start[static_cast<std::size_t>(k)], options.icp_iterations,
                        options.trim_fraction, c_ref, rho_m, icp_cap_m));
  }
  double rough_best = INFINITY;
  for (const auto& r : rough) rough_best = std::min(rough_best, r.trimmed_rms_m);
  std::vector<Icp> fine;
  for (const auto& r : rough) {
    if (r.trimmed_rms_m > 3.0 * std::max(rough_best, kRmsFloor_m)) continue;
    Icp f = icp(grid, measured_m, r.u, options.icp_iterations, options.trim_fraction, c_ref, rho_m,
                icp_cap_m);
    // The same pose reached from two starts is one answer.
    const auto same = [&](const Icp& o) {
      const Pose2 d = f.u * o.u.inverse();
      return std::abs(d.theta_rad) * rho_m < 0.01 * rho_m &&
             (d.apply(c_ref) - c_ref).norm() < 0.01 * rho_m;
    };
    const auto it = std::find_if(fine.begin(), fine.end(), same);
    if (it == fine.end()) {
      fine.push_back(f);
    } else if (f.trimmed_rms_m < it->trimmed_rms_m) {
      *it = f;
    }
  }
  double best = INFINITY;
  for (const auto& f : fine) best = std::min(best, f.trimmed_rms_m);
  const double equal_m = options.symmetric_rms_ratio * std::max(best, kRmsFloor_m);
  const auto distance_to_near = [&](const Pose2& t) {
    return (t.apply(c_ref) - near.apply(c_ref)).norm() +
           rho_m * std::abs(wrap_angle_rad(t.theta_rad - near.theta_rad));
  };
  std::vector<Pose2> equal;
  for (const auto& f : fine) {
    if (f.trimmed_rms_m <= equal_m) equal.push_back(f.u.inverse());
  }
  std::sort(equal.begin(), equal.end(), [&](const Pose2& a, const Pose2& b) {
    return distance_to_near(a) < distance_to_near(b);
  });

  Registration out;
  out.pose = equal.front();
  out.alternatives.assign(equal.begin() + 1, equal.end());

  // What the outline fixes: the information of the point-to-line residuals at the answer.
  const Pose2 u = out.pose.inverse();
  residuals(grid, measured_m, u, INFINITY, rs);
  Eigen::Matrix3d info = Eigen::Matrix3d::Zero();
  double sum2 = 0.0;
  for (const Residual& r : rs) {
    const Eigen::Vector3d j(r.n.x, r.n.y, r.n.dot((r.q_m - c_ref).perp_ccw()) / rho_m);
    info += j * j.transpose();
    sum2 += r.dist_m * r.dist_m;
  }
  out.rms_m = std::sqrt(sum2 / static_cast<double>(rs.size()));
  info /= static_cast<double>(rs.size());
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(info);
  for (int e = 0; e < 3; ++e) {
    if (eig.eigenvalues()(e) >= kFreeInformation) continue;
    int component = 0;
    eig.eigenvectors().col(e).cwiseAbs().maxCoeff(&component);
    out.determined[component] = false;
  }
  if (!out.determined[2]) {
    // A rotation the outline leaves free (about its centroid): take the one of `near`; the
    // other equal poses are a continuum, not a list.
    const double phi = wrap_angle_rad(near.theta_rad - out.pose.theta_rad);
    const Vec2 t = c_ref - c_ref.rotated(phi);
    out.pose = out.pose * Pose2{t.x, t.y, phi};
    out.alternatives.clear();
  }
  return out;
}

}  // namespace contourd::fit
