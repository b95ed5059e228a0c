// The cell's workspace box in the tracker (SafetyLimits x_min_m .. z_max_m): no command whose
// tip (FK of the command sent) lies outside it leaves the tracker, in any phase; the command is
// held at the last one inside, kOutsideBox tells where, the fault is kWorkspace, and the
// back-off and rise that follow stay inside the box too.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "analytic_cell.hpp"
#include "contourd/tracker/safety.hpp"
#include "contourd/tracker/tracker.hpp"
#include "contourd/tracker/wording.hpp"
#include "rig.hpp"

namespace contourd::tracker {
namespace {

using test_rig::arm;
using test_rig::from_left;
using test_rig::Rig;

constexpr double kDt = 0.001;
/// FK round-off the tracker allows on an edge.
constexpr double kTolM = 1e-6;

/// What a run showed about the box.
struct BoxRun {
  Phase phase = Phase::kIdle;
  FaultCode fault = FaultCode::kNone;
  std::vector<std::string> messages;
  bool outside_event = false;
  Transition outside;    ///< the first kOutsideBox
  double worst_m = 0.0;  ///< farthest any sent command's tip lay outside the box
  Vec3 tip_end_m;        ///< the true tip at the end
  std::size_t points = 0;
  long allocations = 0;
  int settled_ticks = 0;  ///< ticks at the end with the command unchanged
};

/// Steps the tracker against the cell until it rests (fault, done or idle for `rest_ticks`), or
/// `t_max_s`; `on_tick` runs after each step (e.g. to abort or change the limits).
template <typename OnTick>
BoxRun run(Rig& rig, const SafetyLimits& box, double t_max_s, OnTick&& on_tick,
           int rest_ticks = 300) {
  BoxRun r;
  TrackerOutput out;
  JointVector prev;
  const double t0 = rig.cell.time_s();
  while (rig.cell.time_s() - t0 < t_max_s) {
    r.allocations += test_rig::counted_step(rig, out);
    if (out.transition) {
      r.messages.push_back(std::string(to_string(out.phase)) + ": " + word_transition(out.event));
      if (out.event.code == TransitionCode::kOutsideBox && !r.outside_event) {
        r.outside_event = true;
        r.outside = out.event;
      }
    }
    if (out.point_recorded) ++r.points;
    if (out.command_valid) {
      r.worst_m =
          std::max(r.worst_m, box_excess(box, arm().tip_position(out.q_cmd_rad)).distance_m);
      bool same = prev.n == out.q_cmd_rad.n;
      for (std::size_t j = 0; same && j < prev.n; ++j) same = prev[j] == out.q_cmd_rad[j];
      r.settled_ticks = same ? r.settled_ticks + 1 : 0;
      prev = out.q_cmd_rad;
    }
    rig.cell.step(kDt, out.q_cmd_rad, out.command_valid);
    on_tick(out);
    const bool resting =
        out.phase == Phase::kFault || out.phase == Phase::kDone || out.phase == Phase::kIdle;
    if (resting && r.settled_ticks >= rest_ticks) break;
  }
  r.phase = out.phase;
  r.fault = out.fault;
  r.tip_end_m = rig.cell.tip_m();
  return r;
}
BoxRun run(Rig& rig, const SafetyLimits& box, double t_max_s) {
  return run(rig, box, t_max_s, [](const TrackerOutput&) {});
}

bool has_message(const BoxRun& r, const std::string& needle) {
  for (const auto& m : r.messages)
    if (m.find(needle) != std::string::npos) return true;
  return false;
}

int count_outside(const BoxRun& r) {
  int n = 0;
  for (const auto& m : r.messages) n += m.find("workspace box") != std::string::npos;
  return n;
}

std::string all_messages(const BoxRun& r) {
  std::string s;
  for (const auto& m : r.messages) s += m + "\n";
  return s;
}

TEST(WorkspaceBox, ATraceThatWouldCrossItIsHeldInsideBacksOffAndRises) {
  // square-60 from the left: the probe walks +y up the left wall (x = -30 mm) and would pass
  // y = 20 mm on its way to the top corner.
  SafetyLimits box;
  box.y_max_m = 0.020;
  Rig rig;
  ASSERT_TRUE(rig.tracker.set_safety(box));
  ASSERT_TRUE(rig.tracker.start(from_left()));
  const BoxRun r = run(rig, box, 120.0);
  EXPECT_EQ(r.phase, Phase::kFault) << all_messages(r);
  EXPECT_EQ(r.fault, FaultCode::kWorkspace);
  ASSERT_TRUE(r.outside_event) << all_messages(r);
  EXPECT_EQ(r.outside.phase, Phase::kTrace);
  EXPECT_FALSE(r.outside.flag);
  EXPECT_EQ(static_cast<BoxEdge>(r.outside.count[0]), BoxEdge::kYMax);
  EXPECT_DOUBLE_EQ(r.outside.value[3], 0.020);
  EXPECT_GT(r.outside.value[1], 0.020);  // the refused tip's y
  EXPECT_GT(r.points, 5u);               // it traced up to there
  EXPECT_TRUE(has_message(r, "outside the cell's workspace box: tip ("));
  EXPECT_TRUE(has_message(r, "beyond [safety] y_max_m = 0.020 m")) << all_messages(r);
  // No command's tip ever left the box, the back-off and the rise included.
  EXPECT_LE(r.worst_m, kTolM);
  // Backed off from the wall (along -x, the force on the probe) and risen, out of contact.
  EXPECT_FALSE(rig.cell.in_contact());
  EXPECT_LT(r.tip_end_m.x, -0.030 - TrackerParams{}.retreat_backoff_m + 0.5e-3);
  EXPECT_GT(r.tip_end_m.z, TrackerParams{}.safe_height_m - 1e-3);
  EXPECT_LE(r.tip_end_m.y, 0.020 + 0.5e-3);  // the true tip: FK + C F
  EXPECT_EQ(r.allocations, 0) << "the box check allocated on the tracker thread";
  // Once: the fault is not raised again while the arm backs off, rises and holds.
  EXPECT_EQ(count_outside(r), 1) << all_messages(r);

  // Reset and home: the box holds nothing back that stays inside it.
  ASSERT_TRUE(rig.tracker.reset_fault());
  ASSERT_TRUE(rig.tracker.home());
  const BoxRun h = run(rig, box, 30.0);
  EXPECT_EQ(h.phase, Phase::kIdle) << all_messages(h);
  EXPECT_EQ(h.fault, FaultCode::kNone);
  EXPECT_LE(h.worst_m, kTolM);
}

TEST(WorkspaceBox, ARiseAboveItsTopEndsAtTheTopStill) {
  // The initialise's rise to the safe height (60 mm) meets z_max 40 mm: refused, and the
  // fault's own rise cannot go above it either; it ends still at the top, not in a fault loop.
  SafetyLimits box;
  box.z_max_m = 0.040;
  Rig rig;
  JointVector q;
  ASSERT_TRUE(arm().inverse(Vec3{-0.08, 0.0, 0.020}, arm().spec().home_rad, q));
  rig.cell.reset(q);
  ASSERT_TRUE(rig.tracker.set_safety(box));
  ASSERT_TRUE(rig.tracker.start(from_left()));
  const BoxRun r = run(rig, box, 30.0);
  EXPECT_EQ(r.phase, Phase::kFault) << all_messages(r);
  EXPECT_EQ(r.fault, FaultCode::kWorkspace);
  ASSERT_TRUE(r.outside_event);
  EXPECT_EQ(r.outside.phase, Phase::kInitialise);
  EXPECT_EQ(static_cast<BoxEdge>(r.outside.count[0]), BoxEdge::kZMax);
  // The fault's rise ended at the top as a move of its own, not refused again.
  EXPECT_EQ(count_outside(r), 1) << all_messages(r);
  EXPECT_TRUE(has_message(r, "fault workspace: backed off")) << all_messages(r);
  EXPECT_LE(r.worst_m, kTolM);
  EXPECT_NEAR(r.tip_end_m.z, 0.040, 1e-3);
  EXPECT_GE(r.settled_ticks, 300);
}

TEST(WorkspaceBox, InRetreatTheArmStopsWhereItMetTheBox) {
  // A trace aborted; while the retreat rises, the box's top comes down to 30 mm (set_safety):
  // the rise is held there and the tracker ends in kFault, kWorkspace, without moving on.
  Rig rig;
  ASSERT_TRUE(rig.tracker.start(from_left()));
  SafetyLimits box;
  box.z_max_m = 0.030;
  SafetyLimits checked;  // no box until it narrows: the initialise rose to 60 mm
  bool aborted = false, narrowed = false;
  const BoxRun r = run(rig, checked, 120.0, [&](const TrackerOutput& o) {
    if (!aborted && o.phase == Phase::kTrace && o.path_length_m > 0.010) {
      aborted = true;
      rig.tracker.abort();
    }
    if (aborted && !narrowed && o.phase == Phase::kRetreat && o.tip_m.z > 0.020) {
      narrowed = true;
      ASSERT_TRUE(rig.tracker.set_safety(box));
      checked = box;
    }
  });
  ASSERT_TRUE(narrowed);
  EXPECT_EQ(r.phase, Phase::kFault) << all_messages(r);
  EXPECT_EQ(r.fault, FaultCode::kWorkspace);
  ASSERT_TRUE(r.outside_event) << all_messages(r);
  EXPECT_EQ(r.outside.phase, Phase::kRetreat);
  EXPECT_EQ(static_cast<BoxEdge>(r.outside.count[0]), BoxEdge::kZMax);
  EXPECT_TRUE(has_message(r, "during retreat; not sent, holding the last command inside, stopped"))
      << all_messages(r);
  EXPECT_LE(r.worst_m, kTolM);
  EXPECT_NEAR(r.tip_end_m.z, 0.030, 1e-3);
  EXPECT_EQ(r.allocations, 0);
}

TEST(WorkspaceBox, InHomingTheArmStopsWhereItMetTheBox) {
  // Home is 100 mm above the table centre; the box's top at 70 mm.
  SafetyLimits box;
  box.z_max_m = 0.070;
  Rig rig;
  JointVector q;
  ASSERT_TRUE(arm().inverse(Vec3{0.05, 0.08, 0.02}, arm().spec().home_rad, q));
  rig.cell.reset(q);
  ASSERT_TRUE(rig.tracker.set_safety(box));
  ASSERT_TRUE(rig.tracker.home());
  const BoxRun r = run(rig, box, 30.0);
  EXPECT_EQ(r.phase, Phase::kFault) << all_messages(r);
  EXPECT_EQ(r.fault, FaultCode::kWorkspace);
  ASSERT_TRUE(r.outside_event);
  EXPECT_EQ(r.outside.phase, Phase::kHoming);
  EXPECT_GT(r.outside.value[2], 0.070);
  EXPECT_LE(r.worst_m, kTolM);
  EXPECT_LT(r.tip_end_m.z, 0.070 + 1e-4);
  EXPECT_GT(r.tip_end_m.z, 0.060);  // it got close to the edge before it stopped
  EXPECT_EQ(r.allocations, 0);
}

TEST(WorkspaceBox, ATraceAndAHomingInsideItNeverFault) {
  // A box around the start, square-60 and home with a few millimetres to spare: nothing is
  // refused, the trace closes, the homing ends idle.
  SafetyLimits box;
  box.x_min_m = -0.115;
  box.x_max_m = 0.040;
  box.y_min_m = -0.040;
  box.y_max_m = 0.040;
  box.z_min_m = 0.005;
  box.z_max_m = 0.105;
  Rig rig;
  ASSERT_TRUE(rig.tracker.set_safety(box));
  ASSERT_TRUE(rig.tracker.start(from_left()));
  const BoxRun r = run(rig, box, 200.0);
  EXPECT_EQ(r.phase, Phase::kDone) << all_messages(r);
  EXPECT_EQ(r.fault, FaultCode::kNone);
  EXPECT_FALSE(r.outside_event) << all_messages(r);
  EXPECT_GT(r.points, 100u);
  EXPECT_EQ(r.worst_m, 0.0);
  EXPECT_EQ(r.allocations, 0);
  ASSERT_TRUE(rig.tracker.home());
  const BoxRun h = run(rig, box, 30.0);
  EXPECT_EQ(h.phase, Phase::kIdle);
  EXPECT_FALSE(h.outside_event) << all_messages(h);
}

TEST(WorkspaceBox, AnArmOutsideIsBroughtBackInByHoming) {
  // The tip starts 30 mm below the box's floor (a parked arm): holding there and homing up into
  // the box are no refusal, each command no farther out than the one before.
  SafetyLimits box;
  box.z_min_m = 0.050;
  Rig rig;
  JointVector q;
  ASSERT_TRUE(arm().inverse(Vec3{0.05, 0.08, 0.02}, arm().spec().home_rad, q));
  rig.cell.reset(q);
  ASSERT_TRUE(rig.tracker.set_safety(box));
  ASSERT_TRUE(rig.tracker.home());
  const BoxRun r = run(rig, box, 30.0);
  EXPECT_EQ(r.phase, Phase::kIdle) << all_messages(r);
  EXPECT_EQ(r.fault, FaultCode::kNone);
  EXPECT_FALSE(r.outside_event) << all_messages(r);
  EXPECT_NEAR(r.tip_end_m.z, 0.100, 1e-3);
}

TEST(WorkspaceBox, AMeasuredTipPushedOutStopsAndHolds) {
  // Idle at home (tip 100 mm up) under a box whose top is at 120 mm; the encoders then read the
  // arm 30 mm higher than commanded (pushed, or a joint not following): kOutsideBox with the
  // measured flag, kWorkspace, and the command stays the one inside.
  SafetyLimits box;
  box.z_max_m = 0.120;
  box.box_margin_m = 0.005;
  Rig rig;
  ASSERT_TRUE(rig.tracker.set_safety(box));
  ASSERT_TRUE(rig.tracker.home());
  const BoxRun h = run(rig, box, 30.0);
  ASSERT_EQ(h.phase, Phase::kIdle) << all_messages(h);
  JointVector q_up;
  ASSERT_TRUE(arm().inverse(Vec3{0.0, 0.0, 0.130}, arm().spec().home_rad, q_up));
  TrackerOutput out;
  // Read 10 mm above the top while the command is inside: 10 mm farther out than it, > 5 mm.
  TrackerInput in = rig.cell.input();
  const JointVector q_cmd_before = [&] {
    rig.tracker.step(in, out);
    return out.q_cmd_rad;
  }();
  EXPECT_EQ(out.phase, Phase::kIdle);
  in = rig.cell.input();
  in.t_s += kDt;
  in.q_rad = q_up;
  rig.tracker.step(in, out);
  EXPECT_EQ(out.phase, Phase::kFault);
  EXPECT_EQ(out.fault, FaultCode::kWorkspace);
  ASSERT_TRUE(out.transition);
  EXPECT_EQ(out.event.code, TransitionCode::kOutsideBox);
  EXPECT_TRUE(out.event.flag);
  EXPECT_EQ(static_cast<BoxEdge>(out.event.count[0]), BoxEdge::kZMax);
  EXPECT_NEAR(out.event.value[4], 0.010, 1e-6);
  for (std::size_t j = 0; j < out.q_cmd_rad.n; ++j)
    EXPECT_DOUBLE_EQ(out.q_cmd_rad[j], q_cmd_before[j]);
  EXPECT_NE(word_transition(out.event).find("130.0) mm is 10.0 mm beyond [safety] z_max_m = "
                                            "0.120 m, farther than commanded"),
            std::string::npos)
      << word_transition(out.event);
  // Within the margin: nothing.
  Rig rig2;
  ASSERT_TRUE(rig2.tracker.set_safety(box));
  ASSERT_TRUE(rig2.tracker.home());
  ASSERT_EQ(run(rig2, box, 30.0).phase, Phase::kIdle);
  JointVector q_near;
  ASSERT_TRUE(arm().inverse(Vec3{0.0, 0.0, 0.123}, arm().spec().home_rad, q_near));
  in = rig2.cell.input();
  in.q_rad = q_near;
  rig2.tracker.step(in, out);
  EXPECT_EQ(out.phase, Phase::kIdle);
  EXPECT_EQ(out.fault, FaultCode::kNone);
}

TEST(WorkspaceBox, AnEStopHoldsTheMeasuredPoseEvenJustOutside) {
  // The arm overshot the top by 0.5 mm (within box_margin_m) when the e-stop came: the e-stop's
  // hold is the measured pose, sent as it is, and the fault stays the e-stop's.
  SafetyLimits box;
  box.z_max_m = 0.1005;
  Rig rig;
  ASSERT_TRUE(rig.tracker.set_safety(box));
  ASSERT_TRUE(rig.tracker.home());
  ASSERT_EQ(run(rig, box, 30.0).phase, Phase::kIdle);
  JointVector q_over;
  ASSERT_TRUE(arm().inverse(Vec3{0.0, 0.0, 0.101}, arm().spec().home_rad, q_over));
  TrackerInput in = rig.cell.input();
  in.q_rad = q_over;
  TrackerOutput out;
  rig.tracker.step(in, out);
  ASSERT_EQ(out.phase, Phase::kIdle);
  rig.tracker.estop();
  in.t_s += kDt;
  for (int i = 0; i < 10; ++i) {
    rig.tracker.step(in, out);
    in.t_s += kDt;
  }
  EXPECT_EQ(out.phase, Phase::kFault);
  EXPECT_EQ(out.fault, FaultCode::kEStop);
  EXPECT_NEAR(arm().tip_position(out.q_cmd_rad).z, 0.101, 1e-9);
}

TEST(WorkspaceBox, LimitsRefuseAnInvertedOrNanBoxAndTakeAnInfiniteOne) {
  EXPECT_EQ(safety_limits_issue(SafetyLimits{}), nullptr);
  SafetyLimits s;
  EXPECT_TRUE(std::isinf(s.x_min_m) && s.x_min_m < 0.0 && std::isinf(s.z_max_m));
  s.x_min_m = 0.1;
  s.x_max_m = 0.05;
  EXPECT_NE(std::string(safety_limits_issue(s)).find("x_min_m must be below x_max_m"),
            std::string::npos);
  Tracker t(arm(), TrackerParams{});
  EXPECT_FALSE(t.set_safety(s));
  EXPECT_TRUE(std::isinf(t.safety().x_min_m));
  s = {};
  s.z_max_m = std::nan("");
  EXPECT_NE(std::string(safety_limits_issue(s)).find("z_min_m must be below z_max_m"),
            std::string::npos);
  s = {};
  s.y_min_m = s.y_max_m = 0.0;
  EXPECT_NE(safety_limits_issue(s), nullptr);
  s = {};
  s.box_margin_m = -1e-3;
  EXPECT_NE(std::string(safety_limits_issue(s)).find("box_margin_m"), std::string::npos);
  s = {};
  s.x_max_m = 0.1;  // one edge only: a half-space
  EXPECT_TRUE(t.set_safety(s));
}

TEST(WorkspaceBox, ExcessNamesTheEdgeFarthestBeyond) {
  SafetyLimits s;
  s.x_min_m = -0.1;
  s.x_max_m = 0.1;
  s.z_min_m = 0.0;
  s.z_max_m = 0.2;
  BoxExcess e = box_excess(s, Vec3{0.0, 5.0, 0.1});  // y has no edges
  EXPECT_EQ(e.edge, BoxEdge::kNone);
  EXPECT_EQ(e.distance_m, 0.0);
  e = box_excess(s, Vec3{0.14, 0.0, -0.03});
  EXPECT_EQ(e.edge, BoxEdge::kXMax);
  EXPECT_NEAR(e.beyond_m, 0.04, 1e-12);
  EXPECT_NEAR(e.distance_m, 0.05, 1e-12);
  EXPECT_STREQ(to_string(e.edge), "x_max_m");
  EXPECT_DOUBLE_EQ(box_edge_m(s, BoxEdge::kZMin), 0.0);
  e = box_excess(s, Vec3{std::nan(""), 0.0, 0.0});
  EXPECT_NE(e.edge, BoxEdge::kNone);
  EXPECT_TRUE(std::isinf(e.distance_m));
  const Vec3 c = clamp_to_box(s, Vec3{-0.5, 3.0, 0.3});
  EXPECT_DOUBLE_EQ(c.x, -0.1);
  EXPECT_DOUBLE_EQ(c.y, 3.0);
  EXPECT_DOUBLE_EQ(c.z, 0.2);
}

TEST(WorkspaceBox, WordingNamesTheTipTheEdgeAndItsValue) {
  Transition t;
  t.code = TransitionCode::kOutsideBox;
  t.phase = Phase::kTrace;
  t.value[0] = 0.1004;
  t.value[1] = 0.0123;
  t.value[2] = 0.010;
  t.value[3] = 0.100;
  t.value[4] = 0.0004;
  t.count[0] = static_cast<std::uint32_t>(BoxEdge::kXMax);
  EXPECT_EQ(word_transition(t),
            "outside the cell's workspace box: tip (100.4, 12.3, 10.0) mm beyond [safety] x_max_m "
            "= 0.100 m (by 0.400 mm) during trace; not sent, holding the last command inside, "
            "backing off and rising inside the box");
}

}  // namespace
}  // namespace contourd::tracker
