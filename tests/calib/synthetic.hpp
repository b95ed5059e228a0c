#pragma once
// Synthetic calibration readings from a "true" arm that differs from the nominal one: for each
// contact point on a disc and each load, the encoder angles that put the true arm's deflected
// tip there (the true arm's inverse kinematics, then its compliance), with encoder and force
// noise added. The fits only ever see the nominal arm and these readings.

#include <cmath>
#include <numbers>
#include <random>
#include <stdexcept>
#include <vector>

#include "contourd/calib/readings.hpp"
#include "contourd/tracker/kinematics.hpp"

namespace contourd::calib::test {

struct Disc {
  Vec2 centre_m;
  double radius_m = 0.012;
};

/// A counter-clockwise polygon close to the circle (facets 0.1 um off it).
inline std::vector<Vec2> disc_outline(const Disc& d, int sides = 720) {
  std::vector<Vec2> pts;
  for (int i = 0; i < sides; ++i) {
    const double a = 2.0 * std::numbers::pi * i / sides;
    pts.push_back(d.centre_m + Vec2{std::cos(a), std::sin(a)} * d.radius_m);
  }
  return pts;
}

inline std::vector<Disc> plate_discs(double radius_m = 0.012) {
  return {{{0.095, 0.095}, radius_m},
          {{-0.095, 0.095}, radius_m},
          {{-0.095, -0.095}, radius_m},
          {{0.095, -0.095}, radius_m}};
}

struct Touches {
  int directions = 8;  // contact normals round each disc
  std::vector<double> forces_n{1.0, 3.0, 5.0, 8.0};
  double height_m = 0.010;  // tip centre above the table
  double q_noise_rad = 1e-5;
  double f_noise_n = 0.02;
  double friction = 0.1;  // tangential share of the force, alternating sign
  unsigned seed = 7;
  /// Per joint, half the true dead band (backlash): loaded, the link rests that much further
  /// on the side its torque turns it to. Empty: none.
  std::vector<double> half_band_rad;
};

/// Where the dead bands put the tip loaded by `force` (on the probe): each joint's half band
/// along its lever, on the side of its torque.
inline Vec2 dead_band_offset(const tracker::Kinematics& kin, const JointVector& q, Vec2 force,
                             const std::vector<double>& half_band_rad) {
  double jac[3][tracker::kMaxJoints];
  kin.position_jacobian(q, jac);
  Vec2 out;
  for (std::size_t k = 0; k < half_band_rad.size() && k < q.n; ++k) {
    const Vec2 lever{jac[0][k], jac[1][k]};
    const double torque = lever.dot(force);
    if (torque != 0.0) out += lever * (torque > 0.0 ? half_band_rad[k] : -half_band_rad[k]);
  }
  return out;
}

/// One group: `truth` touching solid `solid` at `edge_m` (a point of its outline, outward normal
/// `normal`) loaded to each of t.forces_n.
inline ContactGroup touch_at(const tracker::Kinematics& kin, std::size_t solid, Vec2 edge_m,
                             Vec2 normal, int turn, const Touches& t, std::mt19937& rng) {
  std::normal_distribution<double> gauss(0.0, 1.0);
  const Vec2 rest = edge_m + normal * kin.spec().tip_radius_m;
  ContactGroup g;
  g.solid = solid;
  JointVector q = kin.spec().home_rad;
  for (std::size_t k = 0; k < t.forces_n.size(); ++k) {
    const double f = t.forces_n[k];
    const double side = (turn + static_cast<int>(k)) % 2 == 0 ? 1.0 : -1.0;
    const Vec2 force = normal * f + normal.perp_ccw() * (side * t.friction * f);
    // The joints whose deflected tip is at the contact: fixed point of q = IK(P - C(q) F).
    for (int it = 0; it < 6; ++it) {
      const Vec2 target =
          rest - kin.compliance_xy(q) * force - dead_band_offset(kin, q, force, t.half_band_rad);
      JointVector next;
      if (!kin.inverse({target.x, target.y, t.height_m}, q, next)) {
        throw std::runtime_error("synthetic readings: a contact is out of reach");
      }
      q = next;
    }
    Reading r;
    r.q_rad = q;
    for (std::size_t j = 0; j < q.n; ++j) r.q_rad[j] += t.q_noise_rad * gauss(rng);
    r.f_n = force + Vec2{gauss(rng), gauss(rng)} * t.f_noise_n;
    g.readings.push_back(r);
  }
  return g;
}

/// Readings of `truth` touching `discs` (group.solid = index into discs).
inline std::vector<ContactGroup> make_readings(const ArmSpec& truth, const std::vector<Disc>& discs,
                                               const Touches& t = {}) {
  const tracker::Kinematics kin(truth);
  std::mt19937 rng(t.seed);
  std::vector<ContactGroup> groups;
  for (std::size_t s = 0; s < discs.size(); ++s) {
    for (int d = 0; d < t.directions; ++d) {
      const double a = 2.0 * std::numbers::pi * (d + 0.25) / t.directions;
      const Vec2 normal{std::cos(a), std::sin(a)};
      groups.push_back(
          touch_at(kin, s, discs[s].centre_m + normal * discs[s].radius_m, normal, d, t, rng));
    }
  }
  return groups;
}

/// The nominal arm with every kind of deviation a cell has (numbers unrelated to any cell file).
inline ArmSpec perturbed_truth(const ArmSpec& nominal) {
  ArmSpec a = nominal;
  const double scale[] = {1.22, 0.8, 0.87, 1.15, 0.9, 1.0, 1.0, 1.0};
  const double zero_deg[] = {0.07, -0.05, 0.09, -0.06, 0.03, 0.0, 0.0, 0.0};
  const Vec3 origin_mm[] = {{0.25, -0.2, 0.3},
                            {-0.2, 0.15, 0.1},
                            {0.3, -0.1, -0.25},
                            {-0.15, 0.2, 0.2},
                            {0.1, -0.1, 0.15},
                            {},
                            {},
                            {}};
  for (std::size_t j = 0; j < a.joints.size(); ++j) {
    a.joints[j].stiffness_nm_per_rad *= scale[j];
    a.joints[j].zero_offset_rad = zero_deg[j] * std::numbers::pi / 180.0;
    a.joints[j].origin_xyz_m = a.joints[j].origin_xyz_m + origin_mm[j] * 1e-3;
  }
  a.probe_stiffness_n_per_m *= 0.9;
  a.tool_offset_m = a.tool_offset_m + Vec3{0.06, -0.07, 0.0} * 1e-3;
  a.tip_radius_m += 0.015e-3;
  return a;
}

}  // namespace contourd::calib::test
