// The cell's own faults on the ODE cell in lock-step: a motor that stops following its
// set-points mid-trace (SimBackend::set_joint_jam) is a jam naming the joint; a part moved
// under the probe (SimBackend::move_part), or an unclamped part sliding when pushed, is a
// part-moved fault; and none of the detectors comes near its bound on the sample parts.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <string>

#include "contourd/sim/budget.hpp"
#include "contourd/sim/trace_run.hpp"
#include "contourd/tracker/params.hpp"
#include "contourd/tracker/tracker.hpp"
#include "sim_fixture.hpp"

namespace contourd::sim {
namespace {

using namespace contourd::sim::testing;
using tracker::FaultCode;
using tracker::Mode;
using tracker::Phase;

std::string find_message(const TraceRun& r, const std::string& needle) {
  for (const auto& m : r.messages) {
    if (m.find(needle) != std::string::npos) return m;
  }
  return {};
}

struct Cell {
  explicit Cell(const std::string& part, Mode mode, bool clamped = true) {
    o.part = sample_part(part);
    o.seed = 11;
    o.cell.part.clamped = clamped;
    sim = make_sim_backend(o);
    p.mode = mode;
  }
  tracker::TraceRequest request() const {
    tracker::TraceRequest req;
    req.start_m = {-0.110, centroid(o.part.outline_m).y};
    return req;
  }
  SimOptions o;
  std::unique_ptr<SimBackend> sim;
  tracker::TrackerParams p;
};

TEST(SimFaults, NoDetectorComesNearItsBoundOnTheSampleParts) {
  for (const char* part : {"square-60", "l-bracket", "disc-40"}) {
    for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
      Cell c(part, m);
      activate(*c.sim);
      const tracker::Kinematics kin(c.o.arm);
      tracker::Tracker tr(kin, c.p);
      ASSERT_TRUE(tr.start(c.request()));
      double max_follow_rad = 0.0, max_advance_m = 0.0;
      const TraceRun run =
          run_lockstep(*c.sim, tr, 240.0, 0.001, [&](const tracker::TrackerOutput& out, double) {
            if (out.phase == Phase::kApproach || out.phase == Phase::kAcquire ||
                out.phase == Phase::kTrace) {
              max_follow_rad = std::max(max_follow_rad, out.following_error_rad);
            }
            max_advance_m = std::max(max_advance_m, out.normal_advance_m);
          });
      std::printf(
          "%-10s %-10s following error max %.2f mrad (bound %.0f, margin %.1fx)  normal "
          "advance max %.3f mm (bound %.1f, margin %.1fx)\n",
          part, m == Mode::kStepwise ? "stepwise" : "continuous", max_follow_rad * 1e3,
          c.p.following_error_max_rad * 1e3, c.p.following_error_max_rad / max_follow_rad,
          max_advance_m * 1e3, c.p.part_moved_advance_m * 1e3,
          c.p.part_moved_advance_m / max_advance_m);
      EXPECT_TRUE(run.closed) << part;
      EXPECT_EQ(run.fault, FaultCode::kNone) << part;
      EXPECT_LT(max_follow_rad, 0.5 * c.p.following_error_max_rad) << part;
      EXPECT_LT(max_advance_m, 0.7 * c.p.part_moved_advance_m) << part;
    }
  }
}

TEST(SimFaults, FrozenReadingsAreNotSeenOnANoiseFreeQuantisedSensor) {
  // Without noise the table's readings are the contact force quantised to 0.01 N: standing
  // still or out of contact they repeat, and none of that may read as a frozen sensor. The
  // longest unchanged run with the tip travelling past sensor_frozen_travel_m is printed.
  for (const char* part : {"square-60", "l-bracket", "disc-40"}) {
    for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
      Cell c(part, m);
      c.o.force_noise_sigma_n = 0.0;
      c.o.torque_noise_sigma_nm = 0.0;
      c.sim = make_sim_backend(c.o);
      activate(*c.sim);
      const tracker::Kinematics kin(c.o.arm);
      tracker::Tracker tr(kin, c.p);
      ASSERT_TRUE(tr.start(c.request()));
      double longest_s = 0.0, longest_moving_s = 0.0;
      const TraceRun run =
          run_lockstep(*c.sim, tr, 240.0, 0.001, [&](const tracker::TrackerOutput& out, double) {
            longest_s = std::max(longest_s, out.force_unchanged_s);
            if (out.force_unchanged_travel_m > c.p.sensor_frozen_travel_m)
              longest_moving_s = std::max(longest_moving_s, out.force_unchanged_s);
          });
      std::printf(
          "%-10s %-10s noise-free: longest unchanged reading in contact %.3f s, with the tip "
          "travelling > %.1f mm %.3f s (bound %.2f s)\n",
          part, m == Mode::kStepwise ? "stepwise" : "continuous", longest_s,
          c.p.sensor_frozen_travel_m * 1e3, longest_moving_s, c.p.sensor_frozen_s);
      EXPECT_TRUE(run.closed) << part;
      EXPECT_EQ(run.fault, FaultCode::kNone) << part;
      EXPECT_LT(longest_moving_s, 0.5 * c.p.sensor_frozen_s) << part;
    }
  }
}

