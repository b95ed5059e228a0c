// Fuzz target: the simulator's part files (parse_part: outline JSON, units, pose, height).
// Invariants: the reader accepts or throws std::invalid_argument naming the source; an accepted
// part has at least 3 finite vertices inside the reachable table, a positive height, and an
// outline that is its local outline placed by its pose.

#include <cmath>
#include <stdexcept>
#include <string>
#include <string_view>

#include "contourd/part/part.hpp"
#include "fuzz_target.hpp"

namespace part = contourd::sim;

CONTOURD_FUZZ_TARGET(part_file) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  part::Part p;
  try {
    p = part::parse_part(text, "fuzz.json");
  } catch (const std::invalid_argument& e) {
    CONTOURD_FUZZ_CHECK(std::string_view(e.what()).substr(0, 9) == "fuzz.json");
    return 0;
  }
  ++contourd_fuzz_stats().parts_accepted;
  CONTOURD_FUZZ_CHECK(p.outline_m.size() >= 3);
  CONTOURD_FUZZ_CHECK(p.outline_m.size() == p.local_outline_m.size());
  CONTOURD_FUZZ_CHECK(std::isfinite(p.height_m) && p.height_m > 0.0);
  const double c = std::cos(p.pose_theta_rad), s = std::sin(p.pose_theta_rad);
  for (std::size_t i = 0; i < p.outline_m.size(); ++i) {
    const auto& w = p.outline_m[i];
    const auto& l = p.local_outline_m[i];
    CONTOURD_FUZZ_CHECK(std::isfinite(w.x) && std::isfinite(w.y));
    CONTOURD_FUZZ_CHECK(std::abs(w.x) <= part::kReachableHalfWidthM + 1e-12);
    CONTOURD_FUZZ_CHECK(std::abs(w.y) <= part::kReachableHalfWidthM + 1e-12);
    const double px = p.pose_xy_m.x + c * l.x - s * l.y;
    const double py = p.pose_xy_m.y + s * l.x + c * l.y;
    CONTOURD_FUZZ_CHECK(std::abs(px - w.x) < 1e-9 && std::abs(py - w.y) < 1e-9);
  }
  return 0;
}
