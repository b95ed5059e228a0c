// The calibration plate in the ODE cell: every solid of a part is a collision geometry that the
// tip touches and whose force the table reads, clamped or as one unclamped body, placed, moved
// and removed while the cell runs; and the default arm reaches all round every feature.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <numbers>
#include <vector>

#include "contourd/tracker/arm_model.hpp"
#include "contourd/tracker/params.hpp"
#include "malloc_counter.hpp"
#include "sim_fixture.hpp"

namespace contourd::sim {
namespace {

using namespace contourd::sim::testing;
using drivers::ForceReading;
using drivers::JointState;
using tracker::JointVector;
using tracker::Kinematics;

const tracker::TrackerParams kParams{};

/// The tip-centre loop `offset_m` outside a convex counter-clockwise polygon (edges moved out
/// along their normals, corners rounded), sampled about every `spacing_m`.
std::vector<Vec2> offset_loop(const std::vector<Vec2>& poly, double offset_m, double spacing_m) {
  std::vector<Vec2> out;
  const std::size_t n = poly.size();
  for (std::size_t i = 0; i < n; ++i) {
    const Vec2 a = poly[i], b = poly[(i + 1) % n], prev = poly[(i + n - 1) % n];
    const Vec2 n_in = (a - prev).perp_cw().normalized(), n_out = (b - a).perp_cw().normalized();
    // Round the corner at a, from the previous edge's normal to this edge's.
    const double turn = std::atan2(n_in.cross(n_out), n_in.dot(n_out));
    const int arc = static_cast<int>(std::ceil(std::abs(turn) * offset_m / spacing_m));
    for (int k = 0; k < arc; ++k) out.push_back(a + n_in.rotated(turn * k / arc) * offset_m);
    const int along = std::max(1, static_cast<int>(std::ceil((b - a).norm() / spacing_m)));
    for (int k = 0; k < along; ++k)
      out.push_back(a + (b - a) * (double(k) / along) + n_out * offset_m);
  }
  return out;
}

TEST(PlateReach, TheDefaultArmReachesTenMillimetresOutsideEveryFeatureAllRound) {
  // At the tracker's tracing height, the tip centre anywhere from touching a feature to 10 mm
  // clear of it, all round: inverse kinematics finds joints inside the limits that put it there.
  const Kinematics kin(tracker::default_arm());
  const double r = kin.spec().tip_radius_m;
  EXPECT_NEAR(r, 0.002, 1e-12);
  const double z = kParams.tracing_height_m;
  const Part plate = load_part(kParts / "calibration-plate.json");
  std::size_t points = 0;
  for (std::size_t k = 0; k < plate.solids.size(); ++k) {
    for (const double clear_m : {0.0, 0.005, 0.010}) {
      JointVector q = kin.spec().home_rad;
      for (const Vec2 p : offset_loop(plate.solids[k].outline_m, r + clear_m, 0.001)) {
        JointVector out;
        ASSERT_TRUE(kin.inverse({p.x, p.y, z}, q, out))
            << "solid " << k << ", " << clear_m * 1e3 << " mm clear, at (" << p.x * 1e3 << ", "
            << p.y * 1e3 << ") mm";
        ASSERT_TRUE(kin.within_limits(out));
        const Vec3 tip = kin.tip_position(out);
        ASSERT_NEAR((Vec2{tip.x, tip.y} - p).norm(), 0.0, 1e-6);
        ASSERT_NEAR(tip.z, z, 1e-6);
        ASSERT_NEAR(std::abs(signed_distance(plate.solids[k].outline_m, p)), r + clear_m, 1e-6);
        q = out;
        ++points;
      }
    }
  }
  EXPECT_GT(points, 1000u);
}

/// Options for the plate with the sensor's noise, bias and quantisation off.
SimOptions plate_options() { return quiet_options("calibration-plate"); }

/// What a guarded move ended with.
struct Touch {
  bool stopped = false;  ///< the force passed the threshold before the move's end
  Vec2 f_n;              ///< the sensor's horizontal force at the stop
  Vec2 tip_m;            ///< the true tip centre there
  JointVector q;         ///< the set-point there
};

/// Lifts to 60 mm, goes above `start_xy_m`, descends to tracing height, then moves along `dir`
/// (unit) at 5 mm/s, a 1 ms tick at a time, until the sensor's horizontal force passes `stop_n`
/// or `max_m` is covered: a lock-step guarded move.
Touch guarded_touch(SimBackend& sim, const Kinematics& kin, Vec2 start_xy_m, Vec2 dir,
                    double stop_n, double max_m) {
  JointVector q = measured(sim);
  const Vec3 now = kin.tip_position(q);
  const double z = kParams.tracing_height_m;
  q = move_line(sim, kin, q, now, {now.x, now.y, 0.060}, 0.2, 0.0);
  q = move_line(sim, kin, q, {now.x, now.y, 0.060}, {start_xy_m.x, start_xy_m.y, 0.060}, 0.2, 0.0);
  q = move_line(sim, kin, q, {start_xy_m.x, start_xy_m.y, 0.060}, {start_xy_m.x, start_xy_m.y, z},
                0.1, 0.5);
  Touch t;
  const double step_m = 0.005 * 0.001;
  const int ticks = static_cast<int>(max_m / step_m);
  for (int i = 1; i <= ticks && !t.stopped; ++i) {
    const Vec2 p = start_xy_m + dir * (step_m * i);
    q = ik(kin, {p.x, p.y, z}, q);
    (void)sim.arm().write(command(q));
    sim.advance(0.001);
    ForceReading f;
    EXPECT_TRUE(sim.force_sensor().read(f));
    t.f_n = {f.fx_n, f.fy_n};
    t.stopped = t.f_n.norm() > stop_n;
  }
  const Vec3 tip = sim.true_tip_position_m();
  t.tip_m = {tip.x, tip.y};
  t.q = q;
  return t;
}

/// Touches solid `k` of the part on the table from `standoff_m` outside it, moving toward its
/// centroid from the side facing away from the table centre (the bar: from below, along +y).
Touch touch_solid(SimBackend& sim, const Kinematics& kin, std::size_t k, double stop_n,
                  double standoff_m = 0.005) {
  const Solid s = sim.true_part().solids.at(k);
  const Vec2 c = centroid(s.outline_m);
  const Vec2 dir = s.outline_m.size() == 4 ? Vec2{0.0, 1.0} : (c * -1.0).normalized();
  // Back from the centroid along -dir to where the tip is standoff_m clear of the outline.
  double back_m = 0.0;
  while (signed_distance(s.outline_m, c - dir * back_m) < kin.spec().tip_radius_m + standoff_m)
    back_m += 0.0001;
  return guarded_touch(sim, kin, c - dir * back_m, dir, stop_n, 2.0 * standoff_m);
}

/// Checks a touch of `solid` (table frame): stopped with the tip one tip radius from its outline
/// (the contact is stiff: 1 N is 5 um), the force on the part along the move.
void expect_touched(const Touch& t, const Solid& solid, double r_m, double stop_n) {
  ASSERT_TRUE(t.stopped);
  EXPECT_GT(t.f_n.norm(), stop_n);
  EXPECT_NEAR(signed_distance(solid.outline_m, t.tip_m), r_m, 2e-5);
  // The force on the part points into it: along the outline's inward normal at the contact.
  const Vec2 to_part = closest_point_on_outline(solid.outline_m, t.tip_m).p_m - t.tip_m;
  EXPECT_GT(t.f_n.normalized().dot(to_part.normalized()), 0.9);
}

TEST(PlateInTheCell, EverySolidIsTouchedAndTheTableReadsItsForce) {
  const SimOptions o = plate_options();
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  const double r = kin.spec().tip_radius_m;
  const Part truth = sim->true_part();
  ASSERT_EQ(truth.solids.size(), 8u);
  for (const std::size_t k : {1u, 2u, 4u, 0u, 3u, 6u, 5u, 7u}) {
    SCOPED_TRACE("solid " + std::to_string(k));
    const Touch t = touch_solid(*sim, kin, k, 1.0);
    expect_touched(t, truth.solids[k], r, 1.0);
    EXPECT_EQ(sim->contact_count(), 1);
    // The sensor reads what the part transmits (noise and bias are off here).
    EXPECT_NEAR(sim->true_table_force_n().x, t.f_n.x, 0.05);
    EXPECT_NEAR(sim->true_table_force_n().y, t.f_n.y, 0.05);
  }
  // The weight is all the solids' (aluminium).
  double volume_m3 = 0.0;
  for (const Solid& s : truth.solids) volume_m3 += signed_area(s.outline_m) * s.height_m;
  ForceReading f;
  ASSERT_TRUE(sim->force_sensor().read(f));
  EXPECT_NEAR(sim->true_table_force_n().z - f.fz_n, o.part_density_kg_m3 * volume_m3 * 9.81, 1e-3);
  EXPECT_GT(volume_m3, 7 * 0.95 * std::numbers::pi * 0.012 * 0.012 * 0.020);
}

TEST(PlateInTheCell, UnclampedItIsOneBodyThatTheTouchOfAnySolidSlides) {
  SimOptions o = plate_options();
  o.cell.part.clamped = false;
  o.cell.part.table_friction_mu = 10.0;  // holds against the touches
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  const double r = kin.spec().tip_radius_m;
  const Part before = sim->true_part();
  const Touch held = touch_solid(*sim, kin, 2, 1.0);
  expect_touched(held, before.solids[2], r, 1.0);
  EXPECT_NEAR(sim->true_part().pose_xy_m.x, 0.0, 1e-6);
  EXPECT_NEAR(sim->true_part().pose_xy_m.y, 0.0, 1e-6);

  // Held by little friction (mu W: 0.4 x 1.7 N), a push on the bar slides the whole plate: the
  // discs go with it, so the next touch of a disc is where the moved plate has it.
  o.cell.part.table_friction_mu = 0.4;
  auto slippery = make_sim_backend(o);
  activate(*slippery);
  const Touch push = touch_solid(*slippery, kin, 4, 100.0, 0.003);
  EXPECT_FALSE(push.stopped);  // the plate slid away rather than push back hard
  const Part slid = slippery->true_part();
  EXPECT_GT(slid.pose_xy_m.y, 0.001);
  const Vec2 shift = centroid(slid.solids[1].outline_m) - centroid(before.solids[1].outline_m);
  EXPECT_NEAR(shift.y, slid.pose_xy_m.y, 2e-3);  // turned a little, too
  const Touch disc = touch_solid(*slippery, kin, 1, 0.2);
  expect_touched(disc, slippery->true_part().solids[1], r, 0.2);
  EXPECT_GT(std::abs(signed_distance(before.solids[1].outline_m, disc.tip_m) - r), 0.0005);
}

TEST(PlateInTheCell, PlacedMovedAndRemovedWhileTheCellRuns) {
  SimOptions o = quiet_options();  // square-60 first
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  const double r = kin.spec().tip_radius_m;
  sim->advance(0.1);
  sim->place_part(load_part(kParts / "calibration-plate.json"));
  sim->advance(0.01);
  ASSERT_EQ(sim->true_part().solids.size(), 8u);
  sim->move_part_about_origin(0.004, -0.003, 0.01);
  sim->advance(0.01);
  const Part moved = sim->true_part();
  EXPECT_NEAR(moved.pose_theta_rad, 0.01, 1e-12);
  // Disc 3 (95, -95) mm turned by 0.01 rad about the origin and moved by (4, -3) mm.
  const Vec2 want = Vec2{0.095, -0.095}.rotated(0.01) + Vec2{0.004, -0.003};
  EXPECT_NEAR((centroid(moved.solids[3].outline_m) - want).norm(), 0.0, 1e-9);
  const Touch t = touch_solid(*sim, kin, 3, 1.0);
  expect_touched(t, moved.solids[3], r, 1.0);
  // Off the table: no contact, no weight; back on: the contact again.
  sim->set_part_present(false);
  sim->advance(0.5);
  EXPECT_EQ(sim->contact_count(), 0);
  ForceReading f;
  ASSERT_TRUE(sim->force_sensor().read(f));
  EXPECT_NEAR(f.fz_n, 0.0, 1e-6);
  EXPECT_NEAR(std::hypot(f.fx_n, f.fy_n), 0.0, 1e-6);
  sim->set_part_present(true);
  sim->advance(0.5);
  EXPECT_EQ(sim->contact_count(), 1);
}

TEST(PlateInTheCell, TouchingAnotherSolidAllocatesNothing) {
  const SimOptions o = plate_options();
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  // ODE's arenas sized by a contact on one disc; the cell's prepare made every solid's cache.
  sim->prepare_thread();
  ASSERT_TRUE(touch_solid(*sim, kin, 0, 1.0).stopped);
  if (!CONTOURD_COUNT_MALLOC) GTEST_SKIP() << "malloc counting is off under sanitizers";
  // The moves below compute their set-points beforehand (the IK and the vectors would count).
  const Solid disc = sim->true_part().solids[1];
  const Vec2 c = centroid(disc.outline_m);
  const Vec2 dir = (c * -1.0).normalized();
  const double z = kParams.tracing_height_m, r = kin.spec().tip_radius_m;
  std::vector<drivers::JointCommand> path;
  JointVector q = measured(*sim);
  const Vec3 from = kin.tip_position(q);
  const Vec3 above{from.x, from.y, 0.060};
  const Vec2 start = c - dir * (0.012 + r + 0.003), end = c - dir * (0.012 + r - 0.0005);
  const Vec3 waypoints[] = {
      from, above, {start.x, start.y, 0.060}, {start.x, start.y, z}, {end.x, end.y, z}};
  for (std::size_t w = 1; w < std::size(waypoints); ++w) {
    const Vec3 d = waypoints[w] - waypoints[w - 1];
    const int ticks = static_cast<int>(std::ceil(d.norm() / 0.0001));
    for (int i = 1; i <= ticks; ++i) {
      q = ik(kin, waypoints[w - 1] + d * (double(i) / ticks), q);
      path.push_back(command(q));
    }
  }
  for (int i = 0; i < 500; ++i) path.push_back(path.back());
  JointState js;
  ForceReading fr;
  const long before = g_allocations.load();
  for (const drivers::JointCommand& cmd : path) {
    (void)sim->arm().write(cmd);
    sim->advance(0.001);
    (void)sim->arm().read(js);
    (void)sim->force_sensor().read(fr);
  }
  const long allocated = g_allocations.load() - before;
  EXPECT_EQ(sim->contact_count(), 1);
  EXPECT_GT(std::hypot(fr.fx_n, fr.fy_n), 0.5);
  EXPECT_EQ(allocated, 0);
}

}  // namespace
}  // namespace contourd::sim