TEST(SimFaults, AJammedMotorMidTraceIsAJamNamingTheJoint) {
  Cell c("square-60", Mode::kContinuous);
  activate(*c.sim);
  const tracker::Kinematics kin(c.o.arm);
  tracker::Tracker tr(kin, c.p);
  ASSERT_TRUE(tr.start(c.request()));
  bool jammed = false, released = false;
  double t_jam_s = 0.0, t_fault_s = 0.0;
  tracker::Vec3 tip_jam{}, tip_fault{};
  const TraceRun run =
      run_lockstep(*c.sim, tr, 240.0, 0.001, [&](const tracker::TrackerOutput& out, double t_s) {
        if (!jammed && out.phase == Phase::kTrace && out.path_length_m > 0.030) {
          jammed = true;
          t_jam_s = t_s;
          tip_jam = out.tip_m;
          c.sim->set_joint_jam(0, true);  // the base motor stops following
        }
        if (jammed && !released && out.fault != FaultCode::kNone) {
          released = true;
          t_fault_s = t_s;
          tip_fault = out.tip_m;
          c.sim->set_joint_jam(0, false);  // backing off takes the load off
        }
      });
  ASSERT_TRUE(jammed);
  EXPECT_EQ(run.fault, FaultCode::kJam);
  EXPECT_EQ(run.phase, Phase::kFault);
  const std::string msg = find_message(run, "jam: joint 1 of 5 following error");
  EXPECT_FALSE(msg.empty());
  EXPECT_NE(find_message(run, "fault jam: backed off"), "");
  std::printf("jam after %.0f ms, %.1f mm of tip travel: %s\n", (t_fault_s - t_jam_s) * 1e3,
              (tip_fault - tip_jam).norm() * 1e3, msg.c_str());
}

TEST(SimFaults, ConvexCornersOvershotAtSpeedAreNeitherPartMovedNorAJam) {
  // At 0.12 m/s the probe runs off square-60's convex corners and its recovery swings back
  // into the vertex. Seed 1: the impact rings the links and the static compensation C F put the
  // centre about 1 mm into the part while they did (read as the part moving). Seed 3: the
  // impact came during the recovery, where it was a jam without the reflex. The part did not
  // move and nothing jammed.
  for (const std::uint64_t seed : {1u, 3u}) {
    TraceSetup setup;
    setup.mode = Mode::kContinuous;
    setup.seed = seed;
    setup.params = {{"tangential_speed_m_s", 0.12}};
    const tracker::TrackerParams p = trace_params(setup);
    double max_advance_m = 0.0;
    const TraceRun run = trace_on_cell(
        sample_part("square-60"), {}, setup, [&](const tracker::TrackerOutput& out, double) {
          if (out.phase == Phase::kTrace)
            max_advance_m = std::max(max_advance_m, out.normal_advance_m);
        });
    std::printf(
        "square-60 at 0.12 m/s, seed %u: %zu points, advance max %.3f mm (bound %.1f), %s\n",
        static_cast<unsigned>(seed), run.points.size(), max_advance_m * 1e3,
        p.part_moved_advance_m * 1e3, run.messages.empty() ? "" : run.messages.back().c_str());
    EXPECT_EQ(run.fault, FaultCode::kNone)
        << "seed " << seed << ": " << (run.messages.empty() ? "" : run.messages.back());
    EXPECT_TRUE(run.closed) << seed;
    EXPECT_LT(max_advance_m, 0.7 * p.part_moved_advance_m) << seed;
  }
}

