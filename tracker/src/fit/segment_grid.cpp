#include "segment_grid.hpp"

#include <algorithm>
#include <cmath>

namespace contourd::fit::detail {

SegmentGrid::SegmentGrid(const Outline& outline, double cell_m) : outline_(&outline) {
  const auto& pts = outline.points();
  Vec2 lo = pts[0], hi = pts[0];
  for (const Vec2 p : pts) {
    lo = {std::min(lo.x, p.x), std::min(lo.y, p.y)};
    hi = {std::max(hi.x, p.x), std::max(hi.y, p.y)};
  }
  // About two edges per cell along the outline, but no finer than the outline needs (a few
  // thousand cells across) so a coarse polygon does not get a huge grid.
  const double extent = std::max(hi.x - lo.x, hi.y - lo.y);
  h_ = cell_m > 0.0 ? cell_m
                    : std::max(2.0 * outline.perimeter_m() / static_cast<double>(pts.size()),
                               extent / 256.0);
  origin_ = lo - Vec2{h_, h_};
  nx_ = static_cast<int>((hi.x - lo.x) / h_) + 3;
  ny_ = static_cast<int>((hi.y - lo.y) / h_) + 3;
  cells_.resize(static_cast<std::size_t>(nx_) * static_cast<std::size_t>(ny_));
  const std::size_t n = pts.size();
  seen_.assign(n, 0);
  for (std::size_t s = 0; s < n; ++s) {
    const auto id = static_cast<std::uint32_t>(s);
    const Vec2 a = pts[s], b = pts[(s + 1) % n];
    const double len = (b - a).norm();
    const int pieces = 1 + static_cast<int>(len / h_);
    for (int k = 0; k < pieces; ++k) {
      const Vec2 p = a + (b - a) * (static_cast<double>(k) / pieces);
      const Vec2 q = a + (b - a) * (static_cast<double>(k + 1) / pieces);
      for (int j = row(std::min(p.y, q.y)); j <= row(std::max(p.y, q.y)); ++j) {
        for (int i = col(std::min(p.x, q.x)); i <= col(std::max(p.x, q.x)); ++i) {
          auto& c = cells_[cell(i, j)];
          if (c.empty() || c.back() != id) c.push_back(id);
        }
      }
    }
  }
}

int SegmentGrid::col(double x) const noexcept {
  return static_cast<int>(std::floor((x - origin_.x) / h_));
}
int SegmentGrid::row(double y) const noexcept {
  return static_cast<int>(std::floor((y - origin_.y) / h_));
}

SegmentGrid::Hit SegmentGrid::closest(Vec2 p, double cap_m) const {
  const auto& pts = outline_->points();
  const std::size_t n = pts.size();
  Hit best;
  double best_d2 = cap_m * cap_m;
  const int ci = col(p.x), cj = row(p.y);
  // Rings of cells around p's cell: after ring r every unvisited cell is at least r cells
  // away, so the search ends once the best is nearer than that.
  const int r_grid = std::max({ci, nx_ - 1 - ci, cj, ny_ - 1 - cj, 0});
  const int r_max = static_cast<int>(std::min(cap_m / h_ + 2.0, static_cast<double>(r_grid)));
  const auto visit = [&](int i, int j) {
    if (i < 0 || j < 0 || i >= nx_ || j >= ny_) return;
    for (const std::uint32_t s : cells_[cell(i, j)]) {
      double u = 0.0;
      const Vec2 q = closest_on_segment(pts[s], pts[(s + 1) % n], p, u);
      const double d2 = (p - q).dot(p - q);
      if (d2 < best_d2) {
        best_d2 = d2;
        best.found = true;
        best.point_m = q;
        best.segment = s;
      }
    }
  };
  for (int r = 0; r <= r_max; ++r) {
    if (r == 0) {
      visit(ci, cj);
    } else {
      const int j_lo = std::max(cj - r, 0), j_hi = std::min(cj + r, ny_ - 1);
      for (int i = std::max(ci - r, 0); i <= std::min(ci + r, nx_ - 1); ++i) {
        if (cj - r >= 0) visit(i, cj - r);
        if (cj + r < ny_) visit(i, cj + r);
      }
      for (int j = std::max(j_lo, cj - r + 1); j <= std::min(j_hi, cj + r - 1); ++j) {
        if (ci - r >= 0) visit(ci - r, j);
        if (ci + r < nx_) visit(ci + r, j);
      }
    }
    const double reach = static_cast<double>(r) * h_;
    if (best.found && best_d2 <= reach * reach) break;
  }
  best.distance_m = std::sqrt(best_d2);
  return best;
}

}  // namespace contourd::fit::detail
