// The contact replay procedure on the analytic cell: a trace's points replayed in contact on the
// part moved by a known pose, without allocating; the faults it ends in (a force above the abort
// bound, a part that is not there) back off and keep what was recorded.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "analytic_cell.hpp"
#include "contourd/tracker/replay.hpp"
#include "contourd/tracker/tracker.hpp"
#include "rig.hpp"

namespace contourd::tracker {
namespace {

using test_rig::arm;
using test_rig::counted_step;
using test_rig::from_left;
using test_rig::Rig;

struct Outcome {
  Phase phase = Phase::kIdle;
  FaultCode fault = FaultCode::kNone;
  std::vector<ContourPoint> points;
  long allocations = 0;
  double time_s = 0.0;
  double max_force_n = 0.0;
  double tip_z_m = 0.0;
};

/// Steps until done or fault; `at` is called every tick with the time since the start.
template <class F>
Outcome run(Rig& rig, double t_max_s, F&& at) {
  Outcome r;
  TrackerOutput out;
  const double t0 = rig.cell.time_s();
  for (int i = 0; i < static_cast<int>(t_max_s / 0.001); ++i) {
    r.allocations += counted_step(rig, out);
    if (out.point_recorded) r.points.push_back(out.point);
    if (out.phase == Phase::kReplay)
      r.max_force_n = std::max(r.max_force_n, out.f_corrected_n.norm());
    at(out, rig.cell.time_s() - t0);
    rig.cell.step(0.001, out.q_cmd_rad, out.command_valid);
    if (i > 10 && (out.phase == Phase::kDone || out.phase == Phase::kFault)) break;
  }
  r.phase = out.phase;
  r.fault = out.fault;
  r.time_s = rig.cell.time_s() - t0;
  r.tip_z_m = out.tip_m.z;
  return r;
}

Outcome run(Rig& rig, double t_max_s) {
  return run(rig, t_max_s, [](const TrackerOutput&, double) {});
}

/// Points carried by a rotation about the table origin and a shift.
std::vector<ContourPoint> moved(std::vector<ContourPoint> pts, double theta_rad, Vec2 t_m) {
  for (ContourPoint& p : pts) {
    p.p_m = p.p_m.rotated(theta_rad) + t_m;
    p.p_raw_m = p.p_raw_m.rotated(theta_rad) + t_m;
    p.n_in = p.n_in.rotated(theta_rad);
  }
  return pts;
}

class ContactReplay : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(rig_.tracker.start(from_left()));
    trace_ = run(rig_, 300.0);
    ASSERT_EQ(trace_.phase, Phase::kDone);
    ASSERT_GT(trace_.points.size(), 100u);
  }

  ReplayPlan plan_on_shifted_part(Vec2 shift_m) {
    rig_.cell.shift_part(shift_m);
    ReplayOptions o;
    o.mode = ReplayMode::kContact;
    o.tip_radius_m = arm().spec().tip_radius_m;
    o.contact.process_force_n = 3.0;
    return plan_replay(moved(trace_.points, 0.0, shift_m), arm(), o, 0.001);
  }

  Rig rig_{"square-60"};
  Outcome trace_;
};

TEST_F(ContactReplay, FollowsTheShiftedPartInTheBandRecordingItWithoutAllocating) {
  const Vec2 shift{0.008, -0.005};
  const ReplayPlan plan = plan_on_shifted_part(shift);
  ASSERT_TRUE(rig_.tracker.start_replay(&plan));
  const Outcome r = run(rig_, 120.0);
  EXPECT_EQ(r.phase, Phase::kDone);
  EXPECT_EQ(r.fault, FaultCode::kNone);
  EXPECT_EQ(r.allocations, 0);
  EXPECT_FALSE(rig_.cell.collided());
  ASSERT_GT(r.points.size(), 150u);
  // On the shifted outline, and the force inside the band for every point.
  double sum2 = 0.0;
  for (const ContourPoint& p : r.points) {
    const double d = rig_.cell.signed_distance_m(p.p_m);
    sum2 += d * d;
    EXPECT_LT(std::fabs(d), 0.5e-3) << "point " << p.seq;
    EXPECT_GT(p.f_table_n.norm(), 1.5);
    EXPECT_LT(p.f_table_n.norm(), 4.5);
  }
  EXPECT_LT(std::sqrt(sum2 / static_cast<double>(r.points.size())), 0.1e-3);
  EXPECT_LT(r.max_force_n, 6.0);
  EXPECT_LT(r.time_s, 0.5 * trace_.time_s);
  EXPECT_NEAR(r.tip_z_m, 0.060, 1e-3);  // retreated to the safe height
}

