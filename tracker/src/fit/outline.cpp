#include "contourd/fit/outline.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <stdexcept>
#include <string>

namespace contourd::fit {

double wrap_angle_rad(double theta_rad) noexcept {
  const double two_pi = 2.0 * std::numbers::pi;
  double t = std::fmod(theta_rad, two_pi);
  if (t <= -std::numbers::pi) t += two_pi;
  if (t > std::numbers::pi) t -= two_pi;
  return t;
}

Pose2 Pose2::inverse() const noexcept {
  // p = R^T (p' - t)
  const Vec2 t = Vec2{-x_m, -y_m}.rotated(-theta_rad);
  return {t.x, t.y, -theta_rad};
}

Pose2 Pose2::operator*(const Pose2& first) const noexcept {
  const Vec2 t = apply(Vec2{first.x_m, first.y_m});
  return {t.x, t.y, wrap_angle_rad(theta_rad + first.theta_rad)};
}

Outline::Outline(std::vector<Vec2> points_m) {
  for (std::size_t i = 0; i < points_m.size(); ++i) {
    const Vec2 p = points_m[i];
    if (!std::isfinite(p.x) || !std::isfinite(p.y)) {
      throw std::invalid_argument("outline point " + std::to_string(i) + " is not finite");
    }
    if (!points_.empty() && (p - points_.back()).norm() == 0.0) continue;
    points_.push_back(p);
  }
  while (points_.size() > 1 && (points_.front() - points_.back()).norm() == 0.0) points_.pop_back();
  if (points_.size() < 3) {
    throw std::invalid_argument("an outline needs at least 3 distinct points, got " +
                                std::to_string(points_.size()));
  }
  const std::size_t n = points_.size();
  cum_.resize(n);
  double a2 = 0.0;
  Vec2 c6;
  for (std::size_t i = 0; i < n; ++i) {
    const Vec2 p = points_[i], q = points_[(i + 1) % n];
    cum_[i] = perimeter_m_;
    perimeter_m_ += (q - p).norm();
    const double w = p.cross(q);
    a2 += w;
    c6 += (p + q) * w;
  }
  area_m2_ = a2 / 2.0;
  // Relative to the extent, so a small part is not refused for its size.
  const double scale = perimeter_m_ * perimeter_m_;
  if (!(std::abs(area_m2_) > 1e-9 * scale)) {
    throw std::invalid_argument("the outline encloses no area (its points lie on a line)");
  }
  centroid_m_ = c6 * (1.0 / (3.0 * a2));
}

Vec2 Outline::edge_normal_out(std::size_t i) const noexcept {
  const std::size_t n = points_.size();
  const Vec2 d = (points_[(i + 1) % n] - points_[i % n]).normalized();
  // Counter-clockwise: the inside is on the left, so outward is the right-hand normal.
  return counter_clockwise() ? d.perp_cw() : d.perp_ccw();
}

double Outline::turn_rad(std::size_t i) const noexcept {
  const std::size_t n = points_.size();
  const Vec2 a = points_[i % n] - points_[(i + n - 1) % n];
  const Vec2 b = points_[(i + 1) % n] - points_[i % n];
  const double t = std::atan2(a.cross(b), a.dot(b));
  return counter_clockwise() ? t : -t;
}

Outline::Closest Outline::closest(Vec2 p) const noexcept {
  const std::size_t n = points_.size();
  Closest best;
  double best_d2 = INFINITY;
  for (std::size_t i = 0; i < n; ++i) {
    const Vec2 a = points_[i], b = points_[(i + 1) % n];
    const Vec2 ab = b - a;
    const double len2 = ab.dot(ab);
    const double u = len2 > 0.0 ? std::clamp((p - a).dot(ab) / len2, 0.0, 1.0) : 0.0;
    const Vec2 q = a + ab * u;
    const double d2 = (p - q).dot(p - q);
    if (d2 < best_d2) {
      best_d2 = d2;
      best.point_m = q;
      best.segment = i;
      best.s_m = cum_[i] + std::sqrt(len2) * u;
    }
  }
  best.normal_out = edge_normal_out(best.segment);
  const double d = std::sqrt(best_d2);
  best.distance_m = contains(p) ? -d : d;
  // Off a vertex the direction to the point is the better normal (the edge's is ambiguous).
  if (d > 0.0) {
    const Vec2 away = (p - best.point_m) * (1.0 / d);
    best.normal_out = best.distance_m >= 0.0 ? away : -away;
  }
  return best;
}

bool Outline::contains(Vec2 p) const noexcept {
  bool inside = false;
  const std::size_t n = points_.size();
  for (std::size_t i = 0, j = n - 1; i < n; j = i++) {
    const Vec2 a = points_[i], b = points_[j];
    if ((a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x) {
      inside = !inside;
    }
  }
  return inside;
}

Vec2 Outline::at(double s_m) const noexcept {
  double s = std::fmod(s_m, perimeter_m_);
  if (s < 0.0) s += perimeter_m_;
  const std::size_t n = points_.size();
  const auto it = std::upper_bound(cum_.begin(), cum_.end(), s);
  const std::size_t i = static_cast<std::size_t>(it - cum_.begin()) - 1;
  const Vec2 a = points_[i], b = points_[(i + 1) % n];
  const double len = (b - a).norm();
  return len > 0.0 ? a + (b - a) * ((s - cum_[i]) / len) : a;
}

Vec2 Outline::normal_out_at(double s_m) const noexcept {
  double s = std::fmod(s_m, perimeter_m_);
  if (s < 0.0) s += perimeter_m_;
  const auto it = std::upper_bound(cum_.begin(), cum_.end(), s);
  return edge_normal_out(static_cast<std::size_t>(it - cum_.begin()) - 1);
}

Outline Outline::transformed(const Pose2& pose) const {
  std::vector<Vec2> q;
  q.reserve(points_.size());
  for (const Vec2 p : points_) q.push_back(pose.apply(p));
  return Outline(std::move(q));
}

}  // namespace contourd::fit
