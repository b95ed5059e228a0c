#pragma once
/// @file
/// Small value types of the tracker's public API. Third-party types (Eigen) stay inside the
/// library's sources; these are plain aggregates that every other target can use.

#include <array>
#include <cmath>
#include <cstddef>

#include "contourd/rt/joint_vector.hpp"

namespace contourd::tracker {

/// Joint vectors are the ones every layer shares (fixed-size, so the real-time path never
/// allocates).
using rt::JointVector;
using rt::kMaxJoints;

/// A planar vector; in the table frame unless a name says otherwise. Units are in the names of
/// the variables that hold it (`p_tip_m`, `f_probe_n`).
struct Vec2 {
  double x = 0.0;
  double y = 0.0;

  constexpr Vec2 operator+(Vec2 o) const noexcept { return {x + o.x, y + o.y}; }
  constexpr Vec2 operator-(Vec2 o) const noexcept { return {x - o.x, y - o.y}; }
  constexpr Vec2 operator*(double s) const noexcept { return {x * s, y * s}; }
  constexpr Vec2 operator-() const noexcept { return {-x, -y}; }
  constexpr Vec2& operator+=(Vec2 o) noexcept {
    x += o.x;
    y += o.y;
    return *this;
  }
  constexpr Vec2& operator-=(Vec2 o) noexcept {
    x -= o.x;
    y -= o.y;
    return *this;
  }
  [[nodiscard]] constexpr double dot(Vec2 o) const noexcept { return x * o.x + y * o.y; }
  /// z component of the 3-D cross product.
  [[nodiscard]] constexpr double cross(Vec2 o) const noexcept { return x * o.y - y * o.x; }
  [[nodiscard]] double norm() const noexcept { return std::hypot(x, y); }
  /// This vector turned by +90 degrees (counter-clockwise).
  [[nodiscard]] constexpr Vec2 perp_ccw() const noexcept { return {-y, x}; }
  /// This vector turned by -90 degrees (clockwise).
  [[nodiscard]] constexpr Vec2 perp_cw() const noexcept { return {y, -x}; }
  [[nodiscard]] Vec2 rotated(double angle_rad) const noexcept {
    const double c = std::cos(angle_rad), s = std::sin(angle_rad);
    return {c * x - s * y, s * x + c * y};
  }
  /// Unit vector in this direction; zero stays zero.
  [[nodiscard]] Vec2 normalized() const noexcept {
    const double n = norm();
    return n > 0.0 ? Vec2{x / n, y / n} : Vec2{};
  }
};

/// A 3-D vector; table frame (origin at the force table's centre, z up) unless named otherwise.
struct Vec3 {
  double x = 0.0;
  double y = 0.0;
  double z = 0.0;

  constexpr Vec3 operator+(Vec3 o) const noexcept { return {x + o.x, y + o.y, z + o.z}; }
  constexpr Vec3 operator-(Vec3 o) const noexcept { return {x - o.x, y - o.y, z - o.z}; }
  constexpr Vec3 operator*(double s) const noexcept { return {x * s, y * s, z * s}; }
  [[nodiscard]] double norm() const noexcept { return std::sqrt(x * x + y * y + z * z); }
  [[nodiscard]] constexpr Vec2 xy() const noexcept { return {x, y}; }
};

/// A symmetric 2x2 matrix, e.g. the Cartesian compliance at the tip in the table plane (m/N).
struct Mat2 {
  double xx = 0.0, xy = 0.0, yx = 0.0, yy = 0.0;
  constexpr Vec2 operator*(Vec2 v) const noexcept {
    return {xx * v.x + xy * v.y, yx * v.x + yy * v.y};
  }
};

}  // namespace contourd::tracker
