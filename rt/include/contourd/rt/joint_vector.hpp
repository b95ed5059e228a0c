#pragma once
/// @file
/// The joint vocabulary every layer shares: one most-joints bound and a fixed-size joint vector,
/// so joint values pass between drivers, tracker and daemon by assignment, and the real-time
/// path never allocates.

#include <array>
#include <cstddef>

namespace contourd::rt {

/// Most joints an arm may have.
inline constexpr std::size_t kMaxJoints = 8;

/// Fixed-size storage for one value per joint.
using JointArray = std::array<double, kMaxJoints>;

/// Joint positions (rad) or any per-joint quantity; `n` entries of `v` are used.
struct JointVector {
  JointArray v{};
  std::size_t n = 0;

  constexpr double& operator[](std::size_t i) noexcept { return v[i]; }
  constexpr double operator[](std::size_t i) const noexcept { return v[i]; }
  [[nodiscard]] constexpr std::size_t size() const noexcept { return n; }
};

}  // namespace contourd::rt
