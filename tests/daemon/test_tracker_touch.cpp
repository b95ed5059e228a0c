// A guarded touch through the daemon's tracker link on the lock-step simulated cell (the ODE
// simulator, as contourd --sim runs it): TrackerLink::touch() starts it on the tracker thread and
// returns its end as a value. The part's file pose is the truth the contact point is scored
// against; the tracker thread does not allocate during a touch.
// clang-format off
#include <utility>  // Boost 1.74's awaitable.hpp uses std::exchange without including it
// clang-format on
#include <gtest/gtest.h>

#include <atomic>
#include <boost/asio/co_spawn.hpp>
#include <boost/asio/detached.hpp>
#include <boost/asio/io_context.hpp>
#include <chrono>
#include <cmath>
#include <memory>
#include <optional>
#include <string>
#include <thread>

#include "contourd/daemon/store.hpp"
#include "contourd/daemon/tracker_link.hpp"
#include "contourd/daemon/tracker_thread.hpp"
#include "contourd/rt/spsc_ring.hpp"
#include "contourd/sim/sim.hpp"
#include "contourd/tracker/kinematics.hpp"
#include "contourd/tracker/tracker.hpp"
#include "limit_malloc.hpp"
#include "sim_cell.hpp"

namespace contourd::daemon {
namespace {

namespace asio = boost::asio;

struct Rig {
  Rig() {
    backend = test::active_sim_cell("square-60.json");
    const TrackerThread::Options opt = test::lockstep_options();
    tt = std::make_unique<TrackerThread>(
        *backend, kin, std::make_unique<tracker::Tracker>(kin, tracker::TrackerParams{}), ring,
        opt);
    (void)tt->start();
    link = std::make_unique<TrackerLink>(io, tt->channel(), [this](const TrackerEvent& e) {
      if (on_event) on_event(e);
    });
    link->start();
  }
  ~Rig() {
    link->stop();
    tt->stop();
  }

  /// Runs `touch` to its end on the I/O thread.
  TouchOutcome touch(const tracker::TouchRequest& r) {
    std::optional<TouchOutcome> out;
    asio::co_spawn(
        io,
        [&]() -> asio::awaitable<void> {
          out = co_await link->touch(r);
          link->stop();  // lets io.run() return
        },
        asio::detached);
    io.restart();
    io.run();
    link->start();
    return out.value_or(TouchOutcome{});
  }

