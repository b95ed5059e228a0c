// The extruded part mesh: triangulation of concave outlines, outward normals, closed surface.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <vector>

#include "contourd/part/part.hpp"
#include "mesh.hpp"  // sim/src: internal to contourd::sim

namespace contourd::sim {
namespace {

double triangle_area(const std::vector<Vec2>& p, const std::vector<int>& t) {
  double sum = 0.0;
  for (std::size_t i = 0; i < t.size(); i += 3) {
    const Vec2 a = p[static_cast<std::size_t>(t[i])], b = p[static_cast<std::size_t>(t[i + 1])],
               c = p[static_cast<std::size_t>(t[i + 2])];
    const double s = 0.5 * (b - a).cross(c - a);
    EXPECT_GE(s, 0.0) << "triangle " << i / 3 << " is clockwise";
    sum += s;
  }
  return sum;
}

TEST(SimMesh, TriangulatesConcaveAndFlatVertexOutlines) {
  const std::vector<std::vector<Vec2>> shapes{
      {{0, 0}, {0.08, 0}, {0.08, 0.03}, {0.03, 0.03}, {0.03, 0.07}, {0, 0.07}},  // L
      {{0, 0}, {0.02, 0}, {0.04, 0}, {0.04, 0.04}, {0, 0.04}},                   // flat vertex
      {{0, 0},
       {0.05, 0},
       {0.05, 0.05},
       {0.04, 0.05},
       {0.04, 0.01},
       {0.01, 0.01},
       {0.01, 0.05},
       {0, 0.05}},  // U
  };
  for (const auto& s : shapes) {
    const auto t = triangulate(s);
    EXPECT_EQ(t.size() % 3, 0u);
    EXPECT_NEAR(triangle_area(s, t), signed_area(s), 1e-15);
  }
}

TEST(SimMesh, ExtrusionIsClosedWithOutwardNormals) {
  const std::vector<Vec2> ell{{0, 0},       {0.08, 0},    {0.08, 0.03},
                              {0.03, 0.03}, {0.03, 0.07}, {0, 0.07}};
  const double h = 0.025;
  const Mesh m = extrude(ell, h);
  // Divergence theorem: sum over faces of (centroid . normal) * area / 3 = volume, positive only
  // if every normal points out.
  double volume = 0.0;
  for (std::size_t i = 0; i < m.indices.size(); i += 3) {
    auto v = [&](std::size_t k) {
      const std::size_t j = 3 * static_cast<std::size_t>(m.indices[i + k]);
      return std::array<double, 3>{m.vertices[j], m.vertices[j + 1], m.vertices[j + 2]};
    };
    const auto a = v(0), b = v(1), c = v(2);
    // a . (b x c) / 6 is the signed volume of the tetrahedron with the origin.
    volume += (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0]) +
               a[2] * (b[0] * c[1] - b[1] * c[0])) /
              6.0;
  }
  EXPECT_NEAR(volume, signed_area(ell) * h, 1e-15);
  // Every edge is shared by exactly two triangles, once in each direction: closed and oriented.
  std::vector<std::pair<dTriIndex, dTriIndex>> edges;
  for (std::size_t i = 0; i < m.indices.size(); i += 3)
    for (int k = 0; k < 3; ++k) edges.emplace_back(m.indices[i + k], m.indices[i + (k + 1) % 3]);
  for (const auto& [a, b] : edges) {
    int forward = 0, backward = 0;
    for (const auto& [c, d] : edges) {
      forward += (c == a && d == b);
      backward += (c == b && d == a);
    }
    EXPECT_EQ(forward, 1);
    EXPECT_EQ(backward, 1);
  }
}

}  // namespace
}  // namespace contourd::sim