TEST_F(ContactReplay, MovesInFreeSpaceAtItsOwnLimitsAndStillLandsOnThePartInTheBand) {
  ReplayPlan plan = plan_on_shifted_part({0.008, -0.005});
  plan.free_speed_m_s = 0.18;  // above the transit's 0.1 m/s
  plan.free_accel_m_s2 = 0.9;
  ASSERT_TRUE(rig_.tracker.start_replay(&plan));
  // The set-point's speed while it is above the tracing height: before the contact (the rise,
  // the transit at the safe height, the descent) and after the path (the retreat's rise).
  const TrackerParams& p = rig_.tracker.params();
  double v_before_max = 0.0, v_after_max = 0.0, f_landing_max_n = 0.0;
  bool walking = false;
  Vec3 prev{};
  bool have_prev = false;
  const Outcome r = run(rig_, 120.0, [&](const TrackerOutput& out, double) {
    const Vec3 sp = arm().tip_position(out.q_cmd_rad);
    if (have_prev && sp.z > p.tracing_height_m + 1e-3) {
      double& v_max = walking ? v_after_max : v_before_max;
      v_max = std::max(v_max, (sp - prev).norm() / 0.001);
    }
    prev = sp;
    have_prev = true;
    if (out.phase != Phase::kReplay) return;
    if (out.replay_progress > 0.02) walking = true;
    if (!walking) f_landing_max_n = std::max(f_landing_max_n, out.f_corrected_n.norm());
  });
  EXPECT_EQ(r.phase, Phase::kDone);
  for (const double v : {v_before_max, v_after_max}) {
    EXPECT_LE(v, plan.free_speed_m_s * 1.01);
    EXPECT_GT(v, 0.9 * plan.free_speed_m_s);
    EXPECT_GT(v, 1.5 * p.transit_speed_m_s);
  }
  // The descent ends beside the start and the contact is still met at the approach speed.
  EXPECT_LT(f_landing_max_n, 4.5);
}

TEST_F(ContactReplay, APartNearerThanPlannedIsLandedOnGentlyAndLoadedBeforeTheWalk) {
  const ReplayPlan plan = plan_on_shifted_part({0.008, -0.005});
  // The part 0.9 mm nearer the descent than the plan expects (a located pose and the reference
  // both off that way): the contact is met at the slow approach speed all the same.
  rig_.cell.shift_part(-plan.n_in.front() * 0.9e-3);
  ASSERT_TRUE(rig_.tracker.start_replay(&plan));
  double f_landing_max_n = 0.0;
  bool walking = false;
  const Outcome r = run(rig_, 120.0, [&](const TrackerOutput& out, double) {
    if (out.phase != Phase::kReplay) return;
    if (out.replay_progress > 0.02) walking = true;
    if (!walking) f_landing_max_n = std::max(f_landing_max_n, out.f_corrected_n.norm());
  });
  EXPECT_TRUE(walking);
  EXPECT_NE(r.fault, FaultCode::kReplayForce);
  // Up to the walk the force stays in the band about the process force (3 +- 1.5 N).
  EXPECT_LT(f_landing_max_n, 4.5);
  EXPECT_GT(f_landing_max_n, 1.5);
}

TEST_F(ContactReplay, AForceAboveTheAbortBoundBacksOffAndKeepsThePoints) {
  const ReplayPlan plan = plan_on_shifted_part({0.004, 0.004});
  ASSERT_TRUE(rig_.tracker.start_replay(&plan));
  bool spiked = false;
  std::size_t before = 0;
  const Outcome r = run(rig_, 120.0, [&](const TrackerOutput& out, double) {
    if (!spiked && out.phase == Phase::kReplay && out.replay_progress > 0.4) {
      rig_.cell.add_spike({15.0, 0.0}, 0.02);
      before = out.points;
      spiked = true;
    }
  });
  ASSERT_TRUE(spiked);
  EXPECT_EQ(r.phase, Phase::kFault);
  EXPECT_EQ(r.fault, FaultCode::kReplayForce);
  EXPECT_GE(r.points.size(), before);
  EXPECT_GT(before, 50u);
  EXPECT_NEAR(r.tip_z_m, 0.060, 1e-3);
  EXPECT_EQ(r.allocations, 0);
}

TEST_F(ContactReplay, APartThatIsGoneIsSearchedForAlongTheNormalThenALostContact) {
  const ReplayPlan plan = plan_on_shifted_part({-0.003, 0.002});
  ASSERT_TRUE(rig_.tracker.start_replay(&plan));
  bool removed = false;
  const Outcome r = run(rig_, 120.0, [&](const TrackerOutput& out, double) {
    if (!removed && out.phase == Phase::kReplay && out.replay_progress > 0.3) {
      rig_.cell.remove_part();
      removed = true;
    }
  });
  ASSERT_TRUE(removed);
  EXPECT_EQ(r.phase, Phase::kFault);
  EXPECT_EQ(r.fault, FaultCode::kLostContact);
  EXPECT_NEAR(r.tip_z_m, 0.060, 1e-3);
}

TEST_F(ContactReplay, NoPartAtTheStartIsAnApproachFailure) {
  const ReplayPlan plan = plan_on_shifted_part({0.0, 0.0});
  rig_.cell.remove_part();
  ASSERT_TRUE(rig_.tracker.start_replay(&plan));
  const Outcome r = run(rig_, 60.0);
  EXPECT_EQ(r.phase, Phase::kFault);
  EXPECT_EQ(r.fault, FaultCode::kApproachFailed);
  EXPECT_TRUE(r.points.empty());
}

}  // namespace
}  // namespace contourd::tracker
