#include "mesh.hpp"

#include <stdexcept>

namespace contourd::sim {

using tracker::Vec2;

namespace {

bool inside_triangle(Vec2 a, Vec2 b, Vec2 c, Vec2 p) noexcept {
  // Closed triangle test (counter-clockwise a, b, c).
  return (b - a).cross(p - a) >= 0.0 && (c - b).cross(p - b) >= 0.0 && (a - c).cross(p - c) >= 0.0;
}

}  // namespace

std::vector<int> triangulate(std::span<const Vec2> polygon) {
  const int n = static_cast<int>(polygon.size());
  std::vector<int> idx(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) idx[static_cast<std::size_t>(i)] = i;
  std::vector<int> out;
  out.reserve(static_cast<std::size_t>(3 * (n - 2)));
  int guard = 0;
  while (idx.size() > 3) {
    const int m = static_cast<int>(idx.size());
    bool clipped = false;
    for (int i = 0; i < m && !clipped; ++i) {
      const int ia = idx[static_cast<std::size_t>((i + m - 1) % m)];
      const int ib = idx[static_cast<std::size_t>(i)];
      const int ic = idx[static_cast<std::size_t>((i + 1) % m)];
      const Vec2 a = polygon[static_cast<std::size_t>(ia)],
                 b = polygon[static_cast<std::size_t>(ib)],
                 c = polygon[static_cast<std::size_t>(ic)];
      if ((b - a).cross(c - b) <= 0.0) continue;  // reflex or flat: not an ear
      bool empty = true;
      for (int k = 0; k < m && empty; ++k) {
        const int ik = idx[static_cast<std::size_t>(k)];
        if (ik == ia || ik == ib || ik == ic) continue;
        if (inside_triangle(a, b, c, polygon[static_cast<std::size_t>(ik)])) empty = false;
      }
      if (!empty) continue;
      out.insert(out.end(), {ia, ib, ic});
      idx.erase(idx.begin() + i);
      clipped = true;
    }
    if (!clipped) {
      // Only flat (collinear) vertices left to clip: drop one, it adds no area.
      bool dropped = false;
      for (int i = 0; i < m && !dropped; ++i) {
        const Vec2 a =
            polygon[static_cast<std::size_t>(idx[static_cast<std::size_t>((i + m - 1) % m)])];
        const Vec2 b = polygon[static_cast<std::size_t>(idx[static_cast<std::size_t>(i)])];
        const Vec2 c =
            polygon[static_cast<std::size_t>(idx[static_cast<std::size_t>((i + 1) % m)])];
        if ((b - a).cross(c - b) == 0.0) {
          idx.erase(idx.begin() + i);
          dropped = true;
        }
      }
      if (!dropped || ++guard > n)
        throw std::invalid_argument("triangulate: the polygon is not simple and counter-clockwise");
    }
  }
  out.insert(out.end(), {idx[0], idx[1], idx[2]});
  return out;
}

Mesh extrude(std::span<const Vec2> polygon, double height_m) {
  const auto n = static_cast<dTriIndex>(polygon.size());
  Mesh m;
  m.vertices.reserve(6 * polygon.size());
  for (const Vec2& v : polygon) m.vertices.insert(m.vertices.end(), {v.x, v.y, 0.0});
  for (const Vec2& v : polygon) m.vertices.insert(m.vertices.end(), {v.x, v.y, height_m});
  // Side walls: for edge i -> j, quad (bottom i, bottom j, top j, top i), outward for CCW.
  for (dTriIndex i = 0; i < n; ++i) {
    const dTriIndex j = (i + 1) % n;
    m.indices.insert(m.indices.end(), {i, j, static_cast<dTriIndex>(n + j)});
    m.indices.insert(m.indices.end(),
                     {i, static_cast<dTriIndex>(n + j), static_cast<dTriIndex>(n + i)});
  }
  const std::vector<int> tris = triangulate(polygon);
  for (std::size_t t = 0; t < tris.size(); t += 3) {
    const auto a = static_cast<dTriIndex>(tris[t]), b = static_cast<dTriIndex>(tris[t + 1]),
               c = static_cast<dTriIndex>(tris[t + 2]);
    m.indices.insert(m.indices.end(), {static_cast<dTriIndex>(n + a), static_cast<dTriIndex>(n + b),
                                       static_cast<dTriIndex>(n + c)});  // top: up
    m.indices.insert(m.indices.end(), {a, c, b});                        // bottom: down
  }
  return m;
}

}  // namespace contourd::sim
