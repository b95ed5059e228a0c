#pragma once
// A uniform grid over an outline's edges, so the nearest edge to a point and the edges near a
// line are found by visiting a few cells instead of every edge. Internal to contourd::fit.

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "contourd/fit/outline.hpp"

namespace contourd::fit::detail {

class SegmentGrid {
 public:
  /// `cell_m` 0: chosen from the outline's size and point count.
  explicit SegmentGrid(const Outline& outline, double cell_m = 0.0);

  struct Hit {
    bool found = false;
    Vec2 point_m;
    std::size_t segment = 0;
    double distance_m = 0.0;  ///< unsigned
  };
  /// The nearest point of the outline to `p`, searched out to `cap_m` (found = false beyond).
  [[nodiscard]] Hit closest(Vec2 p, double cap_m) const;
  /// Calls f(segment) once for each edge that may cross the straight piece a-b.
  template <typename F>
  void for_each_near(Vec2 a, Vec2 b, F&& f) const {
    ++stamp_;
    visit_piece(a, b, [&](std::uint32_t s) {
      if (seen_[s] == stamp_) return;
      seen_[s] = stamp_;
      f(static_cast<std::size_t>(s));
    });
  }
  [[nodiscard]] const Outline& outline() const noexcept { return *outline_; }
  [[nodiscard]] double cell_m() const noexcept { return h_; }

 private:
  template <typename F>
  void visit_piece(Vec2 a, Vec2 b, F&& f) const {
    // Pieces no longer than a cell: each one's bounding box covers at most 2 x 2 cells.
    const double len = (b - a).norm();
    const int pieces = 1 + static_cast<int>(len / h_);
    for (int k = 0; k < pieces; ++k) {
      const Vec2 p = a + (b - a) * (static_cast<double>(k) / pieces);
      const Vec2 q = a + (b - a) * (static_cast<double>(k + 1) / pieces);
      const int i0 = col(std::min(p.x, q.x)), i1 = col(std::max(p.x, q.x));
      const int j0 = row(std::min(p.y, q.y)), j1 = row(std::max(p.y, q.y));
      for (int j = std::max(j0, 0); j <= std::min(j1, ny_ - 1); ++j) {
        for (int i = std::max(i0, 0); i <= std::min(i1, nx_ - 1); ++i) {
          for (const std::uint32_t s : cells_[cell(i, j)]) f(s);
        }
      }
    }
  }
  [[nodiscard]] int col(double x) const noexcept;
  [[nodiscard]] int row(double y) const noexcept;
  [[nodiscard]] std::size_t cell(int i, int j) const noexcept {
    return static_cast<std::size_t>(j) * static_cast<std::size_t>(nx_) +
           static_cast<std::size_t>(i);
  }

  const Outline* outline_;
  double h_ = 0.0;
  Vec2 origin_;
  int nx_ = 0, ny_ = 0;
  std::vector<std::vector<std::uint32_t>> cells_;
  mutable std::vector<std::uint32_t> seen_;
  mutable std::uint32_t stamp_ = 0;
};

/// Nearest point of segment a-b to p, and its parameter u in [0, 1].
inline Vec2 closest_on_segment(Vec2 a, Vec2 b, Vec2 p, double& u) noexcept {
  const Vec2 ab = b - a;
  const double len2 = ab.dot(ab);
  u = len2 > 0.0 ? std::clamp((p - a).dot(ab) / len2, 0.0, 1.0) : 0.0;
  return a + ab * u;
}

}  // namespace contourd::fit::detail
