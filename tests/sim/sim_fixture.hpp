#pragma once
// Helpers shared by the simulator's tests: a cell with a sample part, activation, moves.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <memory>
#include <string>

#include "contourd/part/part.hpp"
#include "contourd/sim/sim.hpp"
#include "contourd/tracker/kinematics.hpp"

namespace contourd::sim::testing {

inline const std::filesystem::path kParts = CONTOURD_PARTS_DIR;

inline Part sample_part(const std::string& name) { return load_part(kParts / (name + ".json")); }

/// Options for square-60 with the sensor's noise, bias and quantisation off.
inline SimOptions quiet_options(const std::string& part = "square-60") {
  SimOptions o;
  o.part = sample_part(part);
  o.force_noise_sigma_n = 0.0;
  o.torque_noise_sigma_nm = 0.0;
  o.force_quantum_n = 0.0;
  o.torque_quantum_nm = 0.0;
  o.force_bias_xy_n = {};
  return o;
}

inline void activate(SimBackend& sim) {
  ASSERT_FALSE(sim.arm().configure());
  ASSERT_FALSE(sim.arm().activate());
  ASSERT_FALSE(sim.force_sensor().configure());
  ASSERT_FALSE(sim.force_sensor().activate());
}

inline drivers::JointCommand command(const tracker::JointVector& q) {
  drivers::JointCommand c;
  c.count = q.n;
  for (std::size_t i = 0; i < q.n; ++i) c.position_rad[i] = q[i];
  return c;
}

/// Holds set-point q for `seconds` of simulated time in 1 ms ticks.
inline void hold(SimBackend& sim, const tracker::JointVector& q, double seconds) {
  const auto cmd = command(q);
  const int ticks = static_cast<int>(std::lround(seconds / 0.001));
  for (int i = 0; i < ticks; ++i) {
    (void)sim.arm().write(cmd);
    sim.advance(0.001);
  }
}

/// Joint set-points that put the (undeflected) tip centre at p, probe vertical.
inline tracker::JointVector ik(const tracker::Kinematics& kin, const tracker::Vec3& p,
                               const tracker::JointVector& seed) {
  tracker::JointVector q;
  EXPECT_TRUE(kin.inverse(p, seed, q)) << "IK failed for " << p.x << ", " << p.y << ", " << p.z;
  return q;
}

/// Moves the tip set-point along a straight line to `to` at `speed_m_s` (IK every 1 ms tick),
/// then holds it for `settle_s`. Returns the last set-point.
inline tracker::JointVector move_line(SimBackend& sim, const tracker::Kinematics& kin,
                                      tracker::JointVector q, const tracker::Vec3& from,
                                      const tracker::Vec3& to, double speed_m_s, double settle_s) {
  const tracker::Vec3 d = to - from;
  const int ticks = std::max(1, static_cast<int>(std::ceil(d.norm() / (speed_m_s * 0.001))));
  for (int i = 1; i <= ticks; ++i) {
    q = ik(kin, from + d * (static_cast<double>(i) / ticks), q);
    (void)sim.arm().write(command(q));
    sim.advance(0.001);
  }
  hold(sim, q, settle_s);
  return q;
}

inline tracker::JointVector measured(SimBackend& sim) {
  drivers::JointState s;
  EXPECT_TRUE(sim.arm().read(s));
  tracker::JointVector q;
  q.n = s.count;
  for (std::size_t i = 0; i < s.count; ++i) q[i] = s.position_rad[i];
  return q;
}

}  // namespace contourd::sim::testing
