// The SimBackend as a device backend: lifecycle, fault hooks, determinism, no allocation.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <numbers>
#include <thread>
#include <vector>

#include "malloc_counter.hpp"
#include "sim_fixture.hpp"

namespace contourd::sim {
namespace {

using namespace contourd::sim::testing;
using drivers::DeviceState;
using drivers::ForceReading;
using drivers::JointState;
using ::testing::HasSubstr;
using tracker::JointVector;
using tracker::Kinematics;

constexpr double kTraceZ_m = 0.010;

TEST(SimBackend, IsLockStepAndItsClockIsSimulatedTime) {
  auto sim = make_sim_backend(quiet_options());
  EXPECT_TRUE(sim->lockstep());
  EXPECT_EQ(sim->name(), "sim");
  EXPECT_EQ(drivers::to_seconds(sim->clock().now()), 0.0);
  for (int i = 0; i < 250; ++i) sim->advance(0.001);
  EXPECT_NEAR(drivers::to_seconds(sim->clock().now()), 0.25, 1e-12);
  sim->advance(0.0105);  // 10 whole steps, 0.5 ms carried over
  EXPECT_EQ(sim->steps(), 260u);
  sim->advance(0.0005);
  EXPECT_EQ(sim->steps(), 261u);
}

TEST(SimBackend, DevicesReadOnlyWhenActive) {
  auto sim = make_sim_backend(quiet_options());
  JointState js;
  ForceReading fr;
  sim->advance(0.01);
  EXPECT_EQ(sim->arm().state(), DeviceState::kUnconfigured);
  EXPECT_FALSE(sim->arm().read(js));
  EXPECT_FALSE(js.ok);
  EXPECT_FALSE(sim->force_sensor().read(fr));
  EXPECT_TRUE(sim->arm().activate());  // not configured yet: an error
  activate(*sim);
  EXPECT_EQ(sim->arm().joint_count(), 5u);
  ASSERT_TRUE(sim->arm().read(js));
  EXPECT_TRUE(js.ok);
  EXPECT_EQ(js.count, 5u);
  ASSERT_TRUE(sim->force_sensor().read(fr));
  EXPECT_TRUE(fr.ok);
  // A command of the wrong size or with a NaN is refused.
  drivers::JointCommand bad;
  bad.count = 3;
  EXPECT_FALSE(sim->arm().write(bad));
  bad = command(measured(*sim));
  bad.position_rad[1] = std::nan("");
  EXPECT_FALSE(sim->arm().write(bad));
  EXPECT_TRUE(sim->arm().write(command(measured(*sim))));
  EXPECT_FALSE(sim->arm().deactivate());
  EXPECT_FALSE(sim->arm().write(command(sim->motor_angles_rad())));  // inactive: refused
  EXPECT_FALSE(sim->arm().read(js));
}

TEST(SimBackend, ReactivationHoldsThePositionSoNothingJumps) {
  SimOptions o = quiet_options();
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  const JointVector start = measured(*sim);
  JointVector far = ik(kin, {0.1, 0.1, 0.05}, start);
  (void)sim->arm().write(command(far));
  sim->advance(0.05);  // half-way
  ASSERT_FALSE(sim->arm().deactivate());
  const JointVector stopped = sim->motor_angles_rad();
  sim->advance(1.0);
  ASSERT_FALSE(sim->arm().activate());
  sim->advance(1.0);
  const JointVector after = sim->motor_angles_rad();
  // It braked to a stop after deactivate() and stayed there (no jump back to the old target).
  for (std::size_t i = 0; i < after.n; ++i) EXPECT_NEAR(after[i], stopped[i], 0.01) << i;
  EXPECT_GT(std::abs(after[0] - far[0]), 0.05);
}

TEST(SimBackend, ForceDropoutStopsNewSamples) {
  auto sim = make_sim_backend(quiet_options());
  activate(*sim);
  sim->advance(0.02);
  ForceReading a, b;
  ASSERT_TRUE(sim->force_sensor().read(a));
  sim->set_force_dropout(true);
  sim->advance(0.05);
  ASSERT_TRUE(sim->force_sensor().read(b));
  EXPECT_EQ(b.seq, a.seq);
  EXPECT_EQ(b.t_s, a.t_s);
  sim->set_force_dropout(false);
  sim->advance(0.01);
  ASSERT_TRUE(sim->force_sensor().read(b));
  EXPECT_EQ(b.seq, a.seq + 5);
}

TEST(SimBackend, ForceFreezeRepeatsTheLastValue) {
  SimOptions o;
  o.part = sample_part("square-60");
  auto sim = make_sim_backend(o);  // with noise: consecutive samples differ
  activate(*sim);
  sim->advance(0.02);
  ForceReading a, b;
  ASSERT_TRUE(sim->force_sensor().read(a));
  sim->set_force_freeze(true);
  int differ = 0;
  for (int i = 0; i < 20; ++i) {
    sim->advance(0.002);
    ASSERT_TRUE(sim->force_sensor().read(b));
    EXPECT_EQ(b.seq, a.seq + static_cast<std::uint64_t>(i) + 1);
    differ += (b.fx_n != a.fx_n || b.fy_n != a.fy_n || b.fz_n != a.fz_n);
  }
  EXPECT_EQ(differ, 0);
  sim->set_force_freeze(false);
  sim->advance(0.002);
  ASSERT_TRUE(sim->force_sensor().read(b));
  EXPECT_NE(b.fx_n, a.fx_n);
}

TEST(SimBackend, ForceSpikeLastsItsDuration) {
  auto sim = make_sim_backend(quiet_options());
  activate(*sim);
  sim->advance(0.01);
  const double t0 = drivers::to_seconds(sim->clock().now());
  sim->inject_force_spike({8.0, -2.0, 0.0}, 0.030);
  ForceReading r;
  int spiked = 0, samples = 0;
  ASSERT_TRUE(sim->force_sensor().read(r));
  std::uint64_t last = r.seq;
  for (int i = 0; i < 60; ++i) {
    sim->advance(0.001);
    ASSERT_TRUE(sim->force_sensor().read(r));
    if (r.seq == last) continue;
    last = r.seq;
    ++samples;
    const bool inside = r.t_s < t0 + 0.030 - 1e-9;
    EXPECT_NEAR(r.fx_n, inside ? 8.0 : 0.0, 1e-9) << r.t_s;
    EXPECT_NEAR(r.fy_n, inside ? -2.0 : 0.0, 1e-9) << r.t_s;
    spiked += inside;
  }
  EXPECT_EQ(samples, 30);
  EXPECT_EQ(spiked, 14);  // samples at t0 + 2, 4, ..., 28 ms
}

/// Puts the tip at tracing height `gap_m` outside the right wall of square-60 (x = 30 mm).
JointVector park_beside_right_wall(SimBackend& sim, const Kinematics& kin, double gap_m) {
  JointVector q = measured(sim);
  const Vec3 now = kin.tip_position(q);
  const double x = 0.030 + kin.spec().tip_radius_m + gap_m;
  q = move_line(sim, kin, q, now, {x, 0.0, 0.060}, 0.2, 0.0);
  return move_line(sim, kin, q, {x, 0.0, 0.060}, {x, 0.0, kTraceZ_m}, 0.1, 1.0);
}

TEST(SimBackend, MovingThePartMovesItsContactAndItsGroundTruth) {
  SimOptions o = quiet_options();
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  park_beside_right_wall(*sim, kin, 0.001);
  EXPECT_EQ(sim->contact_count(), 0);
  EXPECT_NEAR(sim->true_table_force_n().x, 0.0, 1e-9);
  sim->move_part(0.0015, 0.0, 0.0);  // the wall moves 1.5 mm toward the tip: 0.5 mm into it
  sim->advance(1.0);
  EXPECT_EQ(sim->contact_count(), 1);
  EXPECT_LT(sim->true_table_force_n().x, -0.5);  // the probe pushes the part along -x
  const Part moved = sim->true_part();
  EXPECT_NEAR(moved.outline_m[1].x, 0.0315, 1e-12);
  EXPECT_NEAR(moved.pose_xy_m.x, 0.0015, 1e-12);
  // Rotation is about the part's centroid.
  sim->move_part(0.0, 0.0, std::numbers::pi / 2);
  sim->advance(0.001);
  const Part turned = sim->true_part();
  EXPECT_NEAR(turned.outline_m[0].x, 0.0315, 1e-12);  // (-30, -30) + 1.5 -> (31.5, -30)
  EXPECT_NEAR(turned.outline_m[0].y, -0.030, 1e-12);
}

TEST(SimBackend, RemovingThePartRemovesContactAndWeight) {
  SimOptions o = quiet_options();
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  park_beside_right_wall(*sim, kin, -0.0005);  // pressing 0.5 mm in
  ForceReading r;
  ASSERT_TRUE(sim->force_sensor().read(r));
  EXPECT_LT(r.fz_n, -2.0);  // the part's weight (aluminium, 90 cm^3: 2.38 N)
  EXPECT_GT(std::abs(r.fx_n), 0.5);
  sim->set_part_present(false);
  sim->advance(0.5);
  ASSERT_TRUE(sim->force_sensor().read(r));
  EXPECT_FALSE(sim->part_present());
  EXPECT_EQ(sim->contact_count(), 0);
  EXPECT_NEAR(r.fx_n, 0.0, 1e-6);
  EXPECT_NEAR(r.fz_n, 0.0, 1e-6);
  sim->set_part_present(true);
  sim->advance(0.5);
  EXPECT_EQ(sim->contact_count(), 1);
}

/// Puts the tip at tracing height with its centre at `xy_m` (from above).
JointVector park_at(SimBackend& sim, const Kinematics& kin, Vec2 xy_m) {
  JointVector q = measured(sim);
  const Vec3 above{xy_m.x, xy_m.y, 0.060};
  q = move_line(sim, kin, q, kin.tip_position(q), above, 0.2, 0.0);
  return move_line(sim, kin, q, above, {xy_m.x, xy_m.y, kTraceZ_m}, 0.1, 1.0);
}

/// A 20 x 100 mm bar, 20 mm high, origin at its lower-left corner, its right wall at x = 45.5 mm
/// (y from -50 to 50): where square-60 has nothing.
Part bar_part() {
  return make_part("bar", {{0.0, 0.0}, {0.020, 0.0}, {0.020, 0.100}, {0.0, 0.100}}, 0.020,
                   {0.0255, -0.050}, 0.0);
}

TEST(SimBackend, PlacingADifferentPartPutsTheContactOnItsOutline) {
  SimOptions o = quiet_options();
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  const double r = kin.spec().tip_radius_m;
  // Beside the bar's right wall, 0.5 mm into it; 15 mm outside square-60.
  park_at(*sim, kin, {0.0455 + r - 0.0005, 0.010});
  EXPECT_EQ(sim->contact_count(), 0);
  sim->place_part(bar_part());
  EXPECT_EQ(sim->true_part().name, "square-60");  // not swapped before the next advance()
  sim->advance(1.0);
  EXPECT_EQ(sim->true_part().name, "bar");
  EXPECT_TRUE(sim->part_present());
  EXPECT_EQ(sim->contact_count(), 1);
  EXPECT_LT(sim->true_table_force_n().x, -0.5);  // the probe pushes the bar along -x
  EXPECT_NEAR(std::abs(sim->true_table_force_n().y), 0.0, 0.2 * -sim->true_table_force_n().x);
  // Its weight replaced square-60's: aluminium, 40 cm^3 -> 1.06 N (square-60: 2.38 N).
  ForceReading fr;
  ASSERT_TRUE(sim->force_sensor().read(fr));
  EXPECT_NEAR(sim->true_table_force_n().z - fr.fz_n, 2700.0 * 40e-6 * 9.81, 0.01);
  const Part truth = sim->true_part();
  ASSERT_EQ(truth.outline_m.size(), 4u);
  EXPECT_NEAR(truth.outline_m[1].x, 0.0455, 1e-12);
  EXPECT_NEAR(truth.outline_m[1].y, -0.050, 1e-12);
  // Taken off, nothing is touched and nothing weighs on the table.
  sim->set_part_present(false);
  sim->advance(0.5);
  EXPECT_EQ(sim->contact_count(), 0);
  ASSERT_TRUE(sim->force_sensor().read(fr));
  EXPECT_NEAR(fr.fz_n, 0.0, 1e-6);
  EXPECT_NEAR(fr.fx_n, 0.0, 1e-6);
}

TEST(SimBackend, APlacedPartIsOnTheTableEvenAfterARemovalAndDropsOldMoves) {
  SimOptions o = quiet_options();
  auto sim = make_sim_backend(o);
  activate(*sim);
  sim->set_part_present(false);
  sim->advance(0.01);
  ASSERT_FALSE(sim->part_present());
  sim->move_part(0.010, 0.0, 0.0);  // meant for square-60, still pending
  sim->place_part(bar_part());
  sim->move_part_about_origin(0.0, 0.001, 0.0);  // for the bar
  sim->advance(0.01);
  EXPECT_TRUE(sim->part_present());
  const Part truth = sim->true_part();
  EXPECT_NEAR(truth.pose_xy_m.x, 0.0255, 1e-12);
  EXPECT_NEAR(truth.pose_xy_m.y, -0.049, 1e-12);
  // Removed before the swap: the new part arrives off the table.
  sim->place_part(sample_part("disc-40"));
  sim->set_part_present(false);
  sim->advance(0.01);
  EXPECT_EQ(sim->true_part().name, "disc-40");
  EXPECT_FALSE(sim->part_present());
}

TEST(SimBackend, PlaceRefusesAPartWithoutAnOutline) {
  auto sim = make_sim_backend(quiet_options());
  Part none;
  none.name = "empty";
  try {
    sim->place_part(none);
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("'empty'"));
    EXPECT_THAT(e.what(), HasSubstr("at least 3 vertices"));
  }
  Part flat = bar_part();
  flat.height_m = 0.0;
  EXPECT_THROW(sim->place_part(flat), std::invalid_argument);
  sim->advance(0.01);
  EXPECT_EQ(sim->true_part().name, "square-60");
}

TEST(SimBackend, MovingAboutTheOriginTurnsThePartAboutItsOwnFrame) {
  SimOptions o = quiet_options();
  // square-60's place, but its frame's origin at its lower-left corner (-30, -30) mm.
  o.part = make_part("corner-square", {{0.0, 0.0}, {0.060, 0.0}, {0.060, 0.060}, {0.0, 0.060}},
                     0.025, {-0.030, -0.030}, 0.0);
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  const double r = kin.spec().tip_radius_m;
  // 0.5 mm into where the right wall is after a quarter turn clockwise about the corner
  // (x = 30 mm, y from -90 to -30 mm); outside the square as it stands, and as it would stand
  // after the same turn about its centre (the square maps onto itself).
  park_at(*sim, kin, {0.030 + r - 0.0005, -0.050});
  EXPECT_EQ(sim->contact_count(), 0);
  sim->move_part_about_origin(0.0, 0.0, -std::numbers::pi / 2);
  sim->advance(1.0);
  EXPECT_EQ(sim->contact_count(), 1);
  EXPECT_LT(sim->true_table_force_n().x, -0.5);
  // Then a translation and a further turn: the pose is (x + dx, y + dy, theta + dtheta).
  sim->move_part_about_origin(0.002, -0.001, std::numbers::pi / 6);
  sim->advance(0.001);
  const Part truth = sim->true_part();
  EXPECT_NEAR(truth.pose_xy_m.x, -0.028, 1e-12);
  EXPECT_NEAR(truth.pose_xy_m.y, -0.031, 1e-12);
  const double th = -std::numbers::pi / 2 + std::numbers::pi / 6;
  EXPECT_NEAR(truth.pose_theta_rad, th, 1e-12);
  EXPECT_NEAR(truth.outline_m[1].x, -0.028 + 0.060 * std::cos(th), 1e-12);
  EXPECT_NEAR(truth.outline_m[1].y, -0.031 + 0.060 * std::sin(th), 1e-12);
}

TEST(SimBackend, AJammedJointStopsFollowingItsSetPoint) {
  SimOptions o = quiet_options();
  auto sim = make_sim_backend(o);
  activate(*sim);
  JointVector q = measured(*sim);
  const double start = q[0];
  sim->set_joint_jam(0, true);
  q[0] += 0.2;
  q[1] += 0.05;
  hold(*sim, q, 0.5);
  JointVector m = measured(*sim);
  EXPECT_NEAR(m[0], start, 1e-12);
  EXPECT_NEAR(m[1], q[1], 1e-12);  // the others still follow
  sim->set_joint_jam(0, false);
  hold(*sim, q, 0.5);
  m = measured(*sim);
  EXPECT_NEAR(m[0], q[0], 1e-12);
}

TEST(SimBackend, ArmLinkLossFaultsUntilRestoredAndReset) {
  auto sim = make_sim_backend(quiet_options());
  activate(*sim);
  JointState js;
  sim->set_arm_link_lost(true);
  sim->advance(0.01);
  EXPECT_FALSE(sim->arm().read(js));
  EXPECT_FALSE(js.ok);
  EXPECT_FALSE(sim->arm().write(command(sim->motor_angles_rad())));
  EXPECT_EQ(sim->arm().state(), DeviceState::kFault);
  EXPECT_THAT(sim->arm().last_error(), HasSubstr("link lost"));
  EXPECT_TRUE(sim->arm().reset());  // still lost: reset fails
  sim->set_arm_link_lost(false);
  EXPECT_EQ(sim->arm().state(), DeviceState::kFault);  // latched
  EXPECT_FALSE(sim->arm().reset());
  // Active before the fault: back to active, as the drivers' reset goes.
  EXPECT_EQ(sim->arm().state(), DeviceState::kActive);
  EXPECT_TRUE(sim->arm().read(js));
  // The force table was not affected.
  ForceReading fr;
  EXPECT_TRUE(sim->force_sensor().read(fr));
}

TEST(SimBackend, ForceLinkLossFaultsUntilRestoredAndReset) {
  auto sim = make_sim_backend(quiet_options());
  activate(*sim);
  ForceReading fr;
  sim->set_force_link_lost(true);
  sim->advance(0.01);
  EXPECT_FALSE(sim->force_sensor().read(fr));
  EXPECT_FALSE(fr.ok);
  EXPECT_EQ(sim->force_sensor().state(), DeviceState::kFault);
  sim->set_force_link_lost(false);
  EXPECT_FALSE(sim->force_sensor().reset());
  EXPECT_EQ(sim->force_sensor().state(), DeviceState::kActive);
  sim->advance(0.01);
  EXPECT_TRUE(sim->force_sensor().read(fr));
}

/// A scripted run: approach the right wall, press, slide along it; records every force sample
/// and joint reading.
struct Record {
  std::vector<double> values;
};
Record scripted_run(std::uint64_t seed) {
  SimOptions o;
  o.part = sample_part("l-bracket");
  o.seed = seed;
  o.force_lowpass_hz = 100.0;
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  Record rec;
  JointVector q = measured(*sim);
  // Straight line through the part's bottom edge region: contact, push, slide.
  const Vec3 a{-0.02, -0.060, kTraceZ_m}, b{-0.02, -0.020, kTraceZ_m}, c{0.03, -0.02, kTraceZ_m};
  q = move_line(*sim, kin, q, kin.tip_position(q), {a.x, a.y, 0.06}, 0.2, 0.0);
  q = move_line(*sim, kin, q, {a.x, a.y, 0.06}, a, 0.1, 0.1);
  for (const auto& [from, to] : {std::pair{a, b}, std::pair{b, c}}) {
    const Vec3 d = to - from;
    const int ticks = static_cast<int>(d.norm() / 0.00002);
    for (int i = 1; i <= ticks; ++i) {
      q = ik(kin, from + d * (static_cast<double>(i) / ticks), q);
      EXPECT_TRUE(sim->arm().write(command(q)));
      sim->advance(0.001);
      ForceReading f;
      JointState js;
      EXPECT_TRUE(sim->force_sensor().read(f));
      EXPECT_TRUE(sim->arm().read(js));
      rec.values.insert(rec.values.end(),
                        {f.fx_n, f.fy_n, f.fz_n, f.tz_nm, f.t_s, static_cast<double>(f.seq)});
      for (std::size_t j = 0; j < js.count; ++j) rec.values.push_back(js.position_rad[j]);
      rec.values.push_back(sim->true_tip_position_m().x);
    }
  }
  return rec;
}

TEST(SimBackend, SameSeedSameCommandsGiveBitIdenticalSamples) {
  const Record a = scripted_run(7), b = scripted_run(7), c = scripted_run(8);
  ASSERT_EQ(a.values.size(), b.values.size());
  ASSERT_GT(a.values.size(), 1000u);
  std::size_t mismatches = 0;
  for (std::size_t i = 0; i < a.values.size(); ++i)
    mismatches += std::memcmp(&a.values[i], &b.values[i], sizeof(double)) != 0;
  EXPECT_EQ(mismatches, 0u);
  // And the noise does depend on the seed.
  std::size_t differ = 0;
  for (std::size_t i = 0; i < a.values.size(); ++i) differ += a.values[i] != c.values[i];
  EXPECT_GT(differ, a.values.size() / 4);
}

void expect_no_allocation_once_running(const SimOptions& o) {
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  JointVector q = measured(*sim);
  // Warm up, including contacts (ODE's step arena and the collider grow to their size).
  q = move_line(*sim, kin, q, kin.tip_position(q), {0.055, -0.005, 0.06}, 0.2, 0.0);
  q = move_line(*sim, kin, q, {0.055, -0.005, 0.06}, {0.0515, -0.005, kTraceZ_m}, 0.1, 0.5);
  if (!CONTOURD_COUNT_MALLOC) GTEST_SKIP() << "malloc counting is off under sanitizers";
  const auto cmd = command(q);
  JointState js;
  ForceReading fr;
  const long before = g_allocations.load();
  for (int i = 0; i < 2000; ++i) {
    (void)sim->arm().write(cmd);
    sim->advance(0.001);
    (void)sim->arm().read(js);
    (void)sim->force_sensor().read(fr);
  }
  EXPECT_GT(sim->contact_count(), 0);
  EXPECT_EQ(g_allocations.load() - before, 0);
}

TEST(SimBackend, TheCyclicPathDoesNotAllocateOnceRunning) {
  SimOptions o;
  o.part = sample_part("disc-40");
  expect_no_allocation_once_running(o);
}

TEST(SimBackend, TheCyclicPathDoesNotAllocateInADeviatedCell) {
  // Every deviation at once, the part unclamped (held by friction joints).
  SimOptions o;
  o.part = sample_part("disc-40");
  o.cell.joints.assign(o.arm.joints.size(), {.stiffness_scale = 0.8,
                                             .zero_offset_rad = 0.001,
                                             .origin_error_m = {0.0002, -0.0001, 0.0},
                                             .backlash_rad = 0.0003,
                                             .torque_limit_nm = 20.0});
  o.cell.probe_stiffness_scale = 0.9;
  o.cell.tool_offset_error_m = {0.00005, 0.0, 0.0};
  o.cell.tip_radius_error_m = 0.00002;
  o.cell.force.gain = {1.02, 0.98, 1.0};
  o.cell.force.bias_drift_n_per_s = {0.004, -0.002, 0.0};
  o.cell.force.bias_walk_n_per_sqrt_s = 0.003;
  o.cell.force.warmup_drift_n = {0.4, 0.3, 0.0};
  o.cell.part.clamped = false;
  o.cell.part.table_friction_mu = 10.0;  // held through the warm-up's quick approach
  expect_no_allocation_once_running(o);
}

TEST(SimBackend, OnlyTheAdvanceThatSwapsInAPlacedPartAllocates) {
  SimOptions o = quiet_options();
  auto sim = make_sim_backend(o);
  activate(*sim);
  const Kinematics kin(o.arm);
  // Pressing on square-60's right wall: ODE's arenas and the collider's cache sized for it.
  const JointVector q = park_beside_right_wall(*sim, kin, -0.0005);
  ASSERT_GT(sim->contact_count(), 0);
  if (!CONTOURD_COUNT_MALLOC) GTEST_SKIP() << "malloc counting is off under sanitizers";
  // A finely faceted disc (0.17 mm facets: many more triangles under the tip than on the
  // square's wall), its edge where the wall was touched: the contact goes on, on the new mesh.
  const double r = kin.spec().tip_radius_m;
  const Vec3 tip = sim->true_tip_position_m();
  std::vector<Vec2> disc;
  for (int i = 0; i < 1500; ++i) {
    const double a = 2.0 * std::numbers::pi * i / 1500;
    disc.push_back({0.040 * std::cos(a), 0.040 * std::sin(a)});
  }
  sim->place_part(make_part("fine-disc", disc, 0.025, {tip.x - r + 0.0003 - 0.040, tip.y}, 0.0));
  const auto cmd = command(q);
  JointState js;
  ForceReading fr;
  long before = g_allocations.load();
  (void)sim->arm().write(cmd);
  sim->advance(0.001);
  EXPECT_GT(g_allocations.load() - before, 0);  // the swap
  before = g_allocations.load();
  for (int i = 0; i < 2000; ++i) {
    (void)sim->arm().write(cmd);
    sim->advance(0.001);
    (void)sim->arm().read(js);
    (void)sim->force_sensor().read(fr);
  }
  EXPECT_EQ(g_allocations.load() - before, 0);
  EXPECT_GT(sim->contact_count(), 0);
  EXPECT_EQ(sim->true_part().name, "fine-disc");
}

TEST(SimBackend, RejectsBadOptionsNamingThem) {
  SimOptions o = quiet_options();
  o.force_rate_hz = 5000.0;
  EXPECT_THROW((void)make_sim_backend(o), std::invalid_argument);
  o = quiet_options();
  o.part = Part{};
  try {
    (void)make_sim_backend(o);
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("SimOptions.part"));
  }
  o = quiet_options();
  o.contact_stiffness_n_per_m = -1.0;
  EXPECT_THROW((void)make_sim_backend(o), std::invalid_argument);
}

}  // namespace
}  // namespace contourd::sim

namespace contourd::sim {
namespace {

TEST(SimBackend, StepsFromAnotherThreadAfterLazyOdeSetUp) {
  auto sim = make_sim_backend(testing::quiet_options());
  testing::activate(*sim);
  sim->advance(0.01);
  std::thread t([&] {
    for (int i = 0; i < 100; ++i) sim->advance(0.001);
  });
  t.join();
  EXPECT_EQ(sim->steps(), 110u);
}

}  // namespace
}  // namespace contourd::sim