  tracker::Kinematics kin{tracker::default_arm()};
  std::unique_ptr<sim::SimBackend> backend;
  rt::SpscRing<StoreRecord> ring{1024};
  std::unique_ptr<TrackerThread> tt;
  asio::io_context io;
  std::function<void(const TrackerEvent&)> on_event;
  std::unique_ptr<TrackerLink> link;
};

/// 60 mm left of the table origin, 5 mm up, heading +x: square-60's left wall is at x = -30 mm.
tracker::TouchRequest at_left_wall() {
  tracker::TouchRequest r;
  r.start_m = {-0.060, 0.005};
  r.direction = {1.0, 0.0};
  return r;
}

TEST(TrackerTouch, ATouchThroughTheLinkReturnsTheContactPoint) {
  Rig rig;
  // What the status says while it runs, watched from another thread.
  std::atomic<bool> watching{true}, locating{false}, touching{false};
  std::thread watcher([&] {
    while (watching) {
      const StatusSnapshot s = rig.tt->status();
      if (s.activity == Activity::kLocating) locating = true;
      if (s.phase == tracker::Phase::kTouch) touching = true;
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
  });
  test::allocations::count_only_on_threads_named("contourd-rt");
  test::allocations::reset();
  test::allocations::arm();
  const TouchOutcome out = rig.touch(at_left_wall());
  test::allocations::disarm();
  watching = false;
  watcher.join();

  ASSERT_EQ(out.kind, TouchOutcome::Kind::kDone) << out.message;
  ASSERT_TRUE(out.result.found) << out.message;
  EXPECT_NE(out.message.find("touch done: contact point"), std::string::npos) << out.message;
  const tracker::ContourPoint& pt = out.result.point;
  const double r_tip_m = rig.kin.spec().tip_radius_m;
  std::printf("touch on the sim: point (%.4f, %.4f) mm (wall x -30), |F| %.2f N, travel %.3f mm\n",
              pt.p_m.x * 1e3, pt.p_m.y * 1e3, pt.f_table_n.norm(), out.result.travel_m * 1e3);
  // The simulated wall, within what a static reading on the ODE cell leaves (link dynamics,
  // contact spring, sensor noise through C).
  EXPECT_NEAR(pt.p_m.x, -0.030, 1e-4);
  EXPECT_NEAR(pt.p_m.y, 0.005, 5e-4);
  EXPECT_GT(pt.n_in.x, 0.98);
  EXPECT_NEAR(out.result.travel_m, 0.030 - r_tip_m, 2e-4);
  EXPECT_EQ(pt.q_rad.n, rig.kin.joint_count());
  EXPECT_TRUE(locating.load());
  EXPECT_TRUE(touching.load());
  EXPECT_EQ(test::allocations::counted(), 0);
  // The touch's end is handed to the I/O thread before the status of that tick is published
  // (a status never runs ahead of an event), so the status says so a cycle later at most.
  StatusSnapshot s = rig.tt->status();
  for (int i = 0; i < 2000 && (s.phase != tracker::Phase::kDone || s.activity != Activity::kIdle);
       ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
    s = rig.tt->status();
  }
  EXPECT_EQ(s.phase, tracker::Phase::kDone);
  EXPECT_EQ(s.activity, Activity::kIdle);

  // The next touch, on the bottom wall without measuring the bias again.
  tracker::TouchRequest below;
  below.start_m = {0.010, -0.060};
  below.direction = {0.0, 1.0};
  below.measure_bias = false;
  const TouchOutcome next = rig.touch(below);
  ASSERT_EQ(next.kind, TouchOutcome::Kind::kDone) << next.message;
  ASSERT_TRUE(next.result.found);
  EXPECT_NEAR(next.result.point.p_m.y, -0.030, 1e-4);
}

TEST(TrackerTouch, AMissIsAResultNotAFault) {
  Rig rig;
  tracker::TouchRequest r = at_left_wall();
  r.travel_max_m = 0.015;  // the wall is 28 mm of tip travel ahead
  const TouchOutcome out = rig.touch(r);
  ASSERT_EQ(out.kind, TouchOutcome::Kind::kDone) << out.message;
  EXPECT_FALSE(out.result.found);
  EXPECT_NEAR(out.result.travel_m, 0.015, 1e-6);
  EXPECT_NE(out.message.find("touch missed"), std::string::npos) << out.message;
  EXPECT_EQ(rig.tt->status().fault, tracker::FaultCode::kNone);
}

TEST(TrackerTouch, AStartOnThePartStopsAtTheContactAndRisesInsteadOfJamming) {
  // A start planned clear of a part that is not there: square-60's top wall is y = 30 mm, so
  // (-24.3, 29.0) mm is on the part, 1 mm inside that wall (a locate of a different part planned
  // it so). The descent meets the part; it must stop at the contact force, back off and rise,
  // with the touch ending blocked and no fault. Both with the bias kept from a touch before and
  // with the bias to be measured (checked against the reference read above the start).
  for (const bool measure_bias : {false, true}) {
    SCOPED_TRACE(measure_bias ? "bias measured" : "bias kept");
    Rig rig;
    if (!measure_bias) {
      const TouchOutcome first = rig.touch(at_left_wall());
      ASSERT_EQ(first.kind, TouchOutcome::Kind::kDone) << first.message;
      ASSERT_TRUE(first.result.found);
    }
    tracker::TouchRequest r;
    r.start_m = {-0.0243, 0.0290};
    r.direction = {std::cos(-2.32), std::sin(-2.32)};
    r.travel_max_m = 0.040;
    r.measure_bias = measure_bias;
    const TouchOutcome out = rig.touch(r);
    ASSERT_EQ(out.kind, TouchOutcome::Kind::kDone) << out.message;
    EXPECT_TRUE(out.result.blocked);
    EXPECT_FALSE(out.result.found);
    EXPECT_NE(out.message.find("touch blocked"), std::string::npos) << out.message;
    const tracker::TrackerParams params;
    // Stopped on the first reading above the contact threshold, far below the jam force.
    EXPECT_GT(out.result.point.f_table_n.norm(), params.f_contact_min_n);
    EXPECT_LT(out.result.point.f_table_n.norm(), 0.5 * params.f_jam_n);
    const StatusSnapshot s = rig.tt->status();
    EXPECT_EQ(s.fault, tracker::FaultCode::kNone);
    EXPECT_NE(s.phase, tracker::Phase::kFault);
    EXPECT_NEAR(s.tip_m.z, params.safe_height_m, 1e-3);
    std::printf("blocked start (%s): stopped at |F| %.2f N, ended at (%.1f, %.1f, %.1f) mm\n",
                measure_bias ? "bias measured" : "bias kept", out.result.point.f_table_n.norm(),
                s.tip_m.x * 1e3, s.tip_m.y * 1e3, s.tip_m.z * 1e3);
    // Nothing is left stuck: the next touch runs and finds the left wall.
    const TouchOutcome next = rig.touch(at_left_wall());
    ASSERT_EQ(next.kind, TouchOutcome::Kind::kDone) << next.message;
    EXPECT_TRUE(next.result.found);
  }
}

TEST(TrackerTouch, ABadRequestIsRefusedWithItsReason) {
  Rig rig;
  tracker::TouchRequest r = at_left_wall();
  r.direction = {0.0, 0.0};
  const TouchOutcome out = rig.touch(r);
  EXPECT_EQ(out.kind, TouchOutcome::Kind::kRefused);
  EXPECT_NE(out.message.find("direction is not a unit vector"), std::string::npos) << out.message;
  EXPECT_EQ(rig.tt->status().phase, tracker::Phase::kIdle);
}

TEST(TrackerTouch, AnAbortEndsTheTouchAsAborted) {
  Rig rig;
  // Abort once the touch moves toward the part.
  rig.on_event = [&](const TrackerEvent& e) {
    if (e.event.code != tracker::TransitionCode::kTouchApproach) return;
    asio::co_spawn(
        rig.io, [&]() -> asio::awaitable<void> { (void)co_await rig.link->call(command::Abort{}); },
        asio::detached);
  };
  const TouchOutcome out = rig.touch(at_left_wall());
  EXPECT_EQ(out.kind, TouchOutcome::Kind::kAborted) << out.message;
  EXPECT_FALSE(out.result.found);
  EXPECT_NE(out.message.find("abort"), std::string::npos) << out.message;
}

// The status's activity of each tracker phase: a client waiting for idle must not see it while
// the arm is still to move (the closing tick comes before a trace's back-off and rise).
TEST(TrackerActivity, OnlyPhasesWithTheArmAtRestReadIdle) {
  using tracker::Phase;
  EXPECT_EQ(activity_of(Phase::kClosed), Activity::kTracing);
  EXPECT_EQ(activity_of(Phase::kRetreat), Activity::kTracing);
  for (const Phase p : {Phase::kInitialise, Phase::kApproach, Phase::kAcquire, Phase::kTrace})
    EXPECT_EQ(activity_of(p), Activity::kTracing) << tracker::to_string(p);
  EXPECT_EQ(activity_of(Phase::kReplay), Activity::kReplaying);
  EXPECT_EQ(activity_of(Phase::kHoming), Activity::kHoming);
  EXPECT_EQ(activity_of(Phase::kTouch), Activity::kLocating);
  EXPECT_EQ(activity_of(Phase::kFault), Activity::kFault);
  EXPECT_EQ(activity_of(Phase::kIdle), Activity::kIdle);
  EXPECT_EQ(activity_of(Phase::kDone), Activity::kIdle);
}

}  // namespace
}  // namespace contourd::daemon
