#include "contourd/fit/rigid_fit.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>

namespace contourd::fit {
namespace {

using Vec3d = Eigen::Vector3d;
using Mat3d = Eigen::Matrix3d;

// Residual of one contact against the outline moved by `pose`, and its gradient in (x, y,
// theta). The residual is rigid-invariant, so it is taken in the reference's frame.
struct Row {
  double r_m;
  Vec3d j;
};

Row residual_row(const Outline& reference, const Pose2& pose, Vec2 contact_m) {
  const Outline::Closest c = reference.closest(pose.inverse().apply(contact_m));
  const Vec2 n = pose.rotate(c.normal_out);
  const Vec2 rp = pose.rotate(c.point_m);
  // r = n . (contact - (R p + t)): moving the outline along n brings it to the contact.
  return {c.distance_m, Vec3d(-n.x, -n.y, -n.dot(rp.perp_ccw()))};
}

double huber_weight(double r_m, double huber_m) {
  if (huber_m <= 0.0 || std::abs(r_m) <= huber_m) return 1.0;
  return huber_m / std::abs(r_m);
}

double huber_cost(double r_m, double huber_m) {
  const double a = std::abs(r_m);
  if (huber_m <= 0.0 || a <= huber_m) return r_m * r_m;
  return 2.0 * huber_m * a - huber_m * huber_m;
}

Pose2 stepped(const Pose2& p, const Vec3d& d) {
  return {p.x_m + d(0), p.y_m + d(1), wrap_angle_rad(p.theta_rad + d(2))};
}

struct Normal {
  Mat3d h = Mat3d::Zero();
  Vec3d g = Vec3d::Zero();
  double cost = 0.0;
};

// Cost, normal matrix and gradient, with the prior (in units of the measurement sigma) added.
Normal normal_equations(const Outline& reference, std::span<const Vec2> contacts_m,
                        const Pose2& pose, const std::optional<PosePrior>& prior,
                        const FitOptions& options) {
  Normal ne;
  for (const Vec2 c : contacts_m) {
    const Row row = residual_row(reference, pose, c);
    const double w = huber_weight(row.r_m, options.huber_m);
    ne.h += w * row.j * row.j.transpose();
    ne.g += w * row.j * row.r_m;
    ne.cost += huber_cost(row.r_m, options.huber_m);
  }
  if (prior) {
    const double s2 = options.measurement_sigma_m * options.measurement_sigma_m;
    const Vec3d inv(s2 / (prior->sigma_xy_m * prior->sigma_xy_m),
                    s2 / (prior->sigma_xy_m * prior->sigma_xy_m),
                    s2 / (prior->sigma_theta_rad * prior->sigma_theta_rad));
    const Vec3d e(pose.x_m - prior->mean.x_m, pose.y_m - prior->mean.y_m,
                  wrap_angle_rad(pose.theta_rad - prior->mean.theta_rad));
    ne.h += inv.asDiagonal();
    ne.g += inv.cwiseProduct(e);
    ne.cost += e.dot(inv.cwiseProduct(e));
  }
  return ne;
}

// The free block of h; fixed components get an identity row so the solve leaves them alone.
Mat3d masked(const Mat3d& h, const std::array<bool, 3>& free) {
  Mat3d m = h;
  for (int i = 0; i < 3; ++i) {
    if (free[static_cast<std::size_t>(i)]) continue;
    m.row(i).setZero();
    m.col(i).setZero();
    m(i, i) = 1.0;
  }
  return m;
}

double gyration_radius_m(const Outline& o) {
  const auto& p = o.points();
  const Vec2 c = o.centroid_m();
  double s = 0.0, w = 0.0;
  for (std::size_t i = 0; i < p.size(); ++i) {
    const Vec2 q = p[(i + 1) % p.size()];
    const double len = (q - p[i]).norm();
    const Vec2 mid = (p[i] + q) * 0.5 - c;
    s += len * mid.dot(mid);
    w += len;
  }
  return std::sqrt(s / w);
}

}  // namespace

std::array<bool, 3> outline_determined(const Outline& reference, double ratio_min) {
  // Normals from a chord of a small window, so the facets of a polygonised or traced curve do
  // not pass for information about its rotation.
  const double per = reference.perimeter_m();
  const std::size_t n = 2048;
  const double ds = per / static_cast<double>(n);
  // A few facets wide: a 96-gon of a traced disc (2.6 mm facets) with its trace noise is still
  // a disc.
  const double w = std::min(std::clamp(per / 64.0, 0.001, 0.005), per / 8.0);
  const double l = gyration_radius_m(reference);
  const Vec2 c = reference.centroid_m();
  const bool ccw = reference.counter_clockwise();
  Mat3d a = Mat3d::Zero();
  for (std::size_t i = 0; i < n; ++i) {
    const double s = ds * static_cast<double>(i);
    const Vec2 chord = (reference.at(s + w) - reference.at(s - w)).normalized();
    const Vec2 nrm = ccw ? chord.perp_cw() : chord.perp_ccw();
    const Vec2 p = reference.at(s) - c;
    const Vec3d j(nrm.x, nrm.y, nrm.dot(p.perp_ccw()) / l);
    a += j * j.transpose() * (ds / per);
  }
  const Eigen::SelfAdjointEigenSolver<Mat3d> es(a);
  const Vec3d ev = es.eigenvalues();  // ascending
  std::array<bool, 3> det = {true, true, true};
  for (int k = 0; k < 2; ++k) {
    if (ev(k) >= ratio_min * ev(2)) continue;
    const Vec3d v = es.eigenvectors().col(k);
    // A closed outline always fixes translation; a null direction is a rotation about some
    // point, so the rotation is what goes undetermined.
    if (det[2] && std::abs(v(2)) > 0.5) {
      det[2] = false;
    } else if (std::abs(v(0)) >= std::abs(v(1)) && det[0]) {
      det[0] = false;
    } else {
      det[1] = false;
    }
  }
  return det;
}

FitResult fit_rigid_with(const Outline& reference, std::span<const Vec2> contacts_m,
                         const Pose2& initial, const std::array<bool, 3>& free,
                         const std::optional<PosePrior>& prior, const FitOptions& options) {
  FitResult res;
  res.pose = initial;
  for (std::size_t i = 0; i < 3; ++i) res.determined[i] = free[i];
  const int k = static_cast<int>(std::count(free.begin(), free.end(), true));
  const double l = gyration_radius_m(reference);

  if (!contacts_m.empty() || prior) {
    Pose2 pose = initial;
    Normal ne = normal_equations(reference, contacts_m, pose, prior, options);
    double lambda = 1e-3;
    for (int it = 0; it < options.max_iterations; ++it) {
      res.iterations = it + 1;
      const Mat3d h = masked(ne.h, free);
      Vec3d g = ne.g;
      for (std::size_t i = 0; i < 3; ++i) {
        if (!free[i]) g(static_cast<Eigen::Index>(i)) = 0.0;
      }
      // Marquardt's diag(H) alone lets a component the contacts barely fix (the rotation, with
      // one or two touches near the pivot) take a long step that lands another edge on a
      // contact, a match the prior then cannot undo: damp each component at least as a move of
      // the outline by the same length (the rotation through its radius of gyration).
      const double len_floor = std::max({ne.h(0, 0), ne.h(1, 1), 1e-12});
      const Vec3d floor(len_floor, len_floor, len_floor * l * l);
      bool accepted = false;
      Vec3d d = Vec3d::Zero();
      for (int tries = 0; tries < 20 && !accepted; ++tries) {
        Mat3d damped = h;
        for (int i = 0; i < 3; ++i) damped(i, i) += lambda * std::max(h(i, i), floor(i));
        d = damped.ldlt().solve(-g);
        const Pose2 trial = stepped(pose, d);
        const Normal nt = normal_equations(reference, contacts_m, trial, prior, options);
        if (nt.cost <= ne.cost) {
          pose = trial;
          ne = nt;
          lambda = std::max(lambda * 0.2, 1e-9);
          accepted = true;
        } else {
          lambda *= 10.0;
        }
      }
      const double step_m = std::hypot(d(0), d(1)) + std::abs(d(2)) * l;
      // No step lowers the cost any more (LM damped to nothing) or the step is negligible.
      if (!accepted || step_m < 1e-10) {
        res.converged = true;
        break;
      }
    }
    res.pose = pose;
  }

  // Residuals and covariance at the answer.
  Mat3d h = Mat3d::Zero();
  double sum_wr2 = 0.0, sum_r2 = 0.0, worst = -1.0;
  res.residuals_m.reserve(contacts_m.size());
  for (std::size_t i = 0; i < contacts_m.size(); ++i) {
    const Row row = residual_row(reference, res.pose, contacts_m[i]);
    const double w = huber_weight(row.r_m, options.huber_m);
    h += w * row.j * row.j.transpose();
    sum_wr2 += w * row.r_m * row.r_m;
    sum_r2 += row.r_m * row.r_m;
    res.residuals_m.push_back(row.r_m);
    if (std::abs(row.r_m) > worst) {
      worst = std::abs(row.r_m);
      res.worst = i;
    }
  }
  const std::size_t n = contacts_m.size();
  res.rms_m = n > 0 ? std::sqrt(sum_r2 / static_cast<double>(n)) : 0.0;
  double sigma = options.measurement_sigma_m;
  if (static_cast<int>(n) > k)
    sigma =
        std::max(sigma, std::sqrt(sum_wr2 / static_cast<double>(n - static_cast<std::size_t>(k))));
  res.sigma_used_m = sigma;
  if (prior) {
    const double s2 = options.measurement_sigma_m * options.measurement_sigma_m;
    h(0, 0) += s2 / (prior->sigma_xy_m * prior->sigma_xy_m);
    h(1, 1) += s2 / (prior->sigma_xy_m * prior->sigma_xy_m);
    h(2, 2) += s2 / (prior->sigma_theta_rad * prior->sigma_theta_rad);
  }

  // Rank of the free block, with the rotation scaled to a length so the test is unit-free.
  const Vec3d scale(1.0, 1.0, 1.0 / l);
  Mat3d hs = scale.asDiagonal() * h * scale.asDiagonal();
  hs = masked(hs, free);
  const Eigen::SelfAdjointEigenSolver<Mat3d> es(hs);
  double hmax = 0.0;
  for (int i = 0; i < 3; ++i) {
    if (free[static_cast<std::size_t>(i)]) hmax = std::max(hmax, hs(i, i));
  }
  double* sig[3] = {&res.sigma_x_m, &res.sigma_y_m, &res.sigma_theta_rad};
  if (k == 0) return res;
  if (!(hmax > 0.0) || es.eigenvalues()(0) < 1e-10 * std::max(hmax, 1.0)) {
    res.converged = false;
    for (std::size_t i = 0; i < 3; ++i) {
      if (free[i]) *sig[i] = std::numeric_limits<double>::infinity();
    }
    return res;
  }
  const Mat3d cov_s = hs.inverse() * (sigma * sigma);
  const Mat3d cov = scale.asDiagonal() * cov_s * scale.asDiagonal();
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      const bool both = free[static_cast<std::size_t>(i)] && free[static_cast<std::size_t>(j)];
      res.covariance[i][j] = both ? cov(i, j) : 0.0;
    }
  }
  for (std::size_t i = 0; i < 3; ++i) {
    *sig[i] = free[i] ? std::sqrt(res.covariance[i][i]) : 0.0;
  }
  return res;
}

FitResult fit_rigid(const Outline& reference, std::span<const Vec2> contacts_m,
                    const Pose2& initial, const FitOptions& options) {
  return fit_rigid_with(reference, contacts_m, initial, outline_determined(reference), std::nullopt,
                        options);
}

}  // namespace contourd::fit
