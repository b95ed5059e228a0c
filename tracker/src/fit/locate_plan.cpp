#include "contourd/fit/locate_plan.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>
#include <string>
#include <utility>

namespace contourd::fit {
namespace {

using Vec3d = Eigen::Vector3d;
using Mat3d = Eigen::Matrix3d;

constexpr double kCornerTurnRad = 20.0 * std::numbers::pi / 180.0;
// Kept between the fast part of a touch line (or a low move between touches) and where the
// part may be (3 sigma); and run at the touch speed before the expected contact.
constexpr double kFastMargin_m = 0.002;

void require_positive(double v, const char* name) {
  if (!(v > 0.0) || !std::isfinite(v)) {
    throw std::invalid_argument(std::string("locate option ") + name +
                                " must be a positive finite number, got " + std::to_string(v));
  }
}

// Outward normal over a chord of +-w: smooth on a traced outline, exact mid-edge on a polygon.
Vec2 chord_normal(const Outline& o, double s_m, double w_m) {
  const Vec2 chord = (o.at(s_m + w_m) - o.at(s_m - w_m)).normalized();
  return o.counter_clockwise() ? chord.perp_cw() : chord.perp_ccw();
}

// Whether the ray o + t d (t > 0) crosses the outline.
bool ray_hits(const Outline& outline, Vec2 o, Vec2 d) {
  const auto& p = outline.points();
  for (std::size_t i = 0; i < p.size(); ++i) {
    const Vec2 a = p[i], b = p[(i + 1) % p.size()];
    const Vec2 e = b - a;
    const double den = d.cross(e);
    if (std::abs(den) < 1e-15) continue;
    const Vec2 ao = a - o;
    const double t = ao.cross(e) / den;
    const double u = ao.cross(d) / den;
    if (t > 1e-9 && u >= 0.0 && u <= 1.0) return true;
  }
  return false;
}

// The gradient of a touch's normal distance (j) and of its landing point along the edge (g)
// with respect to (x, y, theta), for a reference point p with normal n and tangent t.
Vec3d gradient(const Pose2& pose, Vec2 p, Vec2 dir) {
  const Vec2 d = pose.rotate(dir);
  return {d.x, d.y, d.dot(pose.rotate(p).perp_ccw())};
}

Mat3d masked_inverse(const Mat3d& h, const std::array<bool, 3>& free) {
  Mat3d m = h;
  for (int i = 0; i < 3; ++i) {
    if (free[static_cast<std::size_t>(i)]) continue;
    m.row(i).setZero();
    m.col(i).setZero();
    m(i, i) = 1.0;
  }
  Mat3d inv = m.inverse();
  for (int i = 0; i < 3; ++i) {
    if (free[static_cast<std::size_t>(i)]) continue;
    inv.row(i).setZero();
    inv.col(i).setZero();
  }
  return inv;
}

// Distance of a pose from the expected one, in units of the placement's roughness.
double prior_distance2(const Pose2& p, const LocateOptions& o) {
  const double dx = (p.x_m - o.near.x_m) / o.near_sigma_xy_m;
  const double dy = (p.y_m - o.near.y_m) / o.near_sigma_xy_m;
  const double dt = wrap_angle_rad(p.theta_rad - o.near.theta_rad) / o.near_sigma_theta_rad;
  return dx * dx + dy * dy + dt * dt;
}

}  // namespace

LocatePlanner::LocatePlanner(Outline reference, const LocateOptions& options)
    : reference_(std::move(reference)), options_(options) {
  if (options_.touches_max < 4) {
    throw std::invalid_argument(
        "locate option touches_max must be at least 4 (3 fix x, y and "
        "theta, one more checks that it is the part), got " +
        std::to_string(options_.touches_max));
  }
  require_positive(options_.sigma_xy_max_m, "sigma_xy_max_m");
  require_positive(options_.sigma_theta_max_rad, "sigma_theta_max_rad");
  require_positive(options_.residual_max_m, "residual_max_m");
  require_positive(options_.standoff_m, "standoff_m");
  require_positive(options_.search_m, "search_m");
  require_positive(options_.tip_radius_m, "tip_radius_m");
  require_positive(options_.near_sigma_xy_m, "near_sigma_xy_m");
  require_positive(options_.near_sigma_theta_rad, "near_sigma_theta_rad");
  require_positive(options_.measurement_sigma_m, "measurement_sigma_m");
  if (!(options_.min_gain >= 0.0 && options_.min_gain < 1.0)) {
    throw std::invalid_argument("locate option min_gain must lie in [0, 1), got " +
                                std::to_string(options_.min_gain));
  }
  if (options_.standoff_m <= options_.tip_radius_m) {
    throw std::invalid_argument("locate option standoff_m (" + std::to_string(options_.standoff_m) +
                                " m) must exceed the tip radius (" +
                                std::to_string(options_.tip_radius_m) + " m)");
  }
  free_ = outline_determined(reference_);
  free_count_ = static_cast<int>(std::count(free_.begin(), free_.end(), true));
  estimate_ = options_.near;
  result_.fit.pose = options_.near;
  build_candidates();
  detect_symmetry();
  if (std::none_of(candidates_.begin(), candidates_.end(),
                   [](const Candidate& c) { return c.usable; })) {
    throw std::invalid_argument(
        "the reference outline has no stretch the tip can touch cleanly from outside (all "
        "shorter than the tip or in concave corners); trace the part instead of locating it");
  }
}

void LocatePlanner::build_candidates() {
  const double per = reference_.perimeter_m();
  const std::size_t n = std::clamp<std::size_t>(static_cast<std::size_t>(per / 5e-4), 200, 1000);
  const double ds = per / static_cast<double>(n);
  const double w_normal = std::min(5e-4, per / 400.0);
  const double w_corner = std::max(options_.tip_radius_m, 1e-3);
  candidates_.resize(n);
  std::vector<bool> corner(n);
  for (std::size_t i = 0; i < n; ++i) {
    Candidate& c = candidates_[i];
    c.s_m = ds * static_cast<double>(i);
    c.p_m = reference_.at(c.s_m);
    c.n_out = chord_normal(reference_, c.s_m, w_normal);
    c.tangent = reference_.counter_clockwise() ? c.n_out.perp_ccw() : c.n_out.perp_cw();
    const Vec2 a = chord_normal(reference_, c.s_m - w_corner, w_normal);
    const Vec2 b = chord_normal(reference_, c.s_m + w_corner, w_normal);
    corner[i] = std::abs(std::atan2(a.cross(b), a.dot(b))) > kCornerTurnRad;
  }
  const double r = options_.tip_radius_m;
  for (std::size_t i = 0; i < n; ++i) {
    Candidate& c = candidates_[i];
    double clear = per / 2.0;
    for (std::size_t k = 0; k < n / 2; ++k) {
      if (corner[(i + k) % n] || corner[(i + n - k) % n]) {
        clear = ds * static_cast<double>(k);
        break;
      }
    }
    c.clearance_m = clear;
    // The tip (a disc) comes in along the normal from far out: its centre line and both
    // flanks must meet nothing of the part before the contact.
    bool clean = clear >= r;
    for (const double side : {-1.0, 0.0, 1.0}) {
      if (!clean) break;
      const Vec2 o = c.p_m + c.tangent * (side * r * 0.999) + c.n_out * 1e-6;
      clean = !ray_hits(reference_, o, c.n_out);
    }
    c.usable = clean;
  }
}

void LocatePlanner::detect_symmetry() {
  if (!free_[2]) return;  // continuous: no rotation to list
  const std::size_t n = 256;
  const double per = reference_.perimeter_m();
  const Vec2 c = reference_.centroid_m();
  double l2 = 0.0;
  for (std::size_t i = 0; i < n; ++i) {
    const Vec2 d = reference_.at(per * static_cast<double>(i) / n) - c;
    l2 += d.dot(d) / n;
  }
  // A traced reference is off its true outline by about a tenth of a millimetre, differently on
  // each edge, so its turned self differs by that much; an outline that is not symmetric
  // differs by millimetres. One percent of the size tells the two apart.
  const double tol = std::max(3.0 * options_.measurement_sigma_m, 1e-2 * std::sqrt(l2));
  for (int k = 8; k >= 2; --k) {
    const double a = 2.0 * std::numbers::pi / k;
    const Vec2 t = c - c.rotated(a);
    const Pose2 rot{t.x, t.y, a};
    // The median distance: a traced outline differs from its turned self at its corners
    // (skipped points cut them unequally) and where the trace closed, which an RMS would count.
    std::vector<double> d(n);
    for (std::size_t i = 0; i < n; ++i) {
      d[i] = std::abs(reference_.closest(rot.apply(reference_.at(per * static_cast<double>(i) / n)))
                          .distance_m);
    }
    std::nth_element(d.begin(), d.begin() + static_cast<std::ptrdiff_t>(n / 2), d.end());
    if (d[n / 2] < tol) {
      symmetry_k_ = k;
      return;
    }
  }
}

std::optional<std::pair<std::size_t, double>> LocatePlanner::choose() const {
  const double sigma = have_fit_ ? result_.fit.sigma_used_m : options_.measurement_sigma_m;
  const double s2 = sigma * sigma;
  // Information of the touches so far at the estimate, and with the placement's prior.
  Mat3d h_touch = Mat3d::Zero();
  for (std::size_t i = 0; i < contacts_.size(); ++i) {
    const Outline::Closest cl = reference_.closest(estimate_.inverse().apply(contacts_[i]));
    const Vec3d j = gradient(estimate_, cl.point_m, cl.normal_out);
    h_touch += j * j.transpose() / s2;
  }
  Mat3d h_prior = h_touch;
  h_prior(0, 0) += 1.0 / (options_.near_sigma_xy_m * options_.near_sigma_xy_m);
  h_prior(1, 1) += 1.0 / (options_.near_sigma_xy_m * options_.near_sigma_xy_m);
  h_prior(2, 2) += 1.0 / (options_.near_sigma_theta_rad * options_.near_sigma_theta_rad);
  const Mat3d cov = masked_inverse(h_prior, free_);
  const double bound[3] = {options_.sigma_xy_max_m, options_.sigma_xy_max_m,
                           options_.sigma_theta_max_rad};
  const auto max_norm = [&](const Mat3d& c) {
    double m = 0.0;
    for (int i = 0; i < 3; ++i) {
      if (free_[static_cast<std::size_t>(i)])
        m = std::max(m, std::sqrt(std::max(c(i, i), 0.0)) / bound[i]);
    }
    return m;
  };
  const Mat3d scale =
      Vec3d(1, 1, 1.0 / std::sqrt(std::abs(reference_.signed_area_m2()))).asDiagonal();
  std::optional<std::pair<std::size_t, double>> best;
  double best_score = -std::numeric_limits<double>::infinity();
  const double apart_m = 2.0 * options_.tip_radius_m;
  for (std::size_t i = 0; i < candidates_.size(); ++i) {
    const Candidate& c = candidates_[i];
    if (!c.usable) continue;
    const auto near_one = [&](double s) {
      double d = std::abs(c.s_m - s);
      d = std::min(d, reference_.perimeter_m() - d);
      return d < apart_m;
    };
    if (std::any_of(contact_s_m_.begin(), contact_s_m_.end(), near_one)) continue;
    if (std::any_of(excluded_s_m_.begin(), excluded_s_m_.end(), [&](double s) {
          double d = std::abs(c.s_m - s);
          return std::min(d, reference_.perimeter_m() - d) < c.clearance_m + apart_m;
        })) {
      continue;
    }
    const Vec3d j = gradient(estimate_, c.p_m, c.n_out);
    const Vec3d g = gradient(estimate_, c.p_m, c.tangent);
    const double sigma_tan = std::sqrt(std::max(g.dot(cov * g), 1e-18));
    // The chance that a touch lands on the stretch it was aimed at: a full contribution only
    // when the pose's uncertainty along the edge is well inside the corner clearance.
    const double p_clean = std::erf(c.clearance_m / (std::sqrt(2.0) * sigma_tan));
    double score;
    double predicted = 0.0;
    if (have_fit_) {
      if (p_clean < 0.99) continue;
      predicted = max_norm(masked_inverse(h_touch + j * j.transpose() / s2, free_));
      score = -predicted;
    } else {
      const Mat3d hn = h_prior + p_clean * j * j.transpose() / s2;
      Mat3d hs = scale * hn * scale;
      for (int k = 0; k < 3; ++k) {
        if (!free_[static_cast<std::size_t>(k)]) {
          hs.row(k).setZero();
          hs.col(k).setZero();
          hs(k, k) = 1.0;
        }
      }
      score = std::log(std::max(hs.determinant(), 1e-300));
      predicted = max_norm(masked_inverse(hn, free_));
    }
    if (score > best_score) {
      best_score = score;
      best = std::make_pair(i, predicted);
    }
  }
  return best;
}

std::optional<PlannedTouch> LocatePlanner::next() {
  if (done_) return std::nullopt;
  if (pending_) return pending_;
  if (touches_ >= options_.touches_max) {
    finish();
    return std::nullopt;
  }
  const auto pick = choose();
  if (!pick) {
    finish();
    return std::nullopt;
  }
  const Candidate& c = candidates_[pick->first];
  const std::array<double, 9> cv = planning_covariance();
  const Mat3d cov = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(cv.data());
  const Vec3d j = gradient(estimate_, c.p_m, c.n_out);
  const double sigma_n = std::sqrt(std::max(j.dot(cov * j), 0.0));
  // 3 sigma of where a point of the outline may lie (both directions).
  const auto sigma_at = [&](Vec2 q_ref) {
    const Vec3d gx = gradient(estimate_, q_ref, {1.0, 0.0});
    const Vec3d gy = gradient(estimate_, q_ref, {0.0, 1.0});
    return std::sqrt(std::max(gx.dot(cov * gx) + gy.dot(cov * gy), 0.0));
  };
  // The start must be clear of the part wherever it lies within 3 sigma, also of its other
  // edges if it is turned or shifted sideways; the search reaches as far beyond.
  double standoff = std::max(options_.standoff_m, options_.tip_radius_m + 3.0 * sigma_n);
  const Vec2 n_ref = c.n_out;
  for (int it = 0; it < 40; ++it) {
    const Outline::Closest cl = reference_.closest(c.p_m + n_ref * standoff);
    const double need = options_.tip_radius_m + 3.0 * sigma_at(cl.point_m);
    if (cl.distance_m >= need) break;
    standoff += need - cl.distance_m + 1e-3;
  }
  const double search = std::max(options_.search_m, 3.0 * sigma_n);
  // The tip centre meets the expected contact after standoff - r. Before that, nothing within
  // 3 sigma plus a margin of the line (the expected edge, and any other point of the outline
  // the line passes) lets it run fast; the last margin before the expected contact is slow.
  const double r = options_.tip_radius_m;
  const double to_contact = standoff - r;
  double free = std::max(0.0, to_contact - 3.0 * sigma_n - kFastMargin_m);
  const Vec2 start_ref = c.p_m + n_ref * standoff;
  for (const Candidate& q : candidates_) {
    const Vec2 d = q.p_m - start_ref;
    const double along = -d.dot(n_ref);
    const double lateral = std::abs(d.cross(n_ref));
    const double need = r + 3.0 * sigma_at(q.p_m) + kFastMargin_m;
    if (lateral >= need || along < 0.0) continue;
    free = std::min(free, std::max(0.0, along - std::sqrt(need * need - lateral * lateral)));
  }
  PlannedTouch t;
  t.free_m = free;
  t.slow_from_m = std::max(free, to_contact - kFastMargin_m);
  t.expected_m = estimate_.apply(c.p_m);
  const Vec2 n = estimate_.rotate(c.n_out);
  t.direction = -n;
  t.start_m = t.expected_m + n * standoff;
  t.travel_max_m = standoff + search;
  t.s_m = c.s_m;
  pending_ = t;
  return pending_;
}

std::array<double, 9> LocatePlanner::planning_covariance() const {
  // From the fit once a redundant touch has confirmed it; before, a fit through as many
  // touches as unknowns may be a wrong match, so the rough placement is what is known (the
  // touches before the first fit narrow it, along their normals).
  const bool confirmed = have_fit_ && static_cast<int>(contacts_.size()) > free_count_ &&
                         result_.fit.rms_m <= options_.residual_max_m;
  Mat3d cov;
  if (confirmed) {
    for (int i = 0; i < 3; ++i)
      for (int k = 0; k < 3; ++k) cov(i, k) = result_.fit.covariance[i][k];
  } else {
    Mat3d hp = Mat3d::Zero();
    const double s2 = options_.measurement_sigma_m * options_.measurement_sigma_m;
    for (std::size_t i = 0; i < contacts_.size() && !have_fit_; ++i) {
      const Outline::Closest cl = reference_.closest(estimate_.inverse().apply(contacts_[i]));
      const Vec3d j = gradient(estimate_, cl.point_m, cl.normal_out);
      hp += j * j.transpose() / s2;
    }
    hp(0, 0) += 1.0 / (options_.near_sigma_xy_m * options_.near_sigma_xy_m);
    hp(1, 1) += 1.0 / (options_.near_sigma_xy_m * options_.near_sigma_xy_m);
    hp(2, 2) += 1.0 / (options_.near_sigma_theta_rad * options_.near_sigma_theta_rad);
    cov = masked_inverse(hp, free_);
  }
  std::array<double, 9> out{};
  for (int i = 0; i < 3; ++i)
    for (int k = 0; k < 3; ++k) out[static_cast<std::size_t>(3 * i + k)] = cov(i, k);
  return out;
}

bool LocatePlanner::clear_between(Vec2 a_m, Vec2 b_m, double margin_m) const {
  const std::array<double, 9> cv = planning_covariance();
  const Mat3d cov = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(cv.data());
  const Vec2 ab = b_m - a_m;
  const double len2 = ab.dot(ab);
  for (const Candidate& q : candidates_) {
    const Vec3d gx = gradient(estimate_, q.p_m, {1.0, 0.0});
    const Vec3d gy = gradient(estimate_, q.p_m, {0.0, 1.0});
    const double sigma = std::sqrt(std::max(gx.dot(cov * gx) + gy.dot(cov * gy), 0.0));
    const Vec2 p = estimate_.apply(q.p_m);
    const double t = len2 > 0.0 ? std::clamp((p - a_m).dot(ab) / len2, 0.0, 1.0) : 0.0;
    const double d = (p - (a_m + ab * t)).norm();
    if (d < options_.tip_radius_m + margin_m + 3.0 * sigma) return false;
  }
  // Neither end inside the part (the samples above are only its outline).
  return !reference_.contains(estimate_.inverse().apply(a_m)) &&
         !reference_.contains(estimate_.inverse().apply(b_m));
}

void LocatePlanner::refresh_contacts(const Pose2& pose) {
  const Pose2 inv = pose.inverse();
  for (std::size_t i = 0; i < contacts_.size(); ++i) {
    if (!centres_[i]) continue;
    const Outline::Closest cl = reference_.closest(inv.apply(*centres_[i]));
    contacts_[i] = *centres_[i] - pose.rotate(cl.normal_out) * options_.tip_radius_m;
  }
}

double LocatePlanner::search_cost(const FitResult& f) const {
  const double s = options_.measurement_sigma_m;
  double cost = 0.0;
  for (const double r : f.residuals_m) cost += (r / s) * (r / s);
  cost += prior_distance2(f.pose, options_);
  // A contact whose surface faces away from the touch, or a start inside the part, cannot be.
  for (std::size_t i = 0; i < contacts_.size(); ++i) {
    const Outline::Closest cl = reference_.closest(f.pose.inverse().apply(contacts_[i]));
    if (f.pose.rotate(cl.normal_out).dot(made_[i].direction) > -0.2) cost += 1e4;
    if (reference_.contains(f.pose.inverse().apply(made_[i].start_m))) cost += 1e4;
  }
  return cost;
}

FitResult LocatePlanner::global_search(bool polish) const {
  const PosePrior prior{options_.near, options_.near_sigma_xy_m, options_.near_sigma_theta_rad};
  FitOptions quick;
  quick.max_iterations = 12;
  quick.measurement_sigma_m = options_.measurement_sigma_m;
  const double sxy = options_.near_sigma_xy_m;
  const double step_xy = std::max(sxy / 2.0, 0.005);
  const int nxy = static_cast<int>(std::ceil(2.0 * sxy / step_xy));
  const double span_t = std::min(2.0 * options_.near_sigma_theta_rad, std::numbers::pi);
  const double step_t = 0.15;
  const int nt = free_[2] ? static_cast<int>(std::ceil(span_t / step_t)) : 0;
  FitResult best;
  double best_cost = std::numeric_limits<double>::infinity();
  for (int it = -nt; it <= nt; ++it) {
    for (int ix = -nxy; ix <= nxy; ++ix) {
      for (int iy = -nxy; iy <= nxy; ++iy) {
        const Pose2 start{options_.near.x_m + ix * step_xy, options_.near.y_m + iy * step_xy,
                          options_.near.theta_rad + it * step_t};
        FitResult f = fit_rigid_with(reference_, contacts_, start, free_, prior, quick);
        // Polish without the prior, as the answer will be.
        if (polish) f = fit_rigid_with(reference_, contacts_, f.pose, free_, std::nullopt, quick);
        const double cost = search_cost(f);
        if (cost < best_cost) {
          best_cost = cost;
          best = std::move(f);
        }
      }
    }
  }
  return best;
}

void LocatePlanner::update_estimate() {
  FitOptions fo;
  fo.measurement_sigma_m = options_.measurement_sigma_m;
  const int n = static_cast<int>(contacts_.size());
  if (n < free_count_) {
    // Too few for a fit: the placement's prior keeps the rest where it was expected.
    const PosePrior prior{options_.near, options_.near_sigma_xy_m, options_.near_sigma_theta_rad};
    refresh_contacts(estimate_);
    FitResult f = fit_rigid_with(reference_, contacts_, estimate_, free_, prior, fo);
    // A contact taken by the nearer edge of the expected outline may be one the touch could
    // not have met (its surface facing away from the approach): then the most probable pose
    // is found from a grid of starts, as for a fit, but keeping the prior.
    if (search_cost(f) >= 1e4) {
      const FitResult g = global_search(false);
      if (search_cost(g) < search_cost(f)) {
        FitResult h = fit_rigid_with(reference_, contacts_, g.pose, free_, prior, fo);
        // Polished further only while it stays consistent with the touches.
        f = search_cost(h) <= search_cost(g) + 1.0 ? std::move(h) : g;
      }
    }
    estimate_ = f.pose;
    return;
  }
  refresh_contacts(estimate_);
  FitResult f = fit_rigid_with(reference_, contacts_, estimate_, free_, std::nullopt, fo);
  double worst = 0.0;
  for (const double r : f.residuals_m) worst = std::max(worst, std::abs(r));
  const bool suspicious =
      !have_fit_ || worst > 4.0 * options_.measurement_sigma_m || search_cost(f) >= 1e4;
  if (suspicious) {
    const FitResult g = global_search(true);
    if (search_cost(g) < search_cost(f))
      f = fit_rigid_with(reference_, contacts_, g.pose, free_, std::nullopt, fo);
  }
  // The contact points follow the pose (second order in its change): two rounds settle them.
  for (int round = 0; round < 2 && std::any_of(centres_.begin(), centres_.end(),
                                               [](const auto& c) { return c.has_value(); });
       ++round) {
    refresh_contacts(f.pose);
    FitResult g = fit_rigid_with(reference_, contacts_, f.pose, free_, std::nullopt, fo);
    // Only a settling step: an exactly determined fit may jump to another match; keep it.
    if (search_cost(g) > search_cost(f) + 1.0) break;
    f = std::move(g);
  }
  have_fit_ = true;
  estimate_ = f.pose;
  result_.fit = std::move(f);
}

void LocatePlanner::add(bool found, Vec2 contact_m) { add_touch(found, contact_m, std::nullopt); }

void LocatePlanner::add(bool found, Vec2 contact_m, Vec2 centre_m) {
  add_touch(found, contact_m, centre_m);
}

void LocatePlanner::add_touch(bool found, Vec2 contact_m, std::optional<Vec2> centre_m) {
  if (done_ || !pending_) return;
  const PlannedTouch t = *pending_;
  pending_.reset();
  ++touches_;
  if (!found) {
    // With a fit the miss is a surprise worth one re-planned touch elsewhere; without one the
    // part is not where it was expected and touching at random will not find it.
    if (have_fit_ && misses_ == 0) {
      ++misses_;
      excluded_s_m_.push_back(t.s_m);
      return;
    }
    ++misses_;
    result_.verdict = LocateResult::Verdict::kMissed;
    done_ = true;
    return;
  }
  contacts_.push_back(contact_m);
  centres_.push_back(centre_m);
  made_.push_back(t);
  contact_s_m_.push_back(t.s_m);
  update_estimate();
  if (!have_fit_ || static_cast<int>(contacts_.size()) <= free_count_) return;
  const FitResult& f = result_.fit;
  double worst = 0.0;
  for (const double r : f.residuals_m) worst = std::max(worst, std::abs(r));
  if (static_cast<int>(contacts_.size()) >= free_count_ + 2 &&
      (f.rms_m > options_.residual_max_m || worst > 2.0 * options_.residual_max_m)) {
    finish();
    return;
  }
  const double sig[3] = {f.sigma_x_m, f.sigma_y_m, f.sigma_theta_rad};
  const double bound[3] = {options_.sigma_xy_max_m, options_.sigma_xy_max_m,
                           options_.sigma_theta_max_rad};
  double m = 0.0;
  for (std::size_t i = 0; i < 3; ++i) {
    if (free_[i]) m = std::max(m, sig[i] / bound[i]);
  }
  // Two touches beyond the components they fix, before any stop: the sigma is statistical only,
  // and the reference's own error (a tenth of a millimetre, different on each edge) averages
  // down only over more touches than a bare fit needs.
  if (static_cast<int>(contacts_.size()) < free_count_ + 2) return;
  if (m <= 1.0) {
    finish();
    return;
  }
  const auto pick = choose();
  if (!pick || 1.0 - pick->second / m < options_.min_gain) finish();
}

void LocatePlanner::finish() {
  done_ = true;
  pending_.reset();
  if (!have_fit_ || static_cast<int>(contacts_.size()) <= free_count_) {
    result_.verdict = LocateResult::Verdict::kTooFewTouches;
    return;
  }
  FitResult& f = result_.fit;
  double worst = 0.0;
  for (const double r : f.residuals_m) worst = std::max(worst, std::abs(r));
  result_.worst_touch = f.worst;
  if (f.rms_m > options_.residual_max_m || worst > 2.0 * options_.residual_max_m) {
    result_.verdict = LocateResult::Verdict::kNotThisPart;
    return;
  }
  result_.verdict = LocateResult::Verdict::kLocated;
  // The equally good answers: the outline after each turn of its symmetry about the centroid,
  // and (where the outline's test misses a symmetry a traced reference blurs) each quarter or
  // half turn the touches fit as well as the fit itself, since they cannot tell those apart.
  // The one nearest the expected pose is taken.
  const Vec2 c = reference_.centroid_m();
  const auto turn = [&](double a) {
    const Vec2 t = c - c.rotated(a);
    return f.pose * Pose2{t.x, t.y, a};
  };
  std::vector<Pose2> poses{f.pose};
  if (symmetry_k_ >= 2) {
    for (int j = 1; j < symmetry_k_; ++j) {
      poses.push_back(turn(2.0 * std::numbers::pi * j / symmetry_k_));
    }
  } else if (free_[2]) {
    FitOptions fo;
    fo.measurement_sigma_m = options_.measurement_sigma_m;
    for (const int quarter : {1, 2, 3}) {
      const Pose2 turned = turn(std::numbers::pi / 2.0 * quarter);
      const FitResult g = fit_rigid_with(reference_, contacts_, turned, free_, std::nullopt, fo);
      if (g.rms_m <= 1.5 * f.rms_m + options_.measurement_sigma_m &&
          std::abs(wrap_angle_rad(g.pose.theta_rad - turned.theta_rad)) < 0.1) {
        poses.push_back(g.pose);
      }
    }
  }
  if (poses.size() < 2) return;
  std::sort(poses.begin(), poses.end(), [&](const Pose2& a, const Pose2& b) {
    return prior_distance2(a, options_) < prior_distance2(b, options_);
  });
  FitOptions fo;
  fo.measurement_sigma_m = options_.measurement_sigma_m;
  refresh_contacts(poses.front());
  f = fit_rigid_with(reference_, contacts_, poses.front(), free_, std::nullopt, fo);
  result_.worst_touch = f.worst;
  result_.alternatives.assign(poses.begin() + 1, poses.end());
}

const LocateResult& LocatePlanner::result() const { return result_; }

const std::vector<Vec2>& LocatePlanner::contacts() const { return contacts_; }

}  // namespace contourd::fit
