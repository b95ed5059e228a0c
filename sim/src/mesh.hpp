#pragma once
// Extruded polygon meshes for ODE trimeshes (internal to contourd::sim).

#include <ode/ode.h>

#include <span>
#include <vector>

#include "contourd/tracker/types.hpp"

namespace contourd::sim {

/// A triangle mesh: xyz per vertex, three indices per triangle, counter-clockwise seen from
/// outside (outward normals).
struct Mesh {
  std::vector<double> vertices;
  std::vector<dTriIndex> indices;
};

/// Triangulates a simple counter-clockwise polygon (concave allowed) by ear clipping.
/// Returns index triples into `polygon`. @throws std::invalid_argument if it is not simple.
std::vector<int> triangulate(std::span<const tracker::Vec2> polygon);

/// The polygon (counter-clockwise) extruded from z = 0 to z = height_m: side walls plus caps.
Mesh extrude(std::span<const tracker::Vec2> polygon, double height_m);

}  // namespace contourd::sim
