// Fuzz target: the URDF reader (parse_urdf: urdfdom and TinyXML underneath, the chain checks
// and the <contourd> extras on top). Invariants: the reader accepts or throws
// std::invalid_argument; an accepted arm has 1..kMaxJoints joints with finite limits in order
// and a finite tool offset.

#include <cmath>
#include <stdexcept>
#include <string_view>

#include "contourd/tracker/arm_model.hpp"
#include "fuzz_target.hpp"

CONTOURD_FUZZ_TARGET(urdf) {
  const std::string_view xml(reinterpret_cast<const char*>(data), size);
  contourd::tracker::ArmSpec arm;
  try {
    arm = contourd::tracker::parse_urdf(xml);
  } catch (const std::invalid_argument&) {
    return 0;
  }
  ++contourd_fuzz_stats().urdf_accepted;
  CONTOURD_FUZZ_CHECK(!arm.joints.empty() && arm.joints.size() <= contourd::tracker::kMaxJoints);
  for (const auto& j : arm.joints) {
    CONTOURD_FUZZ_CHECK(std::isfinite(j.lower_rad) && std::isfinite(j.upper_rad));
    CONTOURD_FUZZ_CHECK(j.lower_rad <= j.upper_rad);
  }
  CONTOURD_FUZZ_CHECK(std::isfinite(arm.tool_offset_m.x) && std::isfinite(arm.tool_offset_m.y) &&
                      std::isfinite(arm.tool_offset_m.z));
  return 0;
}
