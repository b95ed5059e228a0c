#pragma once
// Private to the replay planner: the arm's rigid-body inertia and link modes from its spec, the
// input shapers tuned to those modes, and the joints' elastic deflection under acceleration.
// Off the real-time thread (plan_replay()): these allocate.

#include <array>
#include <cstddef>
#include <vector>

#include "contourd/tracker/arm_spec.hpp"
#include "contourd/tracker/replay.hpp"

namespace contourd::tracker::replay_detail {

/// One lightly damped mode of the links on their motor springs.
struct LinkMode {
  double frequency_hz = 0.0;  ///< undamped natural frequency
  double damping_ratio = 0.0;
};

/// The joint-space inertia M(q), row-major n x n (n = joints), kg m^2: each link's mass at its
/// centre of mass and its inertia (diagonal in the link frame), the motors held.
std::vector<double> mass_matrix(const ArmSpec& arm, const JointVector& q_rad);

/// The modes of M(q) ddx + C dx + K x = 0 (K, C the joints' spring stiffness and damping),
/// lowest first. Damping ratios by projecting C on each undamped mode shape.
std::vector<LinkMode> link_modes(const ArmSpec& arm, const JointVector& q_rad);

/// A sequence of impulses whose convolution with a command cancels the residual vibration of
/// the modes it is tuned to; amplitudes sum to 1.
struct Shaper {
  static constexpr std::size_t kMaxImpulses = 9;
  std::array<double, kMaxImpulses> t_s{};
  std::array<double, kMaxImpulses> amplitude{1.0};
  std::size_t count = 1;  ///< identity: one impulse of 1 at 0
  [[nodiscard]] double duration_s() const noexcept { return t_s[count - 1]; }
};

/// ZV (2 impulses, half a damped period long) or ZVD (3, a whole period) for one mode;
/// kNone gives the identity.
Shaper make_shaper(ShaperKind kind, const LinkMode& mode);
/// The convolution of two shapers (each mode's shaper in cascade), impulses in time order.
/// @throws std::invalid_argument (fail()) when it would hold more than kMaxImpulses.
Shaper convolve(const Shaper& a, const Shaper& b);
/// Residual vibration of a mode after the shaped impulse, as a share of the unshaped one's.
double residual_vibration(const Shaper& s, const LinkMode& mode);

/// The motor-side offset that bends the springs by what the links' inertia needs at
/// acceleration `qdd`: K^-1 M(q) qdd, rad per joint (gravity is the controller's).
JointVector elastic_deflection(const ArmSpec& arm, const JointVector& q_rad,
                               const JointVector& qdd_rad_s2);

}  // namespace contourd::tracker::replay_detail
