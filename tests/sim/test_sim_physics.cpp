// Physics sanity of the ODE cell: the arm agrees with the kinematics of the same ArmSpec, a
// static push reads the contact spring force and deflects the tip by C(q) F, the sensor's bias
// and noise are as configured, friction tilts the force by atan(mu), and the defaults shrink an
// uncompensated outline as the issue requires.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <numbers>
#include <vector>

#include "sim_fixture.hpp"

namespace contourd::sim {
namespace {

using namespace contourd::sim::testing;
using tracker::JointVector;
using tracker::Kinematics;
using tracker::Mat2;

constexpr double kTraceZ_m = 0.010;

TEST(SimPhysics, TipFollowsTheKinematicsOfTheSameArmSpec) {
  SimOptions o = quiet_options();
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  // Free space, no load: once the ringing of the move has died out, tip == FK(q).
  for (const Vec3 p : {Vec3{-0.1, -0.1, 0.05}, Vec3{0.1, 0.12, 0.03}, Vec3{0.0, -0.13, 0.02}}) {
    const JointVector q = ik(kin, p, measured(*sim));
    hold(*sim, q, 3.0);
    const Vec3 tip = sim->true_tip_position_m();
    EXPECT_NEAR(tip.x, p.x, 1e-6);
    EXPECT_NEAR(tip.y, p.y, 1e-6);
    EXPECT_NEAR(tip.z, p.z, 1e-6);
    const JointVector link = sim->link_angles_rad();
    const JointVector motor = measured(*sim);
    for (std::size_t i = 0; i < q.n; ++i) {
      EXPECT_NEAR(motor[i], q[i], 1e-12) << "joint " << i;
      EXPECT_NEAR(link[i], q[i], 1e-6) << "joint " << i;
    }
  }
}

TEST(SimPhysics, TheArmIsBuiltFromTheArmSpecItIsGiven) {
  // The same arm standing on the other side of the table, turned round: the cell must follow the
  // spec (base pose, joints), not a geometry of its own.
  SimOptions o = quiet_options();
  o.arm.base_xyz_m = {0.35, 0.02, 0.0};
  o.arm.base_yaw_rad = std::numbers::pi;
  o.initial_q_rad = o.arm.home_rad;
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  const Vec3 home = kin.tip_position(o.arm.home_rad);
  EXPECT_NEAR(sim->true_tip_position_m().x, home.x, 1e-9);
  EXPECT_NEAR(sim->true_tip_position_m().y, home.y, 1e-9);
  EXPECT_NEAR(sim->true_tip_position_m().z, home.z, 1e-9);
  const Vec3 p{0.08, -0.05, 0.04};
  hold(*sim, ik(kin, p, measured(*sim)), 3.0);
  EXPECT_NEAR(sim->true_tip_position_m().x, p.x, 1e-6);
  EXPECT_NEAR(sim->true_tip_position_m().y, p.y, 1e-6);
  EXPECT_NEAR(sim->true_tip_position_m().z, p.z, 1e-6);
}

TEST(SimPhysics, AConcaveCornerPushesBackFromBothWalls) {
  // l-bracket: the inner corner is vertex 3, (30, 30) mm in the part frame; the notch is the
  // quadrant x > 30, y > 30 there. Push into the corner along the bisector.
  SimOptions o = quiet_options("l-bracket");
  o.friction_mu = 0.0;
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  const Part part = sim->true_part();
  const Vec2 corner = part.outline_m[3];
  const double th = part.pose_theta_rad;
  const Vec2 bisector_out = Vec2{1.0, 1.0}.normalized().rotated(th);  // out of the part
  const double r = o.arm.tip_radius_m;
  const Vec2 start = corner + bisector_out * (r * std::sqrt(2.0) + 0.004);
  JointVector q = measured(*sim);
  q = move_line(*sim, kin, q, kin.tip_position(q), {start.x, start.y, 0.06}, 0.2, 0.0);
  q = move_line(*sim, kin, q, {start.x, start.y, 0.06}, {start.x, start.y, kTraceZ_m}, 0.1, 0.5);
  const Vec2 in = corner + bisector_out * (r * std::sqrt(2.0) - 0.001);
  q = move_line(*sim, kin, q, {start.x, start.y, kTraceZ_m}, {in.x, in.y, kTraceZ_m}, 0.01, 1.0);
  EXPECT_EQ(sim->contact_count(), 2);
  const Vec2 f = sim->true_table_force_n().xy();
  EXPECT_GT(f.norm(), 1.0);
  // Both walls push back: the force on the part lies inside the cone of the two inward normals
  // (not on the bisector: the arm is softer radially than tangentially, so the corner's two
  // springs share the load unevenly).
  const Vec2 wall_a_out = Vec2{0.0, 1.0}.rotated(th), wall_b_out = Vec2{1.0, 0.0}.rotated(th);
  EXPECT_GT(f.dot(wall_a_out * -1.0), 0.3 * f.norm());
  EXPECT_GT(f.dot(wall_b_out * -1.0), 0.3 * f.norm());
}

TEST(SimPhysics, RoundingAConvexEdgeKeepsContactAndTurnsTheForce) {
  // Drive the set-point round the top-right corner of square-60 on an arc 0.6 mm inside the
  // tip's contact circle, at 10 mm/s: the tip must stay in contact all the way and the force
  // turn smoothly from the right wall's normal to the top wall's.
  SimOptions o = quiet_options();
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  const Vec2 corner{0.03, 0.03};
  const double radius_m = o.arm.tip_radius_m - 0.0006;
  const double speed_m_s = 0.010;
  auto on_arc = [&](double a) {
    return Vec3{corner.x + radius_m * std::cos(a), corner.y + radius_m * std::sin(a), kTraceZ_m};
  };
  // Start below the arc on the right wall, pressed in.
  const Vec3 start{corner.x + radius_m, corner.y - 0.005, kTraceZ_m};
  JointVector q = measured(*sim);
  q = move_line(*sim, kin, q, kin.tip_position(q), {start.x + 0.004, start.y, 0.06}, 0.2, 0.0);
  q = move_line(*sim, kin, q, {start.x + 0.004, start.y, 0.06},
                {start.x + 0.004, start.y, kTraceZ_m}, 0.1, 0.3);
  q = move_line(*sim, kin, q, {start.x + 0.004, start.y, kTraceZ_m}, start, 0.01, 0.3);
  q = move_line(*sim, kin, q, start, on_arc(-0.0), speed_m_s, 0.0);
  const int ticks = static_cast<int>(radius_m * std::numbers::pi / 2 / (speed_m_s * 0.001));
  int lost = 0;
  double last_angle = -1.0, max_step_rad = 0.0;
  for (int i = 0; i <= ticks; ++i) {
    const double a = std::numbers::pi / 2 * i / ticks;
    q = ik(kin, on_arc(a), q);
    (void)sim->arm().write(command(q));
    sim->advance(0.001);
    lost += sim->contact_count() == 0;
    const Vec2 f = sim->true_table_force_n().xy() * -1.0;  // on the probe: out of the part
    const double angle = std::atan2(f.y, f.x);
    if (last_angle >= -0.5) max_step_rad = std::max(max_step_rad, std::abs(angle - last_angle));
    last_angle = angle;
  }
  EXPECT_EQ(lost, 0);
  // The force turned from the right wall's normal (0) toward the top wall's (pi/2); the tip lags
  // the set-point (the arm is softer along x), so it ends part-way round the edge.
  EXPECT_GT(last_angle, 0.7);
  EXPECT_LT(max_step_rad, 0.05);  // no jumps: about 0.2 mm/s of turn per tick
}

TEST(SimPhysics, ServoRespectsTheVelocityLimit) {
  SimOptions o = quiet_options();
  auto sim = make_sim_backend(o);
  activate(*sim);
  JointVector q = measured(*sim);
  const JointVector start = q;
  q[0] += 0.6;  // base yaw, velocity limit from the spec
  double peak_rad_s = 0.0;
  const auto cmd = command(q);
  for (int i = 0; i < 1000; ++i) {
    (void)sim->arm().write(cmd);
    sim->advance(0.001);
    drivers::JointState s;
    ASSERT_TRUE(sim->arm().read(s));
    peak_rad_s = std::max(peak_rad_s, std::abs(s.velocity_rad_s[0]));
  }
  EXPECT_NEAR(peak_rad_s, o.arm.joints[0].velocity_limit_rad_s, 1e-9);
  EXPECT_NEAR(measured(*sim)[0], start[0] + 0.6, 1e-12);
}

/// Pushes the probe at tracing height into a wall until the table reads about `force_n`.
/// `p_wall` is a point on the wall, `n_in` the unit normal into the part. Returns the measured
/// joints at the end.
JointVector push_wall(SimBackend& sim, const Kinematics& kin, Vec2 p_wall, Vec2 n_in,
                      double force_n, double* got_n = nullptr) {
  const double r = kin.spec().tip_radius_m;
  // Up to a safe height, over to a point outside the wall, down; then press in, correcting
  // the depth with the arm's compliance along n.
  constexpr double kSafeZ_m = 0.060;
  const Vec2 outside = p_wall - n_in * (r + 0.003);
  JointVector q = measured(sim);
  const Vec3 now = kin.tip_position(q);
  q = move_line(sim, kin, q, now, {now.x, now.y, kSafeZ_m}, 0.1, 0.0);
  q = move_line(sim, kin, q, {now.x, now.y, kSafeZ_m}, {outside.x, outside.y, kSafeZ_m}, 0.2, 0.0);
  q = move_line(sim, kin, q, {outside.x, outside.y, kSafeZ_m}, {outside.x, outside.y, kTraceZ_m},
                0.1, 0.8);
  const Mat2 c = kin.compliance_xy(q);
  const double c_nn = n_in.dot(c * n_in);
  double depth_m = force_n * c_nn;
  double f_n = 0.0;
  for (int k = 0; k < 6; ++k) {
    const Vec2 p = p_wall - n_in * (r - depth_m);
    q = ik(kin, {p.x, p.y, kTraceZ_m}, q);
    hold(sim, q, 0.6);
    f_n = sim.true_table_force_n().xy().norm();
    if (std::abs(f_n - force_n) < 0.02) break;
    depth_m += (force_n - f_n) * c_nn;
  }
  if (got_n) *got_n = f_n;
  return measured(sim);
}

TEST(SimPhysics, StaticPushReadsTheContactSpringAndDeflectsTheTipByComplianceTimesForce) {
  SimOptions o = quiet_options();
  // Without friction: with it, the contact also holds the tip in z and along the wall wherever
  // it stuck, and the deflection depends on the path taken (as on a real arm).
  o.friction_mu = 0.0;
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  struct Case {
    Vec2 p_wall, n_in;
  };
  // Right wall (pushing toward the base: radial), top wall (tangential).
  for (const Case& c : {Case{{0.03, 0.0}, {-1, 0}}, Case{{0.0, 0.03}, {0, -1}}}) {
    double f_n = 0.0;
    const JointVector q = push_wall(*sim, kin, c.p_wall, c.n_in, 3.0, &f_n);
    ASSERT_NEAR(f_n, 3.0, 0.05);
    // 1. The table reads the contact spring: k * depth, along the push (force on the part is
    //    along n_in). Tolerance 1 %: the spring is exact at rest, the rest is friction in z.
    const Vec3 f = sim->true_table_force_n();
    const double spring_n = o.contact_stiffness_n_per_m * sim->contact_depth_m();
    EXPECT_EQ(sim->contact_count(), 1);
    EXPECT_NEAR(f.xy().dot(c.n_in), spring_n, 0.01 * spring_n);
    EXPECT_NEAR(f.xy().cross(c.n_in), 0.0, 1e-6);
    EXPECT_NEAR(f.z, 0.0, 1e-6);
    drivers::ForceReading r;
    ASSERT_TRUE(sim->force_sensor().read(r));
    EXPECT_NEAR(r.fx_n, f.x, 1e-4);  // quiet sensor: no bias, noise or quantisation (the
                                     // sample is up to 1 ms older than f)
    EXPECT_NEAR(r.fy_n, f.y, 1e-4);
    // 2. The tip is deflected from FK(encoders) by C(q) F_probe (F_probe = -F_table).
    //    Tolerance 2 % of the deflection: C is linear, the arm's geometry moves a little.
    const Vec3 tip = sim->true_tip_position_m();
    const Vec3 fk = kin.tip_position(q);
    const Vec2 deflection{tip.x - fk.x, tip.y - fk.y};
    const Vec2 predicted = kin.compliance_xy(q) * (f.xy() * -1.0);
    std::printf("push n=(%g,%g): |F| %.3f N, deflection %.1f %.1f um, C F %.1f %.1f um\n", c.n_in.x,
                c.n_in.y, f.xy().norm(), deflection.x * 1e6, deflection.y * 1e6, predicted.x * 1e6,
                predicted.y * 1e6);
    EXPECT_NEAR(deflection.x, predicted.x, 0.02 * predicted.norm());
    EXPECT_NEAR(deflection.y, predicted.y, 0.02 * predicted.norm());
  }
}

TEST(SimPhysics, DefaultsShrinkAnUncompensatedSquareByAtLeastAHalfMillimetreMoreRadially) {
  // Issue item 4: default arm, 3 N contact, walls of square-60. Raw contact point =
  // FK(encoders) + r_tip n_in (what a tracker without compliance compensation records).
  SimOptions o = quiet_options();
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  const Part part = sim->true_part();
  const double r = o.arm.tip_radius_m;
  double sum_x = 0.0, sum_y = 0.0, sum_comp = 0.0;
  int n_x = 0, n_y = 0;
  struct Case {
    Vec2 p_wall, n_in;
  };
  std::vector<Case> cases;
  for (double s : {-0.02, 0.0, 0.02}) {
    cases.push_back({{0.03, s}, {-1, 0}});
    cases.push_back({{-0.03, s}, {1, 0}});
    cases.push_back({{s, 0.03}, {0, -1}});
    cases.push_back({{s, -0.03}, {0, 1}});
  }
  for (const Case& c : cases) {
    double f_n = 0.0;
    const JointVector q = push_wall(*sim, kin, c.p_wall, c.n_in, 3.0, &f_n);
    ASSERT_NEAR(f_n, 3.0, 0.05) << "wall point " << c.p_wall.x << ", " << c.p_wall.y << " tip "
                                << sim->true_tip_position_m().x << ", "
                                << sim->true_tip_position_m().y << ", "
                                << sim->true_tip_position_m().z;
    const Vec3 fk = kin.tip_position(q);
    const Vec2 raw = fk.xy() + c.n_in * r;
    const double shrink_m = -signed_distance(part.outline_m, raw);
    // Compensated: + C(q) F_probe.
    const Vec2 f_probe = sim->true_table_force_n().xy() * -1.0;
    const Vec2 comp = raw + kin.compliance_xy(q) * f_probe;
    sum_comp += std::abs(signed_distance(part.outline_m, comp));
    (c.n_in.x != 0.0 ? sum_x : sum_y) += shrink_m;
    (c.n_in.x != 0.0 ? n_x : n_y) += 1;
  }
  const double mean_x = sum_x / n_x, mean_y = sum_y / n_y;
  const double mean = (sum_x + sum_y) / (n_x + n_y);
  std::printf(
      "uncompensated shrink at 3 N: mean %.3f mm, x walls (radial) %.3f mm, y walls %.3f mm; "
      "compensated mean |error| %.4f mm\n",
      mean * 1e3, mean_x * 1e3, mean_y * 1e3, sum_comp / (n_x + n_y) * 1e3);
  EXPECT_GE(mean, 0.0006);
  EXPECT_GT(mean_x, mean_y);
  // Compensation with the model's C(q) recovers the wall to within the contact penetration and
  // the geometric nonlinearity: 0.05 mm.
  EXPECT_LT(sum_comp / (n_x + n_y), 0.00005);
}

TEST(SimPhysics, SensorBiasNoiseRateAndQuantisationAreAsConfigured) {
  SimOptions o;
  o.part = sample_part("square-60");
  o.seed = 42;
  auto sim = make_sim_backend(o);
  activate(*sim);
  const double weight_n = o.part_density_kg_m3 * 0.06 * 0.06 * 0.025 * o.gravity_m_s2;
  double sx = 0, sy = 0, sz = 0, sxx = 0, syy = 0;
  int n = 0;
  std::uint64_t last_seq = 0;
  bool quantised = true;
  const double seconds = 4.0;
  sim->advance(0.002);  // the first sample
  for (int i = 0; i < static_cast<int>(seconds * 1000); ++i) {
    sim->advance(0.001);
    drivers::ForceReading r;
    ASSERT_TRUE(sim->force_sensor().read(r));
    if (r.seq == last_seq) continue;
    last_seq = r.seq;
    ++n;
    sx += r.fx_n;
    sy += r.fy_n;
    sz += r.fz_n;
    sxx += r.fx_n * r.fx_n;
    syy += r.fy_n * r.fy_n;
    for (double v : {r.fx_n, r.fy_n, r.fz_n})
      quantised = quantised && std::abs(v / 0.01 - std::round(v / 0.01)) < 1e-6;
  }
  EXPECT_NEAR(n, seconds * o.force_rate_hz, 1);
  const double mx = sx / n, my = sy / n, mz = sz / n;
  const double sdx = std::sqrt(sxx / n - mx * mx), sdy = std::sqrt(syy / n - my * my);
  // Means within 5 standard errors; sigma within 8 % (2000 samples: 1.6 % standard error, plus
  // the quantisation's 0.01/sqrt(12) N in quadrature).
  const double se = o.force_noise_sigma_n / std::sqrt(n);
  EXPECT_NEAR(mx, o.force_bias_xy_n.x, 5 * se);
  EXPECT_NEAR(my, o.force_bias_xy_n.y, 5 * se);
  EXPECT_NEAR(mz, -weight_n, 5 * se);
  EXPECT_NEAR(sdx, 0.05, 0.004);
  EXPECT_NEAR(sdy, 0.05, 0.004);
  EXPECT_TRUE(quantised);
}

TEST(SimPhysics, LowPassReducesTheNoiseAsAFirstOrderFilter) {
  SimOptions o;
  o.part = sample_part("square-60");
  o.force_quantum_n = 0.0;
  o.force_lowpass_hz = 25.0;
  auto sim = make_sim_backend(o);
  activate(*sim);
  double s = 0, ss = 0;
  int n = 0;
  std::uint64_t last = 0;
  sim->advance(0.002);  // the first sample
  for (int i = 0; i < 8000; ++i) {
    sim->advance(0.001);
    drivers::ForceReading r;
    ASSERT_TRUE(sim->force_sensor().read(r));
    if (r.seq == last || i < 200) continue;
    last = r.seq;
    ++n;
    s += r.fx_n;
    ss += r.fx_n * r.fx_n;
  }
  const double sd = std::sqrt(ss / n - (s / n) * (s / n));
  const double a = 1.0 - std::exp(-2.0 * std::numbers::pi * 25.0 / 500.0);
  const double expected = 0.05 * std::sqrt(a / (2.0 - a));
  EXPECT_NEAR(sd, expected, 0.15 * expected);
}

TEST(SimPhysics, FrictionTiltsTheForceByAtanMuWhenSliding) {
  for (const double mu : {0.3, 0.6}) {
    SimOptions o = quiet_options();
    o.friction_mu = mu;
    auto sim = make_sim_backend(o);
    activate(*sim);
    const Kinematics kin(o.arm);
    // Press on the right wall at y = -15 mm, then slide along +y at 10 mm/s.
    JointVector q = push_wall(*sim, kin, {0.03, -0.015}, {-1, 0}, 3.0);
    const Vec3 start = kin.tip_position(q);
    const double speed_m_s = 0.010;
    double sum_ratio = 0.0;
    int n = 0;
    for (int i = 0; i < 3000; ++i) {
      const Vec3 p{start.x, start.y + speed_m_s * 0.001 * i, start.z};
      q = ik(kin, p, q);
      (void)sim->arm().write(command(q));
      sim->advance(0.001);
      if (i >= 1000) {  // past the start of sliding
        const Vec3 f = sim->true_table_force_n();
        // The part is dragged along +y by the probe: F_table = (-N, +mu N).
        sum_ratio += f.y / -f.x;
        ++n;
      }
    }
    const double tilt_rad = std::atan(sum_ratio / n);
    std::printf("mu %.1f: force tilt %.2f deg (atan mu = %.2f deg)\n", mu,
                tilt_rad * 180 / std::numbers::pi, std::atan(mu) * 180 / std::numbers::pi);
    EXPECT_NEAR(tilt_rad, std::atan(mu), 1.0 * std::numbers::pi / 180.0);
  }
}

}  // namespace
}  // namespace contourd::sim