TEST(SimFaults, APartMovedUnderTheProbeIsPartMoved) {
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    Cell c("square-60", m);
    activate(*c.sim);
    const tracker::Kinematics kin(c.o.arm);
    tracker::Tracker tr(kin, c.p);
    ASSERT_TRUE(tr.start(c.request()));
    bool moved = false;
    // Knocked 5 mm along +x while the probe is on the top face (along that face).
    const TraceRun run =
        run_lockstep(*c.sim, tr, 240.0, 0.001, [&](const tracker::TrackerOutput& out, double) {
          if (!moved && out.phase == Phase::kTrace && out.tip_m.y > 0.029 && out.tip_m.x > -0.010) {
            moved = true;
            c.sim->move_part(0.005, 0.0, 0.0);
          }
        });
    ASSERT_TRUE(moved);
    EXPECT_EQ(run.fault, FaultCode::kPartMoved) << (m == Mode::kStepwise ? "stepwise" : "cont");
    EXPECT_FALSE(run.closed);
    const std::string msg = find_message(run, "part moved");
    EXPECT_FALSE(msg.empty());
    std::printf("%s knocked: %s\n", m == Mode::kStepwise ? "stepwise" : "continuous", msg.c_str());
  }
}

TEST(SimFaults, AnUnclampedPartThatSlidesWhenPushedIsPartMoved) {
  // The cell's own unclamped part: held by table friction only (square-60, 0.24 kg, mu 0.4:
  // it slides above about 0.95 N, below the force band), so every trace pushes it away.
  for (const Mode m : {Mode::kStepwise, Mode::kContinuous}) {
    Cell c("square-60", m, /*clamped=*/false);
    activate(*c.sim);
    const tracker::Kinematics kin(c.o.arm);
    tracker::Tracker tr(kin, c.p);
    ASSERT_TRUE(tr.start(c.request()));
    const tracker::Vec2 start_xy = c.sim->true_part().pose_xy_m;
    double moved_at_fault_m = -1.0;
    std::uint32_t points_at_fault = 0;
    const TraceRun run =
        run_lockstep(*c.sim, tr, 240.0, 0.001, [&](const tracker::TrackerOutput& out, double) {
          if (out.fault != FaultCode::kNone && moved_at_fault_m < 0.0) {
            moved_at_fault_m = (c.sim->true_part().pose_xy_m - start_xy).norm();
            points_at_fault = out.points;
          }
        });
    EXPECT_EQ(run.fault, FaultCode::kPartMoved) << run.messages.back();
    const std::string msg = find_message(run, "part moved:");
    EXPECT_FALSE(msg.empty());
    // Noticed before the part went much further than the detector's own limit.
    EXPECT_GT(moved_at_fault_m, 0.0);
    EXPECT_LT(moved_at_fault_m, 3.0 * c.p.part_moved_advance_m);
    std::printf("%s unclamped part: moved %.2f mm, %u points, before the fault: %s\n",
                m == Mode::kStepwise ? "stepwise" : "continuous", moved_at_fault_m * 1e3,
                points_at_fault, msg.c_str());
  }
}

}  // namespace
}  // namespace contourd::sim
